"""Shared fixtures: where the course's data are (``course``, which skips where they are
absent), small scenes built in code (``triangle_scene``), the pure-JAX path, and the
compilation cache the tests share. Tests take these as fixtures; nothing here is imported."""

from __future__ import annotations

import hashlib
import json
import os
import pickle
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest


# Compiled programs are shared across test processes (the command-line tests, the notebooks'
# kernels) and test runs through JAX's persistent compilation cache, in the temporary folder
# rather than the user's own cache (diffgz.cache). A test of the cache itself sets its own.
os.environ.setdefault(
    "DIFFGZ_CACHE_DIR", str(Path(tempfile.gettempdir()) / f"diffgz-test-cache-{os.getuid()}")
)
from diffgz.cache import enable_compilation_cache  # noqa: E402

enable_compilation_cache()
# Every program is kept, not only those that take over diffgz.cache.MIN_COMPILE_S to compile:
# the test processes, the notebooks' kernels and the command lines' processes run many of the
# same small ones (eager operations above all), and reading one back is faster than compiling.
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
from diffgz import data, programs  # noqa: E402

# The notebooks repeat work that these test modules do (notebook 04 is the stability suite
# and the stiff fits, notebook 03 the reference fit, notebook 01 the course's renders): the
# modules run first and the notebooks last, so that the notebooks' kernels read those
# programs back from the compilation cache. pytest-xdist hands each worker a contiguous run
# of this order and steals from the end of a queue, so the modules lead the order.
# Notebook 03 is the longest test (its pose fit compiles programs that no module does): it
# follows the modules it reads from (test_fitting's reference fit and its quick report's
# fits), so that it does not start last and leave one worker running it alone.
RUN_FIRST = ("test_stability.py", "test_fitting.py", "test_reference.py", "test_frozen.py")
RUN_EARLY = ("test_notebook_runs[03_material_fitting]",)
RUN_LAST = ("test_notebooks.py",)


def pytest_collection_modifyitems(items):
    def rank(item):
        name = item.path.name
        if name in RUN_FIRST:
            return 0
        if item.name in RUN_EARLY:
            return 1
        return 3 if name in RUN_LAST else 2

    items.sort(key=rank)  # stable: the order within each module is kept


# Seconds each test spends tracing, lowering and compiling (JAX's monitoring events), summed
# over the test processes and printed after pytest's durations: where the suite's time goes.
_COMPILE_EVENTS = {
    "/jax/core/compile/jaxpr_trace_duration": "trace",
    "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower",
    "/jax/core/compile/backend_compile_duration": "compile",
}
_compile_log = {"test": None, "seconds": {}}


def _on_duration(event, duration, **_):
    kind = _COMPILE_EVENTS.get(event)
    if kind is not None:
        row = _compile_log["seconds"].setdefault(_compile_log["test"] or "(collection)", {})
        row[kind] = row.get(kind, 0.0) + duration


def pytest_configure(config):
    if not hasattr(config, "workerinput"):  # the controller (or the only process)
        os.environ["DIFFGZ_TEST_COMPILE_LOG"] = tempfile.mkdtemp(prefix="diffgz-compile-")
        workers = getattr(config.option, "numprocesses", None)  # pytest-xdist's -n, resolved
        if isinstance(workers, int) and workers > 1:
            _warm_kernels()
    jax.monitoring.register_event_duration_secs_listener(_on_duration)


_WARM = """
import sys
from diffgz.raster import kernel
for name in sys.argv[1:]:
    kernel.register(name)
"""


