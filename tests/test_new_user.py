"""What a new user meets first: --help without JAX, the compilation cache shared between
processes, meshes from .obj, .ply and arrays, a fit's result.scene.json, named history,
times that add up, and exit codes."""

from __future__ import annotations

import json
import os
import struct
import subprocess
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import diffgz
from diffgz.errors import InputFileError
from diffgz.meshes import load_mesh, mesh_from_arrays

ROOT = Path(__file__).resolve().parents[1]


def _python(code: str, **env) -> str:
    run = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env={**os.environ, **env},
        timeout=600,
    )
    assert run.returncode == 0, run.stderr[-2000:]
    return run.stdout


@pytest.mark.parametrize("cli", ["diffgz.cli", "fitting.cli"])
def test_help_imports_no_jax(cli):
    out = _python(
        f"import sys\nfrom {cli} import main\ntry:\n    main(['--help'])\nexcept SystemExit:\n    "
        "pass\nprint('JAX', 'jax' in sys.modules)"
    )
    assert "usage:" in out and out.strip().endswith("JAX False")


_CACHED_RENDER = """
import json, jax
from diffgz.cache import cache_counts, enable_compilation_cache
where = enable_compilation_cache()
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)  # keep every program
import diffgz
from diffgz.presets import sphere_scene
image = diffgz.render(sphere_scene(8, 16, width=32, height=32))
print(json.dumps({"dir": str(where), "sum": float(image.sum()), **cache_counts()}))
"""


@pytest.mark.slow
def test_a_second_process_reads_the_first_ones_programs(tmp_path):
    first = json.loads(_python(_CACHED_RENDER, DIFFGZ_CACHE_DIR=str(tmp_path)).splitlines()[-1])
    written = sorted(p.name for p in tmp_path.iterdir())
    assert first["dir"] == str(tmp_path) and first["hits"] == 0 and first["misses"] >= 1
    # the kernel's program too
    assert any(name.startswith("jit__render") for name in written), written
    second = json.loads(_python(_CACHED_RENDER, DIFFGZ_CACHE_DIR=str(tmp_path)).splitlines()[-1])
    assert second["hits"] == len(written) and second["misses"] == 0
    assert second["sum"] == first["sum"]
    off = json.loads(
        _python(_CACHED_RENDER, DIFFGZ_CACHE_DIR=str(tmp_path), DIFFGZ_CACHE="0").splitlines()[-1]
    )
    assert off["dir"] == "None" and off["hits"] == 0


@pytest.mark.slow
def test_programs_are_read_back_without_tracing(tmp_path, monkeypatch):
    """diffgz.programs: the first run exports the program, a later one reads it back and
    never traces the function; a damaged file is replaced; another size is another key."""
    from diffgz import cache, programs
    from diffgz.presets import sphere_scene

    pytest.importorskip("flatbuffers")
    monkeypatch.setitem(cache._state, "dir", tmp_path)
    scene = sphere_scene(8, 16, width=24, height=20)
    traced = []

    def fn(s):
        traced.append(s.width)
        return diffgz.display(diffgz.render(s))

    want = np.asarray(diffgz.display(diffgz.render(scene)))
    first = np.asarray(programs.run("test", fn, scene))
    stored = sorted(p.name for p in (tmp_path / "programs").iterdir())
    assert traced == [24] and len(stored) == 2, stored  # the program and its FFI targets
    np.testing.assert_array_equal(first, want)
    np.testing.assert_array_equal(np.asarray(programs.run("test", fn, scene)), want)
    assert traced == [24]  # read back: not traced again
    program = next((tmp_path / "programs").glob("*.jaxexport"))
    program.write_bytes(b"not a program")
    np.testing.assert_array_equal(np.asarray(programs.run("test", fn, scene)), want)
    assert traced == [24, 24] and program.stat().st_size > 100  # traced anew, written again
    other = scene.replace(width=16)
    assert programs.run("test", fn, other).shape == (20, 16, 3)
    assert traced == [24, 24, 16] and len(list((tmp_path / "programs").iterdir())) == 4

    def unexportable(s):
        traced.append("callback")
        return jax.pure_callback(lambda a: a, jax.ShapeDtypeStruct((), jnp.float32), s.fov)

    for _ in range(2):  # tried once, then noted as not exportable: fn itself, without a try
        assert float(programs.run("callback", unexportable, scene.camera)) == float(
            scene.camera.fov
        )
    assert traced[3:] == ["callback"] * 3
    traced[3:] = []
    monkeypatch.setitem(cache._state, "dir", None)  # the cache off: fn itself, every time
    np.testing.assert_array_equal(np.asarray(programs.run("test", fn, scene)), want)
    assert traced == [24, 24, 16, 24]


