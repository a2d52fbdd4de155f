"""JAX's persistent compilation cache, on by default for the command lines and the fitting
API: a program compiled once (seconds on a small machine) is read back from disk by the
next process (a fraction of that).

The cache lives in ``$DIFFGZ_CACHE_DIR``, or else ``$XDG_CACHE_HOME/diffgz/jax`` (by
default ``~/.cache/diffgz/jax``). ``DIFFGZ_CACHE=0`` (or the command lines' ``--no-cache``)
turns it off. A cache directory the caller has already chosen for JAX is used as it is.
The rasterizer's CPU kernels are FFI targets (``diffgz.raster.kernel``), so the
programs that call them are cached too; Numba keeps the kernels' machine code in a cache
of its own, and ``diffgz.programs`` keeps the command line's traced programs beside the
compiled ones (``programs/``). Nothing is evicted (JAX's size limit needs the filelock
package): delete the directory to reclaim it.
"""

from __future__ import annotations

import os
from pathlib import Path

MIN_COMPILE_S = 0.25  # programs that compile faster than this are not worth a file

_counts = {"hits": 0, "misses": 0}
_state = {"dir": None, "listening": False}


def cache_dir() -> Path:
    """Where the cache is kept (whether or not it is on)."""
    if os.environ.get("DIFFGZ_CACHE_DIR"):
        return Path(os.environ["DIFFGZ_CACHE_DIR"]).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base).expanduser() / "diffgz" / "jax"


def enabled_by_environment() -> bool:
    return os.environ.get("DIFFGZ_CACHE", "1").strip().lower() not in ("0", "off", "no", "false")


def enable_compilation_cache(
    path: str | os.PathLike | None = None, *, force: bool = False
) -> Path | None:
    """Turn on JAX's persistent compilation cache in ``path`` (default ``cache_dir()``) and
    return the directory in use; None where it is off (``DIFFGZ_CACHE=0``, unless
    ``force``). A directory already set for JAX (``JAX_COMPILATION_CACHE_DIR`` or
    ``jax.config``) is kept and returned. Counts of programs read from it or compiled anew
    from then on: ``cache_counts()``."""
    import jax

    if not (force or enabled_by_environment()):
        return None
    _listen(jax)
    current = jax.config.jax_compilation_cache_dir
    if current:
        _state["dir"] = Path(current)
        return _state["dir"]
    where = Path(path).expanduser() if path is not None else cache_dir()
    try:
        where.mkdir(parents=True, exist_ok=True)
    except OSError:  # a read-only home: compile every time, as without the cache
        return None
    jax.config.update("jax_compilation_cache_dir", str(where))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_S)
    _state["dir"] = where
    return where


def active_dir() -> Path | None:
    """The directory of the cache in use in this process, None where it is off."""
    return _state["dir"]


def cache_counts() -> dict[str, int]:
    """{"hits": programs read from the persistent cache, "misses": looked up and not found}
    since the cache was enabled in this process."""
    return dict(_counts)


def cache_summary() -> str:
    """One line for a command's output: where the cache is and what it gave."""
    if _state["dir"] is None:
        return "compilation cache off"
    hits, misses = _counts["hits"], _counts["misses"]
    return f"compilation cache {_state['dir']}: {hits} of {hits + misses} programs read from it"


def _listen(jax) -> None:
    if _state["listening"]:
        return

    def on_event(event: str, **_):
        if event == "/jax/compilation_cache/cache_hits":
            _counts["hits"] += 1
        elif event == "/jax/compilation_cache/cache_misses":
            _counts["misses"] += 1

    jax.monitoring.register_event_listener(on_event)
    _state["listening"] = True
