"""The display: 12-bit intensities (GzIntensity) and the files they are written to.

ctoi truncates: intensity = (int)(c * 4095) for c clamped to [0, 1] (SPEC.md, Output).
The PPM is ``P6 W H 255``, one whitespace byte, then RGB bytes ``intensity >> 4``.
"""

from __future__ import annotations

import io
import re
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from .errors import InputFileError

MAX_INTENSITY = 4095  # 12 bits


def ctoi(color):
    """Float colour in [0, 1] to the 12-bit intensity, by truncation (not rounding)."""
    return jnp.trunc(jnp.clip(color, 0, 1) * MAX_INTENSITY).astype(jnp.int32)


def background_color(background, dtype=jnp.float32):
    """A 12-bit background as the float colour whose ctoi is exactly that background."""
    return jnp.asarray(background, dtype) / MAX_INTENSITY


def to_8bit(display) -> np.ndarray:
    """12-bit display (H, W, 3) to the 8 bits the course's writer stores: ``value >> 4``."""
    return (np.asarray(display, dtype=np.int32) >> 4).astype(np.uint8)


def ppm_bytes(display) -> bytes:
    """The course's PPM file for a 12-bit display."""
    rgb = to_8bit(display)
    h, w = rgb.shape[:2]
    return f"P6 {w} {h} 255\n".encode("ascii") + rgb.tobytes()


def png_bytes(rgb) -> bytes:
    """An 8-bit RGB (H, W, 3) uint8 array as PNG bytes, through pypng: it imports in
    milliseconds and writes faster than imageio's Pillow writer at every size we render
    (256 to 2048 pixels square), which matters to a command line that writes one image."""
    import png

    h, w = rgb.shape[:2]
    out = io.BytesIO()
    png.Writer(w, h, greyscale=False, bitdepth=8).write(
        out, np.ascontiguousarray(rgb).reshape(h, w * 3)
    )
    return out.getvalue()


def write_image(path, display) -> Path:
    """Write a 12-bit display as ``.ppm`` (the course's format) or ``.png`` (8-bit, the
    same bytes). Raises InputFileError for an unwritable path or unknown extension."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".ppm", ".png"):
        raise InputFileError(path, "output must end in .ppm or .png")
    try:
        if suffix == ".ppm":
            path.write_bytes(ppm_bytes(display))
        else:
            path.write_bytes(png_bytes(to_8bit(display)))
    except OSError as err:
        raise InputFileError(path, f"cannot write image: {err.strerror or err}") from None
    return path


_PPM_HEADER = re.compile(rb"P6\s+(\d+)\s+(\d+)\s+(\d+)\s")


def read_ppm(path) -> np.ndarray:
    """Read a binary PPM (P6, maxval < 256) as uint8 (H, W, 3).

    Tolerates the course's quirks: any single whitespace byte after the header (tri.*.ppm
    end it with CR) and trailing bytes past W x H pixels.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as err:
        raise InputFileError(path, f"cannot read image: {err.strerror or err}") from None
    m = _PPM_HEADER.match(data)
    if not m:
        raise InputFileError(path, "not a binary PPM (expected a 'P6 W H 255' header)", line=1)
    w, h, maxval = (int(g) for g in m.groups())
    if maxval > 255:
        raise InputFileError(path, f"16-bit PPM (maxval {maxval}) is not supported", line=1)
    body = data[m.end() : m.end() + w * h * 3]
    if len(body) < w * h * 3:
        raise InputFileError(path, f"truncated PPM: {len(body)} of {w * h * 3} pixel bytes")
    return np.frombuffer(body, np.uint8).reshape(h, w, 3).copy()