def test_a_process_keeps_the_programs_it_used_last(monkeypatch):
    """``programs.compiled`` returns the program it compiled for the same name and shapes,
    keeps the READY_MAX used last (the oldest go first), and ``clear`` forgets them."""
    from diffgz import cache, programs

    monkeypatch.setitem(cache._state, "dir", None)  # in memory only
    monkeypatch.setattr(programs, "READY_MAX", 2)
    programs.clear()
    traced = []

    def make(n):
        return programs.compiled(f"add-{n}", lambda x: traced.append(n) or x + n, jnp.float32(0))

    assert [float(make(n)(jnp.float32(1))[0]) for n in (1, 2, 1)] == [2.0, 3.0, 2.0]
    assert traced == [1, 2]  # the second add-1: the program compiled first
    make(3)  # add-2, used longest ago, goes
    assert len(programs._READY) == 2 and traced == [1, 2, 3]
    make(1), make(2)
    assert traced == [1, 2, 3, 2]
    programs.clear()
    make(1)
    assert traced == [1, 2, 3, 2, 1] and len(programs._READY) == 1
    programs.clear()


@pytest.mark.slow
def test_a_fits_programs_are_read_back_without_tracing(tmp_path, monkeypatch):
    """A second fit of the same problem takes the programs the first compiled, in the same
    process; in another (a second README fit) it reads its solver steps, its Jacobian
    program (which LM's steps call) and its analysis back (``diffgz.programs.compiled``):
    nothing is traced, the fit is the same iterate for iterate, and no program (not LM's,
    with its LAPACK calls) was left out."""
    from diffgz import cache, programs
    from diffgz.presets import default_scene
    from fitting.problem import Problem, build_problem, synthetic_target
    from fitting.solvers import solve

    pytest.importorskip("flatbuffers")
    monkeypatch.setitem(cache._state, "dir", tmp_path)
    scene = default_scene(24, 24)
    target = synthetic_target(scene, quantize=True)
    traced = []
    image = Problem._image
    monkeypatch.setattr(Problem, "_image", lambda self, *a: traced.append(1) or image(self, *a))

    def fit():
        problem = build_problem(scene, target, "kd,ks", "kd=0.4,ks=0.5", cache=False)
        return solve(problem, max_steps=6)

    first = fit()
    stored = {p.name.split("-")[1] for p in (tmp_path / "programs").glob("fit-*.jaxexport")}
    assert stored == {"init", "step", "jacobian", "linearised"}, stored
    records = [json.loads(p.read_text()) for p in (tmp_path / "programs").glob("fit-*.json")]
    assert all("ffi_targets" in r for r in records), records  # none noted as not exportable
    n_traced = len(traced)
    assert n_traced > 0
    looked_up, lookup = [], programs._program
    monkeypatch.setattr(programs, "_program", lambda *a: looked_up.append(a[0]) or lookup(*a))
    again = fit()  # this process's programs: none looked up on disk, none traced
    assert looked_up == [] and len(traced) == n_traced and again.q.tolist() == first.q.tolist()
    programs.clear()  # as a second process: read back from the folder
    second = fit()
    assert {"fit-init", "fit-step", "fit-jacobian", "fit-linearised"} <= set(looked_up)
    assert len(traced) == n_traced  # read back: the residual was not traced again
    assert [h["loss"] for h in second.history] == [h["loss"] for h in first.history]
    np.testing.assert_array_equal(second.q, first.q)
    np.testing.assert_array_equal(second.q_stderr, first.q_stderr)


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["hard", "soft"])
def test_kept_compact_raster_is_the_compact_raster(mode, tmp_path, monkeypatch):
    """``programs.compact`` (a fit's fixed raster, kept on disk) gives the rows that
    ``compact(rasterize(...))`` gives, leaf for leaf, read back as well as traced."""
    from diffgz import cache, programs
    from diffgz.presets import default_scene

    pytest.importorskip("flatbuffers")
    monkeypatch.setitem(cache._state, "dir", tmp_path)
    scene = default_scene(40, 32)
    soft = dict(sigma=0.5, gamma=0.01, K=4) if mode == "soft" else {}
    want = diffgz.compact(diffgz.rasterize(scene, mode, **soft))
    for _ in range(2):  # exported, then read back
        programs.clear()  # from the folder, not this process's
        got = programs.compact(scene, mode, **soft)
        assert got.layout == want.layout and got.image_shape == want.image_shape == (32, 40)
        assert jax.tree_util.tree_structure(got) == jax.tree_util.tree_structure(want)
        for a, b in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(want)):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert len(list((tmp_path / "programs").glob("raster-*.jaxexport"))) == 2


