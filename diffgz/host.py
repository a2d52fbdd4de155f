"""The machine a run is on, for the figures it prints: timings, and float bits too (XLA
generates code for the CPU it runs on, so the same commit rounds differently on another
CPU; tests/test_frozen.py keeps its images per machine for that reason)."""

from __future__ import annotations

import os
import platform
from pathlib import Path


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
