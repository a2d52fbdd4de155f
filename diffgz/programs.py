"""Traced programs kept on disk, so that a command line's second run neither traces nor
lowers what its first run did (JAX's persistent cache, ``diffgz.cache``, keeps only the
compiled code: tracing and lowering a render still take about a second on a small machine).

``run(name, fn, *args)`` is ``fn(*args)``; ``compiled(name, fn, *args)`` is a compiled
function of arguments like ``args`` that returns fn's outputs flat (the fitting's solver
steps, whose state is a pytree of the solver's own types). Where the compilation cache is
on, the program is exported (``jax.export``) to ``<cache>/programs/`` the first time, under
a key of everything that shapes it: this package's source (and the caller's, ``packages``),
the versions of JAX, jaxlib and Numba, the devices, x64, whether the CPU kernels run, the
arguments' tree structure (a scene's static fields: size, interpolation, background) and
their shapes and dtypes, and what the caller adds (``key``: the numbers and names its
function closes over). A later process with the same key reads it back, registers the
kernels it calls (``kernel``), and only compiles it, which the persistent cache answers.
The image is the same: both runs call the one exported program. Anything that fails falls
back to ``fn(*args)``: no ``flatbuffers``, an unreadable file, or a program that cannot be
exported (one that holds a host callback, as the pure-JAX rasterizer's pair-count check
does), which is noted under its key so that later runs do not try again.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import re
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import jax

from . import cache
from .host import compiler_options

_PACKAGE = Path(__file__).resolve().parent


def run(name: str, fn, *args, key=()):
    """fn(*args) for pytrees of arrays ``args``, traced once per key on this machine.

    key: strings for what else shapes the program (Python numbers ``fn`` closes over)."""
    leaves, treedef = jax.tree_util.tree_flatten(args)

    def flat(*leaves):
        return fn(*jax.tree_util.tree_unflatten(treedef, leaves))

    program = _program(name, flat, leaves, treedef, key, ())
    return fn(*args) if program is None else program(*leaves)


def compiled(name: str, fn, *args, key=(), packages=()):
    """A compiled program g with g(*args2) = the leaves of fn(*args2), a list, for any
    ``args2`` of the tree structure, shapes and dtypes of ``args``, traced once per key on
    this machine as ``run`` does (and compiled now, so that a caller can time it apart from
    running it). Outputs come back flat, so that an output of any pytree type (a solver's
    state) needs no serialising; the caller knows their order.

    key: strings for what else shapes the program; packages: folders of other source
    (besides this package's) that the program is traced from. A second call for the same
    program in this process returns the one it compiled (``READY_MAX``, ``clear``)."""
    from .raster import kernel

    leaves, treedef = jax.tree_util.tree_flatten(args)
    leaves = _strong(leaves)
    mine = (cache.active_dir(), name, kernel.available, jax.config.jax_enable_x64, treedef,
            *(jax.typeof(a) for a in leaves), *key, *packages)  # fmt: skip
    ready = _READY.pop(mine, None)
    if ready is None:

        def flat(*leaves):
            return jax.tree_util.tree_leaves(fn(*jax.tree_util.tree_unflatten(treedef, leaves)))

        program = _program(name, flat, leaves, treedef, key, packages) or jax.jit(flat)
        ready = program.lower(*leaves).compile(compiler_options=compiler_options())
    _READY[mine] = ready  # the most recently used last
    while len(_READY) > READY_MAX:
        del _READY[next(iter(_READY))]
    return lambda *args: ready(*_strong(jax.tree_util.tree_leaves(args)))


# The programs ``compiled`` made in this process, under what shapes them (what the key on
# disk holds that can change within a process, and the folder they are kept in): a second
# fit of a problem of the same shape (a report's next run, a test's) neither reads nor
# compiles them again. Past READY_MAX the least recently used go (each holds about 150
# memory mappings and 1 to 5 MB: the quick report kept 26 of them in 3500 more mappings and
# 84 MB more); ``clear()`` empties it (as jax.clear_caches() empties JAX's own).
READY_MAX = 16
_READY: dict = {}


def clear() -> None:
    """Forget the programs ``compiled`` made in this process."""
    _READY.clear()


def compact(scene, mode: str = "hard", **soft):
    """``diffgz.compact(diffgz.rasterize(scene, mode, **soft))`` (soft: sigma, gamma, K as
    Python numbers) as two kept programs (``compiled``): one counts the rows, one lists them
    at the size that holds them. A fit's fixed raster, read back in its second run."""
    from . import pipeline
    from .raster import count_rows, list_rows, padded_size, rows_structure

    key = (mode, repr(sorted(soft.items())))

    def raster(s):
        return pipeline.rasterize(s, mode, **soft)

    (n,) = compiled("raster-count", lambda s: count_rows(raster(s)), scene, key=key)(scene)
    size = padded_size(int(n))
    size_key = (*key, str(size))
    rows = compiled("raster-rows", lambda s: list_rows(raster(s), size), scene, key=size_key)
    is_soft = mode != "hard"
    K = soft.get("K", 1) if is_soft else 1
    T = scene.mesh.positions.shape[0]
    structure = rows_structure(T, (scene.height, scene.width), K, is_soft)
    return jax.tree_util.tree_unflatten(structure, rows(scene))


def _strong(leaves) -> list:
    """The leaves with weak types made strong (a traced scalar is weak, the same value read
    back from an exported program is not): one key and one compiled program for both."""
    return [
        jax.lax.convert_element_type(a, a.dtype) if getattr(a, "weak_type", False) else a
        for a in leaves
    ]


def _program(name, flat, leaves, treedef, key, packages):
    """jit of the exported ``flat`` (read back, or exported now), or None where programs are
    not kept (no cache, no serialiser, or a program that cannot be exported)."""
    where = cache.active_dir()
    if where is None or not _can_serialize():
        return None
    from jax import export

    from .raster import kernel

    digest = _key(name, treedef, leaves, kernel, key, packages)
    path = where / "programs" / f"{name}-{digest}"
    exported = _read(path, export, kernel)
    if exported is _UNEXPORTABLE:
        return None
    if exported is None:
        exported = _export(export, flat, leaves, kernel.target_names())
        if exported is None:  # not exportable (a host callback): run it plainly, and no more tries
            _store(path, {".json": json.dumps({"exportable": False}).encode()})
            return None
        _store(
            path,
            {
                ".jaxexport": bytes(exported.serialize()),
                ".json": json.dumps({"ffi_targets": kernel.registered()}).encode(),
            },
        )
    return jax.jit(exported.call)


def _export(export, flat, leaves, targets):
    """export(jit(flat)) at leaves, or None. Custom calls without JAX's compatibility
    guarantee (ours, and LAPACK's that a solver's linear algebra calls) are allowed: a
    program is read back only by the versions it was written with (``_key``)."""
    targets = set(targets)
    for _ in range(4):
        checks = [export.DisabledSafetyCheck.custom_call(n) for n in sorted(targets)]
        try:
            return export.export(jax.jit(flat), disabled_checks=checks)(*leaves)
        except ValueError as e:
            named = set(re.findall(r"stablehlo\.custom_call @(\w+)", str(e))) - targets
            if "compatibility guarantees" not in str(e) or not named:
                return None
            targets |= named
        except Exception:  # noqa: BLE001 - e.g. a host callback
            return None
    return None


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
def _source_digest(package: Path = _PACKAGE) -> str:
    """A package's source (this one's by default), once per process."""
    digest = hashlib.sha256()
    for file in sorted(package.rglob("*.py")):
        digest.update(file.relative_to(package).as_posix().encode())
        digest.update(file.read_bytes())
    return digest.hexdigest()


def _key(name: str, treedef, leaves, kernel, key=(), packages=()) -> str:
    devices = jax.devices()
    parts = [
        name,
        _source_digest(),
        *(_source_digest(Path(p).resolve()) for p in packages),
        *key,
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
