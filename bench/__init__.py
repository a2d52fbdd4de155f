"""The benchmarks, each run from the project root as ``python -m bench.NAME`` (see the README)."""
