"""Meshes from files and arrays: the course's ``.asc``, Wavefront ``.obj`` and ``.ply``
(ASCII and binary), and ``mesh_from_arrays`` (``Mesh.from_arrays``).

Polygons are triangulated as fans from their first corner. Vertex normals are used where the
file has them (OBJ ``vn`` per corner, PLY ``nx ny nz`` per vertex); where it has none they
are computed, each vertex's the area-weighted sum of the normals of the triangles around it
(``TriangleMesh.computed_normals`` says so). Readers are ours: trimesh, tried first,
replaces a file's vertex normals with its own when they disagree with the winding, and a
renderer must shade with the normals it was given.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path
from typing import NamedTuple

import numpy as np

from .asc import read_asc
from .errors import InputFileError

MESH_SUFFIXES = (".asc", ".obj", ".ply")


class TriangleMesh(NamedTuple):
    """positions, normals: (T, 3, 3) float64 model space, per triangle corner."""

    positions: np.ndarray
    normals: np.ndarray
    computed_normals: bool  # the file (or the caller) gave none: area-weighted


def load_mesh(path) -> TriangleMesh:
    """Read an .asc, .obj or .ply mesh (InputFileError naming the file, and the line where
    there is one)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".asc":
        asc = read_asc(path)
        return TriangleMesh(asc.positions, asc.normals, False)
    if suffix not in MESH_SUFFIXES:
        raise InputFileError(
            path,
            f"unknown mesh format {suffix or '(no suffix)'}: expected {', '.join(MESH_SUFFIXES)}",
        )
    try:
        data = path.read_bytes()
    except OSError as err:
        raise InputFileError(path, f"cannot read mesh file: {err.strerror or err}") from None
    return _read_obj(data, path) if suffix == ".obj" else _read_ply(data, path)


def mesh_from_arrays(vertices, faces, normals=None) -> TriangleMesh:
    """Triangles from vertices (V, 3), faces (F, n >= 3) or a list of index sequences
    (polygons, fan-triangulated), and optional per-vertex normals (V, 3)."""
    v = np.asarray(vertices, np.float64)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"vertices: expected shape (V, 3), got {v.shape}")
    tri = _fans(faces, len(v), "faces")
    if normals is None:
        return TriangleMesh(v[tri], area_weighted_normals(v, tri)[tri], True)
    n = np.asarray(normals, np.float64)
    if n.shape != v.shape:
        raise ValueError(f"normals: expected one per vertex, shape {v.shape}, got {n.shape}")
    return TriangleMesh(v[tri], n[tri], False)


