"""The course's ``.asc`` triangle files.

Format (SPEC.md, Inputs): each triangle is one word (``triangle``, or the first one's
``triangle----------real_tepot_starts_here---...``) followed by 3 vertex records of 8 numbers
``x y z nx ny nz u v`` in model space. Fields are split on any whitespace; line ends may be
CR, LF or CRLF (pot4.asc uses CR only), so nothing relies on them except error messages.
"""

from __future__ import annotations

import bisect
import re
from pathlib import Path
from typing import NamedTuple

import numpy as np

from .errors import InputFileError

_TOKEN = re.compile(r"\S+")
_LINE_BREAK = re.compile(r"\r\n|\r|\n")
NUMBERS_PER_TRIANGLE = 24  # 3 vertices x (x y z nx ny nz u v)


class AscMesh(NamedTuple):
    """Triangles read from an ``.asc`` file, as float64 numpy arrays.

    positions: (T, 3, 3) model-space vertex positions.
    normals:   (T, 3, 3) model-space vertex normals, as written (not normalised).
    uvs:       (T, 3, 2) texture coordinates.
    """

    positions: np.ndarray
    normals: np.ndarray
    uvs: np.ndarray


def _is_number(token: str) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


def parse_asc(text: str, path="<string>") -> AscMesh:
    """Parse the text of an ``.asc`` file; errors name ``path`` and the 1-based line."""
    line_starts = [0] + [m.end() for m in _LINE_BREAK.finditer(text)]

    def line_of(offset: int) -> int:
        return bisect.bisect_right(line_starts, offset)

    tokens = [(m.group(), m.start()) for m in _TOKEN.finditer(text)]
    if not tokens:
        raise InputFileError(path, "empty file: no triangles", line=1)
    records = []
    i = 0
    while i < len(tokens):
        word, offset = tokens[i]
        triangle = len(records) + 1
        if _is_number(word):
            raise InputFileError(
                path,
                f"expected a triangle word (e.g. 'triangle') to start triangle {triangle}, "
                f"found the number {word!r} (too many numbers in the triangle before?)",
                line=line_of(offset),
            )
        fields = tokens[i + 1 : i + 1 + NUMBERS_PER_TRIANGLE]
        values = []
        for k, (field, field_offset) in enumerate(fields):
            vertex, column = divmod(k, 8)
            name = "x y z nx ny nz u v".split()[column]
            try:
                value = float(field)
            except ValueError:
                if field.lower().startswith("triangle"):
                    reason = (
                        f"truncated triangle {triangle}: the next triangle's word "
                        f"{field!r} comes after only {k} of its {NUMBERS_PER_TRIANGLE} numbers"
                    )
                else:
                    reason = (
                        f"triangle {triangle}, vertex {vertex + 1}, field {name}: "
                        f"{field!r} is not a number"
                    )
                raise InputFileError(path, reason, line=line_of(field_offset)) from None
            if not np.isfinite(value):
                raise InputFileError(
                    path,
                    f"triangle {triangle}, vertex {vertex + 1}, field {name}: "
                    f"{field!r} is not a finite number",
                    line=line_of(field_offset),
                )
            values.append(value)
        if len(values) < NUMBERS_PER_TRIANGLE:
            raise InputFileError(
                path,
                f"truncated triangle {triangle}: the file ends after {len(values)} of its "
                f"{NUMBERS_PER_TRIANGLE} numbers (3 vertices x 8)",
                line=line_of((fields[-1] if fields else tokens[i])[1]),
            )
        records.append(values)
        i += 1 + NUMBERS_PER_TRIANGLE
    data = np.asarray(records, dtype=np.float64).reshape(-1, 3, 8)
    return AscMesh(positions=data[:, :, 0:3], normals=data[:, :, 3:6], uvs=data[:, :, 6:8])


def read_asc(path) -> AscMesh:
    """Read an ``.asc`` file. Raises :class:`InputFileError` naming the file and line."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as err:
        raise InputFileError(path, f"cannot read mesh file: {err.strerror or err}") from None
    try:
        text = raw.decode("ascii")
    except UnicodeDecodeError as err:
        prefix = raw[: err.start].decode("latin-1")
        line = len(_LINE_BREAK.findall(prefix)) + 1
        raise InputFileError(path, "not a text .asc file (non-ASCII byte)", line=line) from None
    return parse_asc(text, path)


def write_asc(path, positions, normals, uvs=None) -> Path:
    """Write triangles (T, 3, 3) positions and normals (and (T, 3, 2) uvs, default 0) as an
    ``.asc`` file that ``read_asc`` reads back exactly (shortest round-trip decimals)."""
    p, n = np.asarray(positions, np.float64), np.asarray(normals, np.float64)
    uv = np.zeros(p.shape[:2] + (2,)) if uvs is None else np.asarray(uvs, np.float64)
    rows = np.concatenate([p, n, uv], axis=-1)  # (T, 3, 8)
    lines = []
    for triangle in rows:
        lines.append("triangle")
        lines.extend(" ".join(repr(float(x)) for x in vertex) for vertex in triangle)
    path = Path(path)
    path.write_text("\n".join(lines) + "\n")
    return path
