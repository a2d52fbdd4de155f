"""How this process's C allocator hands memory back: kept for reuse, so that a compiled
program's scratch memory is not mapped afresh on every call.

XLA on the CPU allocates each call's temporary buffers with malloc and frees them after it.
glibc serves a block of 32 MiB or more (its largest automatic threshold) with a fresh
``mmap`` and unmaps it on free, so every call then takes a page fault on every 4 KiB page
it touches and the kernel zeroes each page. On this project's 2-core machine (a virtual
machine, where faults cost more) that was about half of the value and material gradient of a
soft render of the peers' 1k sphere at 256 x 256: its scratch memory is 41 MB, against
21 MB for the forward render alone (python -m bench.peers_scene shows the effect).

``keep_freed_memory`` raises glibc's mmap threshold and trim threshold to ``KEEP`` bytes, so
that blocks up to that size come from the heap and freed memory up to that size stays with
the process for the next call. It is applied when ``diffgz.pipeline`` is first imported,
unless the environment variable DIFFGZ_MALLOC is "system". It changes this process's
allocator for every library in it: resident memory may stay up to ``KEEP`` above what is
in use after a large render. Elsewhere than glibc (macOS, musl) it does nothing.
"""

from __future__ import annotations

import ctypes
import os
import platform

# Bytes: blocks below this come from the heap, and up to this much freed memory is kept.
# Larger blocks stay mmapped, as glibc does by default: with 1 GiB, the 1M-triangle torus at
# 2048 x 2048 (bench.render_scale) rendered slower in two of three runs, not faster.
KEEP = 256 << 20
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # glibc's mallopt parameters (malloc.h)

_state = {"kept": False}


def keep_freed_memory(keep: int = KEEP) -> bool:
    """Raise glibc's mmap and trim thresholds to ``keep`` bytes (see the module docstring).
    True where the allocator took both settings; False elsewhere than glibc, or where
    DIFFGZ_MALLOC is "system" (then nothing is changed)."""
    if os.environ.get("DIFFGZ_MALLOC", "").strip().lower() == "system":
        return False
    if not on_glibc():
        return False
    try:
        libc = ctypes.CDLL("libc.so.6")
    except OSError:
        return False
    took = libc.mallopt(_M_MMAP_THRESHOLD, keep) == 1 and libc.mallopt(_M_TRIM_THRESHOLD, keep) == 1
    _state["kept"] = took
    return took


def on_glibc() -> bool:
    """Whether this process's C library is glibc (Linux), the only one whose allocator
    ``keep_freed_memory`` sets."""
    return platform.system() == "Linux" and platform.libc_ver()[0] == "glibc"


def freed_memory_kept() -> bool:
    """Whether ``keep_freed_memory`` has changed this process's allocator (for reports)."""
    return _state["kept"]