def area_weighted_normals(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(V, 3) unit vertex normals: the sum of the adjacent triangles' cross products (twice
    their area times their unit normal), normalised; (0, 0, 0) for a vertex of no area."""
    p = vertices[triangles]
    cross = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    total = np.zeros_like(vertices)
    for corner in range(3):
        np.add.at(total, triangles[:, corner], cross)
    length = np.linalg.norm(total, axis=1, keepdims=True)
    return np.divide(total, length, out=np.zeros_like(total), where=length > 0)


def _fans(faces, n_vertices: int, what: str) -> np.ndarray:
    """(T, 3) vertex indices of the fan triangulation of each face."""
    if isinstance(faces, np.ndarray) and faces.ndim == 2:
        polygons = faces.astype(np.int64)
        if polygons.shape[1] < 3:
            raise ValueError(f"{what}: a face needs at least 3 corners, got {polygons.shape[1]}")
        k = polygons.shape[1]
        tri = np.stack(
            [np.repeat(polygons[:, :1], k - 2, 1), polygons[:, 1:-1], polygons[:, 2:]], -1
        ).reshape(-1, 3)
    else:
        rows = []
        for i, face in enumerate(faces):
            face = [int(x) for x in face]
            if len(face) < 3:
                raise ValueError(f"{what}[{i}]: a face needs at least 3 corners, got {len(face)}")
            rows.extend((face[0], face[j], face[j + 1]) for j in range(1, len(face) - 1))
        tri = np.asarray(rows, np.int64).reshape(-1, 3)
    if tri.size and (tri.min() < 0 or tri.max() >= n_vertices):
        raise ValueError(f"{what}: vertex index out of range 0..{n_vertices - 1}")
    return tri


def _read_obj(data: bytes, path: Path) -> TriangleMesh:
    vertices, normals, corners = [], [], []  # corners: per triangle, 3 (vertex, normal)
    for number, raw in enumerate(data.decode("utf-8", "replace").splitlines(), 1):
        words = raw.split("#", 1)[0].split()
        if not words:
            continue
        try:
            if words[0] == "v":
                vertices.append([float(x) for x in words[1:4]])
            elif words[0] == "vn":
                normals.append([float(x) for x in words[1:4]])
            elif words[0] == "f":
                face = [_obj_corner(w, len(vertices), len(normals)) for w in words[1:]]
                if len(face) < 3:
                    raise ValueError(f"a face needs at least 3 corners, got {len(face)}")
                corners.extend((face[0], face[j], face[j + 1]) for j in range(1, len(face) - 1))
        except (ValueError, IndexError) as err:
            raise InputFileError(path, f"{words[0]}: {err}", line=number) from None
    if not corners:
        raise InputFileError(path, "no faces")
    c = np.asarray(corners, np.int64)  # (T, 3, 2)
    v = np.asarray(vertices, np.float64)
    has_normal = c[..., 1] >= 0
    if has_normal.all():
        return TriangleMesh(v[c[..., 0]], np.asarray(normals, np.float64)[c[..., 1]], False)
    if has_normal.any():
        raise InputFileError(path, "some face corners have normals (v//vn) and some do not")
    return TriangleMesh(v[c[..., 0]], area_weighted_normals(v, c[..., 0])[c[..., 0]], True)


def _obj_corner(word: str, n_vertices: int, n_normals: int):
    """'v', 'v/t', 'v//n' or 'v/t/n' (1-based, or negative from the end) -> (v, n or -1)."""
    parts = word.split("/")
    v = _obj_index(parts[0], n_vertices, "vertex")
    n = _obj_index(parts[2], n_normals, "normal") if len(parts) > 2 and parts[2] else -1
    return v, n


def _obj_index(text: str, count: int, what: str) -> int:
    i = int(text)
    k = i - 1 if i > 0 else count + i
    if not 0 <= k < count:
        raise ValueError(f"{what} index {i} out of range (there are {count} so far)")
    return k


_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
              "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
              "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}  # fmt: skip


def _read_ply(data: bytes, path: Path) -> TriangleMesh:
    end = re.search(rb"end_header\r?\n", data)
    if not data.startswith(b"ply") or end is None:
        raise InputFileError(path, "not a PLY file (no 'ply' ... 'end_header')")
    header = data[: end.start()].decode("ascii", "replace").splitlines()
    body = data[end.end() :]
    fmt = None
    elements = []  # [name, count, [(name, type) or (name, count type, item type)]]
    for number, line in enumerate(header, 1):
        words = line.split()
        if not words or words[0] in ("ply", "comment", "obj_info"):
            continue
        if words[0] == "format":
            fmt = words[1] if len(words) > 1 else ""
        elif words[0] == "element" and len(words) == 3:
            elements.append([words[1], int(words[2]), []])
        elif words[0] == "property" and elements:
            bad = [w for w in words[1:-1] if w not in _PLY_TYPES and w != "list"]
            if bad:
                raise InputFileError(path, f"unknown property type {bad[0]!r}", line=number)
            elements[-1][2].append(tuple(words[1:]))
        else:
            raise InputFileError(path, f"unexpected header line {line.strip()!r}", line=number)
    order = {"binary_little_endian": "<", "binary_big_endian": ">", "ascii": None}
    if fmt not in order:
        raise InputFileError(path, f"unknown PLY format {fmt!r}")
    read = _ply_ascii if fmt == "ascii" else _ply_binary
    try:
        tables = read(body, elements, order[fmt])
    except (ValueError, IndexError) as err:
        raise InputFileError(path, f"malformed {fmt} body: {err}") from None
    if "vertex" not in tables or "face" not in tables:
        raise InputFileError(path, "expected a vertex and a face element")
    vertex, faces = tables["vertex"], tables["face"]
    try:
        v = np.stack([vertex[k] for k in "xyz"], -1).astype(np.float64)
        polygons = next(faces[k] for k in ("vertex_indices", "vertex_index") if k in faces)
    except (KeyError, StopIteration):
        raise InputFileError(path, "expected vertex x, y, z and face vertex_indices") from None
    normals = np.stack([vertex[k] for k in ("nx", "ny", "nz")], -1) if "nx" in vertex else None
    try:
        return mesh_from_arrays(v, polygons, normals)
    except ValueError as err:
        raise InputFileError(path, str(err)) from None


def _ply_ascii(body: bytes, elements, _order):
    words = body.split()
    at, tables = 0, {}
    for name, count, props in elements:
        table = {p[-1]: [] for p in props}
        for _ in range(count):
            for p in props:
                if p[0] == "list":
                    n = int(words[at])
                    table[p[-1]].append([int(w) for w in words[at + 1 : at + 1 + n]])
                    at += 1 + n
                else:
                    table[p[-1]].append(float(words[at]))
                    at += 1
        tables[name] = {k: (v if any(p[0] == "list" and p[-1] == k for p in props) else np.asarray(v))
                        for k, v in table.items()}  # fmt: skip
    return tables


def _ply_binary(body: bytes, elements, order):
    at, tables = 0, {}
    for name, count, props in elements:
        if all(p[0] != "list" for p in props):
            dtype = np.dtype([(p[1], order + _PLY_TYPES[p[0]]) for p in props])
            rows = np.frombuffer(body, dtype, count, at)
            at += dtype.itemsize * count
            tables[name] = {p[1]: rows[p[1]] for p in props}
        elif len(props) == 1:  # a face element: one list per row
            _, count_type, item_type, key = props[0]
            ct, it = (
                np.dtype(order + _PLY_TYPES[count_type]),
                np.dtype(order + _PLY_TYPES[item_type]),
            )
            first = int(np.frombuffer(body, ct, 1, at)[0]) if count else 0
            uniform = np.dtype([("n", ct), ("i", it, (first,))])
            rows = (
                np.frombuffer(body, uniform, count, at)
                if count * uniform.itemsize <= len(body) - at
                else None
            )
            if rows is not None and np.all(rows["n"] == first):
                tables[name] = {key: rows["i"].astype(np.int64)}
                at += uniform.itemsize * count
            else:  # mixed polygon sizes: row by row
                lists = []
                for _ in range(count):
                    n = int(np.frombuffer(body, ct, 1, at)[0])
                    lists.append(np.frombuffer(body, it, n, at + ct.itemsize).tolist())
                    at += ct.itemsize + n * it.itemsize
                tables[name] = {key: lists}
        else:
            raise ValueError(f"element {name!r} mixes lists with other properties")
    return tables


if __name__ == "__main__":  # python -m diffgz.meshes FILE: what was read
    m = load_mesh(sys.argv[1])
    normals = "computed (area-weighted)" if m.computed_normals else "from the file"
    print(f"{len(m.positions)} triangles, normals {normals}")
