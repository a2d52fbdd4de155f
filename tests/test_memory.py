"""diffgz.memory: freed scratch memory stays with the process, so that a compiled program's
calls do not fault on fresh pages every time (page faults counted, not timed)."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest

from diffgz.memory import on_glibc

GLIBC = on_glibc()

# Allocate, touch and free a 64 MiB block (twice XLA's scratch for a soft gradient at 256^2,
# and above glibc's own 32 MiB limit for heap blocks) five times; print the minor page faults
# of the last four rounds.
FAULTS = textwrap.dedent("""
    import ctypes, resource, sys
    setting = sys.argv[1]
    if setting == "keep":
        from diffgz.memory import keep_freed_memory
        assert keep_freed_memory()
    libc = ctypes.CDLL("libc.so.6")
    libc.malloc.restype = ctypes.c_void_p
    libc.free.argtypes = [ctypes.c_void_p]
    libc.memset.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_size_t]
    size = 64 << 20

    def round_trip():
        block = libc.malloc(size)
        libc.memset(block, 1, size)
        libc.free(block)

    round_trip()
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(4):
        round_trip()
    print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
""")


def _run(code, *args, env=None):
    # DIFFGZ_MALLOC from the caller's environment would decide the setting: left out here.
    env = {**{k: v for k, v in os.environ.items() if k != "DIFFGZ_MALLOC"}, **(env or {})}
    command = [sys.executable, "-c", code, *args]
    out = subprocess.run(command, capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 0, out.stderr
    return out.stdout.strip()


@pytest.mark.skipif(not GLIBC, reason="the allocator setting is glibc's (Linux)")
def test_freed_memory_is_reused_without_page_faults():
    pages = (64 << 20) // os.sysconf("SC_PAGE_SIZE")
    system = int(_run(FAULTS, "system"))
    kept = int(_run(FAULTS, "keep"))
    assert system >= 3 * pages  # each round maps the block afresh and faults on every page
    assert kept <= pages // 16, (kept, system)  # the freed block is reused, already mapped


@pytest.mark.skipif(not GLIBC, reason="the allocator setting is glibc's (Linux)")
def test_importing_the_pipeline_keeps_freed_memory_unless_told_not_to():
    code = "import diffgz.pipeline, diffgz.memory as m; print(m.freed_memory_kept())"
    assert _run(code, env={"DIFFGZ_MALLOC": ""}) == "True"
    assert _run(code, env={"DIFFGZ_MALLOC": "system"}) == "False"


def test_elsewhere_than_glibc_nothing_changes(monkeypatch):
    from diffgz import memory

    monkeypatch.delenv("DIFFGZ_MALLOC", raising=False)
    monkeypatch.setattr(memory.platform, "libc_ver", lambda: ("", ""))
    monkeypatch.setattr(memory, "_state", {"kept": False})
    assert memory.keep_freed_memory() is False
    assert memory.freed_memory_kept() is False