def _warm_kernels():
    """Compiles the rasterizer's CPU kernels (``diffgz.raster.kernel``) into Numba's cache in
    two processes at once, before the test processes start (where there are several), where
    the cache does not hold them (a fresh clone, or kernel.py edited since). Otherwise each
    test process, and each command line or notebook kernel a test starts, compiles the
    kernels it calls itself, the same ones at the same time (README, Tests: what this saves
    a fresh clone). One test process (-n 0) compiles only those its tests call, once, as
    before. A process that fails here changes nothing: the tests compile the kernels."""
    from diffgz.raster import kernel

    if not kernel.available:
        return
    source = Path(kernel.__file__)
    digest = hashlib.sha256(source.read_bytes()).digest()

    def cached(name):
        stem = f"{source.stem}._{name.removeprefix(kernel.PREFIX)}-"
        return any(
            _numba_index_stamp(index) == digest
            for index in source.parent.glob(f"__pycache__/{stem}*.nbi")
        )

    cold = [name for name in kernel.target_names() if not cached(name)]
    runs = [
        subprocess.Popen([sys.executable, "-c", _WARM, *part], stdout=subprocess.DEVNULL)
        for part in (cold[0::2], cold[1::2])  # float32 and float64, about even
        if part
    ]
    for run in runs:
        try:
            run.wait(timeout=300)
        except subprocess.TimeoutExpired:
            run.kill()


# What reading an index of another layout (another Numba) may raise.
_UNREADABLE = (
    OSError,
    EOFError,
    AttributeError,
    ImportError,
    TypeError,
    ValueError,
    pickle.PickleError,
)


def _numba_index_stamp(index: Path) -> bytes | None:
    """The source stamp in one of Numba's cache indexes (Numba's version, then the stamp, a
    sha256 of the source, and the overloads, pickled), or None where the index holds no
    overload or has another layout (another Numba: the kernels are then compiled anew)."""
    try:
        with open(index, "rb") as f:
            pickle.load(f)  # Numba's version
            stamp, overloads = pickle.loads(f.read())
    except _UNREADABLE:
        return None
    return stamp if overloads else None


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item):
    _compile_log["test"] = item.nodeid
    yield
    _compile_log["test"] = None


def pytest_sessionfinish(session):
    where = os.environ.get("DIFFGZ_TEST_COMPILE_LOG")
    if where and Path(where).is_dir():
        name = getattr(session.config, "workerinput", {}).get("workerid", "main")
        (Path(where) / f"{name}.json").write_text(json.dumps(_compile_log["seconds"]))


def pytest_terminal_summary(terminalreporter, config):
    where = os.environ.get("DIFFGZ_TEST_COMPILE_LOG")
    if hasattr(config, "workerinput") or not where or not Path(where).is_dir():
        return
    rows: dict[str, dict[str, float]] = {}
    for part in sorted(Path(where).glob("*.json")):
        for test, seconds in json.loads(part.read_text()).items():
            row = rows.setdefault(test, {})
            for kind, s in seconds.items():
                row[kind] = row.get(kind, 0.0) + s
    shutil.rmtree(where, ignore_errors=True)
    if not rows:
        return
    kinds = ("trace", "lower", "compile")
    total = {k: sum(r.get(k, 0.0) for r in rows.values()) for k in kinds}
    write = terminalreporter.write_line
    terminalreporter.section("seconds spent tracing, lowering and compiling (JAX programs)")
    write(
        "in the test processes (not the notebooks' kernels or the command lines' processes): "
        + ", ".join(f"{k} {total[k]:.0f} s" for k in kinds)
    )
    write("".join(f"{k:>8}" for k in kinds) + "  test")
    n_rows = int(os.environ.get("DIFFGZ_COMPILE_ROWS", "15"))  # how many tests to list
    top = sorted(rows.items(), key=lambda kv: -sum(kv[1].values()))[:n_rows]
    for test, row in top:
        write("".join(f"{row.get(k, 0.0):8.1f}" for k in kinds) + f"  {test}")


class Course(NamedTuple):
    """The course's data folder (``root``) and its models and images (``hw4``) and scene
    files (``scenes``)."""

    root: Path
    hw4: Path
    scenes: Path