QUAD = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])


def test_obj_with_normals_per_corner_and_polygons(tmp_path):
    path = tmp_path / "quad.obj"
    path.write_text(
        "# a quad and a triangle\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\n"
        "vn 1 0 0\nvn 0 1 0\nvt 0 0\nf 1/1/1 2/1/2 3/1/1 4/1/2\nf -1//2 1//1 2//1\n"
    )
    mesh = load_mesh(path)
    assert not mesh.computed_normals and mesh.positions.shape == (3, 3, 3)
    # a fan from corner 1
    np.testing.assert_array_equal(mesh.positions[:2], QUAD[[[0, 1, 2], [0, 2, 3]]])
    # the file's, as given
    np.testing.assert_array_equal(mesh.normals[0], [[1, 0, 0], [0, 1, 0], [1, 0, 0]])
    # -1: the last vertex
    np.testing.assert_array_equal(mesh.positions[2], [[0, 0, 1], [0, 0, 0], [1, 0, 0]])


def test_obj_without_normals_gets_area_weighted_ones(tmp_path):
    path = tmp_path / "roof.obj"
    # Two faces meeting at an edge, one four times the area of the other.
    path.write_text("v 0 0 0\nv 0 1 0\nv 1 0 0\nv 0 0 4\nf 1 2 3\nf 1 4 2\n")
    mesh = load_mesh(path)
    assert mesh.computed_normals
    a, b = np.array([0.0, 0, -1]), np.array([-1.0, 0, 0])  # unit normals of the two faces
    shared = (0.5 * a + 2.0 * b) / np.linalg.norm(0.5 * a + 2.0 * b)  # areas 0.5 and 2
    np.testing.assert_allclose(mesh.normals[0, 0], shared, atol=1e-12)
    np.testing.assert_allclose(mesh.normals[0, 2], a, atol=1e-12)  # vertex 3 is only in face 1


def test_obj_errors_name_the_line(tmp_path):
    path = tmp_path / "bad.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nf 1 2 7\n")
    with pytest.raises(InputFileError, match=r"bad.obj:3: f: vertex index 7 out of range"):
        load_mesh(path)
    path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nvn 0 0 1\nf 1//1 2//1 3//1\nf 1 2 3\n")
    with pytest.raises(InputFileError, match="some face corners have normals"):
        load_mesh(path)


def _ply_header(fmt, n_vertices, n_faces, normals):
    props = "property float x\nproperty float y\nproperty float z\n"
    if normals:
        props += "property float nx\nproperty float ny\nproperty float nz\n"
    return (
        f"ply\nformat {fmt} 1.0\ncomment test\nelement vertex {n_vertices}\n{props}"
        f"element face {n_faces}\nproperty list uchar int vertex_indices\nend_header\n"
    ).encode()


def test_ply_ascii_with_normals_and_binary_without(tmp_path):
    normals = np.array([[0.0, 0, 1], [0, 0.6, 0.8], [0, 0, 1], [0.6, 0, 0.8]])
    rows = "\n".join(" ".join(f"{x:g}" for x in (*p, *n)) for p, n in zip(QUAD, normals))
    (tmp_path / "a.ply").write_bytes(
        _ply_header("ascii", 4, 1, True) + f"{rows}\n4 0 1 2 3\n".encode()
    )
    a = load_mesh(tmp_path / "a.ply")
    assert not a.computed_normals and a.positions.shape == (2, 3, 3)
    np.testing.assert_allclose(a.normals[1], normals[[0, 2, 3]], atol=1e-7)
    # Binary, big-endian, a quad and a triangle (mixed polygon sizes), no normals.
    body = b"".join(struct.pack(">3f", *p) for p in QUAD)
    body += struct.pack(">B4i", 4, 0, 1, 2, 3) + struct.pack(">B3i", 3, 0, 2, 3)
    (tmp_path / "b.ply").write_bytes(_ply_header("binary_big_endian", 4, 2, False) + body)
    b = load_mesh(tmp_path / "b.ply")
    assert b.computed_normals and b.positions.shape == (3, 3, 3)
    np.testing.assert_allclose(b.positions[2], QUAD[[0, 2, 3]])
    np.testing.assert_allclose(
        b.normals.reshape(-1, 3), np.broadcast_to([0.0, 0, 1], (9, 3)), atol=1e-12
    )
    (tmp_path / "c.ply").write_bytes(_ply_header("binary_little_endian", 4, 1, False)[:-12])
    with pytest.raises(InputFileError, match="not a PLY file"):
        load_mesh(tmp_path / "c.ply")


