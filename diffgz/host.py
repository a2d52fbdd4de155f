"""The machine a run is on, for the figures it prints: timings, and float bits too (XLA
generates code for the CPU it runs on, so the same commit rounds differently on another
CPU; tests/test_frozen.py keeps its images per machine for that reason)."""

from __future__ import annotations

import functools
import os
import platform
from pathlib import Path

# XLA's CPU backend hands dot products and reductions to YNNPACK (its "library fusions").
# For the renderer's reductions (the sums over pixels in a gradient) YNNPACK's calls cost
# more than XLA's own loops; its dot products (the vertex transform) are kept, and with
# them the images' bits (tests/test_host.py).
CPU_OPTIONS = {"xla_cpu_experimental_ynn_fusion_type": "LIBRARY_FUSION_TYPE_DOT"}


def cpu_name() -> str:
    """The CPU as LLVM names it (XLA's and Numba's code generators target it: "znver5",
    "sapphirerapids"), else the kernel's model name, else what ``platform`` says."""
    try:
        import llvmlite.binding as llvm

        return llvm.get_host_cpu_name()
    except ImportError:
        pass
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown cpu"


def cpu() -> str:
    """The architecture and ``cpu_name`` ("x86_64 znver5")."""
    return f"{platform.machine()} {cpu_name()}"


def describe() -> str:
    """One line: architecture, CPU, cores, JAX's version and the platform it runs on
    ("x86_64 znver5, 2 cores, JAX 0.10.2 on cpu")."""
    import jax

    where = jax.devices()[0].platform
    return f"{cpu()}, {os.cpu_count()} cores, JAX {jax.__version__} on {where}"


@functools.cache
def compiler_options() -> dict:
    """XLA options for diffgz's programs, to pass as ``jax.jit(f, compiler_options=...)``
    (``diffgz.programs`` passes them for the fitting's programs): on the CPU, YNNPACK for
    dot products only (``CPU_OPTIONS``), which leaves every image bit for bit as it is and
    makes a render's gradient faster (``python -m bench.peers_scene`` measures both); {} on
    other platforms, or where this jaxlib does not know the option."""
    import jax

    if jax.default_backend() != "cpu":
        return {}
    try:
        jax.jit(lambda x: x + 1, compiler_options=CPU_OPTIONS).lower(1.0).compile()
    except jax.errors.JaxRuntimeError:  # an XLA without the option: INVALID_ARGUMENT
        return {}
    return dict(CPU_OPTIONS)