@pytest.fixture(scope="session")
def course() -> Course:
    """The course's data, found as everywhere else (``diffgz.data``); the test skips, saying
    where it looked, where they are absent."""
    shared = data.shared_dir()
    if shared is None:
        pytest.skip(f"course data not found ({data.where_looked()})")
    return Course(shared, shared / "hw4", shared / "scenes")


# A test process keeps JAX's caches from one module to the next (eager operations and programs
# that several modules run are then compiled once) until its memory mappings or its resident
# memory pass these. Every compiled program holds some mappings, against the kernel's limit
# per process (vm.max_map_count, 65530 here): a suite that never emptied the caches once
# crashed inside XLA's compiler in test_stability. With these budgets no module's end emptied
# them in the runs of 2026-12-21 (a test process held at most 16.2k mappings and 2.9 GB). The
# caches also hold the constants that traced functions close over (a test's meshes).
MAP_BUDGET = 20_000
RESIDENT_BUDGET = 4 << 30  # bytes


def _over_budget() -> bool:
    """Whether this process holds more than MAP_BUDGET memory mappings or RESIDENT_BUDGET
    bytes of resident memory; True where they cannot be read (not Linux)."""
    try:
        with open("/proc/self/maps", "rb") as f:
            maps = sum(1 for _ in f)
        with open("/proc/self/status") as f:
            kib = next(int(line.split()[1]) for line in f if line.startswith("VmRSS:"))
    except (OSError, StopIteration, ValueError, IndexError):
        return True
    return maps > MAP_BUDGET or kib * 1024 > RESIDENT_BUDGET


@pytest.fixture(autouse=True, scope="module")
def _bounded_jax_caches():
    """Empties JAX's caches (and the fits' programs, ``diffgz.programs.clear``) after a test
    module where the process is over its budget of memory mappings or resident memory
    (``_over_budget``)."""
    yield
    if _over_budget():
        jax.clear_caches()
        programs.clear()


@pytest.fixture
def pure_jax():
    """Runs the test on the rasterizer's pure-JAX path (as on a GPU, or without Numba)
    instead of the compiled CPU kernels (``diffgz.raster.kernel``). The choice is made when
    tracing, so JAX's caches are emptied before and after."""
    from diffgz.raster import kernel

    was = kernel.available
    kernel.available = False
    jax.clear_caches()
    yield
    kernel.available = was
    jax.clear_caches()


@pytest.fixture
def triangle_scene():
    """The builder ``make_triangle_scene``."""
    return make_triangle_scene


def make_triangle_scene(
    positions,
    normals=None,
    *,
    width=16,
    height=16,
    interp="normals",
    lights=True,
    dtype=jnp.float32,
    ks=0.3,
):
    """A scene of given model-space triangles seen by an orthographic-like camera.

    Camera at (0, 0, -1000) looking down +z with a tiny FOV (w = 2 at z = 0), so that
    model (x, y) in [-2, 2] fill the image almost affinely (y up).
    """
    from diffgz.scene import Material, Mesh, make_scene

    positions = jnp.asarray(positions, dtype)
    if normals is None:
        normals = jnp.broadcast_to(jnp.asarray([0.0, 0.0, -1.0], dtype), positions.shape)
    f = lambda v: jnp.asarray(v, dtype)  # noqa: E731
    fov = float(2 * np.degrees(np.arctan(1 / 1000)))
    pairs = [((0.0, 0.0, -1.0), (0.5, 0.5, 0.5)), ((0.7071, 0.0, -0.7071), (0.3, 0.2, 0.1))]
    camera = dict(position=(0, 0, -1000), lookat=(0, 0, 0), worldup=(0, 1, 0), fov=fov)
    # A Material as it is: ks = 0 stays an array (material() would leave it out).
    material = Material(f([0.1] * 3), f([0.7] * 3), f([ks] * 3), f(8.0))
    return make_scene(
        Mesh(positions, jnp.asarray(normals, dtype)),
        camera=camera,
        lights=pairs if lights else (),
        ambient=(0.2, 0.2, 0.2),
        material=material,
        width=width,
        height=height,
        interp=interp,
    )