def test_mesh_from_arrays_and_a_scene_file_naming_an_obj(tmp_path):
    from diffgz.presets import sphere_scene, uv_sphere
    from diffgz.scene import scene_to_dict

    positions, normals = uv_sphere(6, 12)
    vertices, index = np.unique(positions.reshape(-1, 3).round(12), axis=0, return_inverse=True)
    faces = index.reshape(-1, 3)
    with pytest.raises(ValueError, match="vertex index out of range"):
        mesh_from_arrays(vertices, faces + len(vertices))
    mesh = diffgz.Mesh.from_arrays(vertices, faces)
    np.testing.assert_allclose(np.asarray(mesh.positions), positions, atol=1e-6)
    # On a sphere the area-weighted normals point outwards, close to the analytic ones.
    cosine = np.sum(np.asarray(mesh.normals) * normals, axis=-1)
    assert cosine.min() > 0.95
    obj = tmp_path / "ball.obj"
    obj.write_text(
        "".join(f"v {float(x)!r} {float(y)!r} {float(z)!r}\n" for x, y, z in vertices)
        + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in faces)
    )
    scene = sphere_scene(6, 12, width=24, height=24).replace(mesh=mesh)
    (tmp_path / "ball.json").write_text(json.dumps(scene_to_dict(scene, "ball.obj")))
    with pytest.warns(UserWarning, match="area-weighted"):
        loaded = diffgz.load_scene(tmp_path / "ball.json")
    np.testing.assert_array_equal(
        np.asarray(diffgz.render(loaded)), np.asarray(diffgz.render(scene))
    )


@pytest.fixture(scope="module")
def small_fit(tmp_path_factory):
    """A fit through the command line on a 32x32 scene file of our own (.asc mesh written
    by diffgz): its files, exit status and what it printed."""
    from fitting.cli import main
    from diffgz.asc import write_asc
    from diffgz.images import write_image
    from diffgz.presets import sphere_scene
    from diffgz.scene import scene_to_dict

    where = tmp_path_factory.mktemp("fit")
    scene = sphere_scene(8, 16, width=32, height=32)
    write_asc(where / "ball.asc", scene.mesh.positions, scene.mesh.normals)
    (where / "ball.json").write_text(json.dumps(scene_to_dict(scene, "ball.asc")))
    write_image(where / "target.png", np.asarray(diffgz.display(diffgz.render(scene))))
    (where / "out").mkdir()
    status = main(
        [
            "fit",
            str(where / "ball.json"),
            "--target",
            str(where / "target.png"),
            "--fit",
            "kd,ks",
            "--init",
            "kd=0.3,ks=0.6",
            "--quiet",
            "--out",
            str(where / "out" / "result.json"),
        ]
    )
    return where, status, scene


def test_result_scene_json_renders_the_fit(small_fit):
    where, status, scene = small_fit
    assert status == 0
    record = json.loads((where / "out" / "result.json").read_text())
    fitted = diffgz.load_scene(where / "out" / "result.scene.json")
    assert json.loads((where / "out" / "result.scene.json").read_text())["mesh"] == "../ball.asc"
    for name in ("kd", "ks"):
        np.testing.assert_allclose(
            np.asarray(getattr(fitted.material, name)),
            record["params"]["material"][name],
            rtol=1e-6,
        )
    # not fitted
    np.testing.assert_array_equal(np.asarray(fitted.material.ka), np.asarray(scene.material.ka))
    import imageio.v3 as iio

    again = np.asarray(diffgz.display(diffgz.render(fitted))) >> 4  # the PNG's 8 bits
    np.testing.assert_array_equal(again, iio.imread(where / "out" / "result.render.png"))


