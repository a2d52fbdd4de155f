"""Traced programs kept on disk, so that a command line's second run neither traces nor
lowers what its first run did (JAX's persistent cache, ``diffgz.cache``, keeps only the
compiled code: tracing and lowering a render still take about a second on a small machine).

``run(name, fn, *args)`` is ``fn(*args)``. Where the compilation cache is on, the program is
exported (``jax.export``) to ``<cache>/programs/`` the first time, under a key of
everything that shapes it: this package's source, the versions of JAX, jaxlib and Numba,
the devices, x64, whether the CPU kernels run, the arguments' tree structure (a scene's
static fields: size, interpolation, background) and their shapes and dtypes. A later
process with the same key reads it back, registers the kernels it calls (``kernel``), and
only compiles it, which the persistent cache answers. The image is the same: both runs call
the one exported program. Anything that fails falls back to ``fn(*args)``: no
``flatbuffers``, an unreadable file, or a program that cannot be exported (one that holds
a host callback, as the pure-JAX rasterizer's pair-count check does), which is noted under
its key so that later runs do not try again.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import jax

from . import cache

_PACKAGE = Path(__file__).resolve().parent


def run(name: str, fn, *args):
    """fn(*args) for pytrees of arrays ``args``, traced once per key on this machine."""
    where = cache.active_dir()
    if where is None or not _can_serialize():
        return fn(*args)
    from jax import export

    from .raster import kernel

    leaves, treedef = jax.tree_util.tree_flatten(args)
    path = where / "programs" / f"{name}-{_key(name, treedef, leaves, kernel)}"
    exported = _read(path, export, kernel)
    if exported is _UNEXPORTABLE:
        return fn(*args)
    if exported is None:

        def flat(*leaves):
            return fn(*jax.tree_util.tree_unflatten(treedef, leaves))

        checks = [export.DisabledSafetyCheck.custom_call(n) for n in kernel.target_names()]
        try:
            exported = export.export(jax.jit(flat), disabled_checks=checks)(*leaves)
        except Exception:  # noqa: BLE001 - not exportable (a host callback): run it plainly,
            _store(path, {".json": json.dumps({"exportable": False}).encode()})  # and no more tries
            return fn(*args)
        _store(path, {".jaxexport": bytes(exported.serialize()),
                      ".json": json.dumps({"ffi_targets": kernel.registered()}).encode()})  # fmt: skip
    return jax.jit(exported.call)(*leaves)


def _can_serialize() -> bool:
    try:
        import flatbuffers  # noqa: F401 - what jax.export's serialisation needs
    except ImportError:
        return False
    return True


_UNEXPORTABLE = object()


def _read(path: Path, export, kernel):
    try:
        record = json.loads(path.with_suffix(".json").read_text())
        if record.get("exportable") is False:
            return _UNEXPORTABLE
        targets = record["ffi_targets"]
        data = path.with_suffix(".jaxexport").read_bytes()
    except (OSError, ValueError, KeyError, AttributeError):
        return None
    try:
        for target in targets:
            kernel.register(target)
        return export.deserialize(bytearray(data))
    except Exception:  # noqa: BLE001 - a damaged or foreign file: trace anew
        return None


def _store(path: Path, files: dict) -> None:
    """Write ``path`` + suffix for each (suffix, bytes), each atomically (a reader sees all
    of a file or none); a read-only cache is left as it is (traced every time, as without)."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        for suffix, data in files.items():
            tmp = path.with_suffix(f"{suffix}.{os.getpid()}.tmp")
            tmp.write_bytes(data)
            os.replace(tmp, path.with_suffix(suffix))
    except OSError:
        pass


@functools.cache
def _source_digest() -> str:
    """This package's source, once per process."""
    digest = hashlib.sha256()
    for file in sorted(_PACKAGE.rglob("*.py")):
        digest.update(file.relative_to(_PACKAGE).as_posix().encode())
        digest.update(file.read_bytes())
    return digest.hexdigest()


def _key(name: str, treedef, leaves, kernel) -> str:
    devices = jax.devices()
    parts = [
        name,
        _source_digest(),
        jax.__version__,
        _version("jaxlib"),
        _version("numba"),
        str(kernel.available),
        str(jax.config.jax_enable_x64),
        ",".join(f"{d.platform}:{d.device_kind}" for d in devices),
        str(treedef),
        *(f"{jax.typeof(leaf)}" for leaf in leaves),
    ]
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()[:32]


def _version(package: str) -> str:
    try:
        return version(package)
    except PackageNotFoundError:
        return "none"