def test_history_entries_are_named_and_times_add_up(small_fit):
    where, _, _ = small_fit
    record = json.loads((where / "out" / "result.json").read_text())
    first, last = record["history"][0], record["history"][-1]
    assert set(first["params"]["material"]) == {"kd", "ks"}
    np.testing.assert_allclose(first["params"]["material"]["kd"], [0.3] * 3, rtol=1e-6)
    np.testing.assert_allclose(
        last["params"]["material"]["kd"], record["params"]["material"]["kd"], rtol=1e-6
    )
    assert [e["iter"] for e in record["history"]] == list(range(len(record["history"])))
    assert record["analysis_s"] > 0


def test_the_iteration_log_says_what_it_leaves_out_and_shows_the_last(capsys):
    """Past the first 10 iterations a line at most every PROGRESS_EVERY_S; the iterations in
    between are counted, and the last one is always shown."""
    from fitting.solvers import _progress

    report, finish = _progress(True, max_steps=100)
    entries = [
        {"iter": i, "time_s": 0.01 * i, "loss": 1.0 / (i + 1), "rmse": 0.1} for i in range(16)
    ]
    for e in entries:
        report(e)
    finish(entries[-1])
    finish(entries[-1])  # once shown, not again
    lines = capsys.readouterr().err.splitlines()
    shown = [int(line.split()[1]) for line in lines if line.lstrip().startswith("iter")]
    assert shown == list(range(11)) + [15]
    assert sum("(4 iterations not shown" in line for line in lines) == 1
    assert [line for line in lines if "more steps" in line][-1].split()[1] == "15"


@pytest.mark.slow
def test_solve_times_add_up_to_the_call():
    from fitting import build_problem, solve, synthetic_target
    from diffgz.presets import sphere_scene

    scene = sphere_scene(8, 16, width=32, height=32)
    problem = build_problem(scene, synthetic_target(scene), "kd", "kd=0.3")
    t0 = time.perf_counter()
    result = solve(problem, "lm")
    elapsed = time.perf_counter() - t0
    parts = result.compile_s + result.wall_s + result.analysis_s
    assert abs(parts - elapsed) <= 0.1 * elapsed, (parts, elapsed)


@pytest.mark.parametrize("argv, status, message", [
    (["fit", "--fit", "nonsense"], 2, "unknown parameter 'nonsense'"),
    (["fit", "--init", "kd=abc"], 2, "--init kd=abc: not a number"),
    (["fit", "--starts", "0"], 2, "--starts 0"),
    (["fit", "--out", "result.txt"], 2, "expected a .json path"),
    (["fit", "--schedule", "1,2"], 2, "--schedule 1,2: sigmas must decrease"),
    (["fit", "--K", "0"], 2, "--K 0: expected a positive number"),
    (["fit", "--correct", "-1"], 2, "--correct -1: expected 0 or more rounds"),
    (["fit", "--schedule", "1,0.5"], 2, "--schedule needs --mode soft and a fit that moves the camera"),
    (["fit", "no-such-scene.json", "--target", "t.png"], 1, "cannot read scene file"),
])  # fmt: skip
def test_exit_codes(argv, status, message, capsys, tmp_path, monkeypatch):
    from fitting.cli import main

    monkeypatch.chdir(tmp_path)
    assert main(argv) == status
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1, err


@pytest.mark.parametrize("module, argv, status, out", [
    ("fitting", ["nonsense"], 2, "invalid choice: 'nonsense'"),
    ("fitting", ["--version"], 0, "fitting (diffgz)"),
    ("diffgz", ["render", "--interp", "x"], 2, "invalid choice: 'x'"),
    ("diffgz", ["render", "no-such-scene.json"], 1, "cannot read scene file"),
])  # fmt: skip
def test_processes_end_with_the_commands_status_and_output(module, argv, status, out, tmp_path):
    """``python -m diffgz`` and ``python -m fitting`` end by ``diffgz.cli.exit_with`` (no
    wait for JAX's clean-up): the status is the command's, and what it printed is there."""
    run = subprocess.run(
        [sys.executable, "-m", module, *argv],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        timeout=300,
    )
    assert run.returncode == status, run.stderr
    assert out in run.stdout + run.stderr


def test_scene_to_dict_round_trips_every_value(tmp_path):
    import jax

    with jax.enable_x64(True):
        _round_trip(tmp_path)


def _round_trip(tmp_path):
    from diffgz.asc import write_asc
    from diffgz.presets import default_scene
    from diffgz.scene import scene_to_dict

    scene = default_scene(width=40, height=30, interp="color", dtype=jnp.float64)

    write_asc(tmp_path / "m.asc", scene.mesh.positions, scene.mesh.normals)
    (tmp_path / "s.json").write_text(json.dumps(scene_to_dict(scene, "m.asc")))
    back = diffgz.load_scene(tmp_path / "s.json", dtype=jnp.float64)
    for a, b in zip(*(jax_leaves(s) for s in (scene, back))):
        np.testing.assert_array_equal(a, b)
    assert (back.width, back.height, back.interp, back.background) == (
        scene.width,
        scene.height,
        scene.interp,
        scene.background,
    )


def jax_leaves(scene):
    import jax

    return [np.asarray(x) for x in jax.tree_util.tree_leaves(scene)]


def test_the_gauge_message_names_only_the_terms_the_scene_has():
    from diffgz.presets import sphere_scene
    from fitting import FitError, build_problem, synthetic_target

    scene = sphere_scene(4, 8, width=8, height=8)
    matte = scene.replace(
        material=scene.material.__class__(
            scene.material.ka, scene.material.kd, jnp.zeros(3), scene.material.spec
        )
    )
    with pytest.raises(
        FitError, match=r"per channel, kd \* a with every light colour"
    ) as matte_error:
        build_problem(matte, synthetic_target(matte), "kd,lights")
    assert "ks" not in str(matte_error.value)
    with pytest.raises(FitError, match=r"\(kd, ks\) \* a"):
        build_problem(scene, synthetic_target(scene), "kd,ks,lights")


def test_make_scene_fills_in_a_scene_files_defaults_and_checks_its_input(tmp_path):
    from diffgz.presets import uv_sphere
    from diffgz.scene import DEFAULT_MATERIAL, SceneError, make_scene

    positions, normals = uv_sphere(4, 8)
    mesh = diffgz.Mesh(jnp.asarray(positions, jnp.float32), jnp.asarray(normals, jnp.float32))
    asc = tmp_path / "ball.asc"
    asc.write_text(
        "".join(
            "triangle\n"
            + "".join(" ".join(f"{v!r}" for v in (*p, *n, 0.0, 0.0)) + "\n" for p, n in zip(tp, tn))
            for tp, tn in zip(positions.tolist(), normals.tolist())
        )
    )
    built = make_scene(mesh, width=20, height=12, interp="normals")
    loaded = diffgz.scene_from_dict(
        {"width": 20, "height": 12, "mesh": "ball.asc", "interp": "normals"}, tmp_path
    )
    leaves = lambda s: jax.tree_util.tree_flatten(s)  # noqa: E731
    (a, ta), (b, tb) = leaves(built), leaves(loaded)
    assert ta == tb  # the same static fields: the background, no lights, no matrices
    for x, y in zip(a, b):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-6, atol=1e-7)
    np.testing.assert_array_equal(np.asarray(built.material.kd), np.float32(DEFAULT_MATERIAL["kd"]))
    assert built.lights.direction.shape == (0, 3) and built.matrices.shape == (0, 4, 4)
    lit = make_scene(
        mesh, lights=[((0, 0, -1), (1, 1, 1))], material={"ks": (0, 0, 0)}, dtype=jnp.float64
    )
    # an all-zero Ks costs nothing
    assert lit.lights.color.shape == (1, 3) and lit.material.ks is None
    assert lit.dtype == jnp.float64 or not jax.config.jax_enable_x64  # float64 only where enabled
    assert make_scene(mesh, width=np.int64(2048), height=4).width == 2048  # past a file's 1024
    for bad, message in [(dict(width=0), "width: 0 is outside"), (dict(interp="phong"), "interp: expected"),
                         (dict(height=2.5), "height: expected an integer, got 2.5"),
                         (dict(background=(0, 0, 5000)), r"background\[2\]"),
                         (dict(ambient=(1, 1)), "expected \\(M, 4, 4\\) matrices")]:  # fmt: skip
        with pytest.raises(SceneError, match=message):
            make_scene(mesh, **bad)
