"""Target images: read, check against the scene, and model their quantisation.

An HW4 display pixel v (8-bit) is ``intensity >> 4`` with ``intensity = trunc(c * 4095)``,
so it stands for every colour c in [16 v / 4095, (16 v + 16) / 4095); the target colour
is that bin's centre (16 v + 8) / 4095. Reading it as v / 255 instead is biased low by up
to 8 / 4095 and skews the fit (Kd by about 0.4% on the teapot). A generic image
("linear") maps v / (2^bits - 1). Float arrays from Python are used as given.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from diffgz.images import MAX_INTENSITY, read_ppm
from diffgz.errors import InputFileError

from .errors import FitArgumentError, FitError

ENCODINGS = ("auto", "hw4", "linear")


@dataclasses.dataclass(frozen=True)
class Target:
    """A target image (H, W, 3) float in the renderer's colour units, with its origin."""

    image: np.ndarray
    source: str  # file path or "<array>"
    encoding: str  # hw4, linear or float
    bits: int | None  # 8 or 16 for files and integer arrays

    @property
    def noise(self) -> float | None:
        """The standard deviation of the quantisation error (a uniform error over one bin,
        step / sqrt(12)): an 8-bit HW4 display's bin is 16 / 4095 wide, a linear image's
        1 / (2^bits - 1); None for float targets (noise unknown)."""
        if self.bits is None:
            return None
        step = 16 / MAX_INTENSITY if self.encoding == "hw4" else 1 / (2**self.bits - 1)
        return step / 12**0.5


def decode(values: np.ndarray, encoding: str = "auto", source: str = "<array>") -> Target:
    """An (H, W, 3) image array to a Target: integers through ``encoding``, floats as given.

    auto: 8-bit images are HW4 displays (bin centres), 16-bit ones linear. An RGBA image
    must be opaque; its alpha is dropped.
    """
    if encoding not in ENCODINGS:
        raise FitArgumentError(
            f"unknown target encoding {encoding!r}: expected one of {', '.join(ENCODINGS)}"
        )
    a = np.asarray(values)
    if a.ndim == 2 or (a.ndim == 3 and a.shape[-1] in (1, 2)):
        raise FitError(f"{source}: a single-channel (grey) image; the target must be RGB")
    if a.ndim != 3 or a.shape[-1] not in (3, 4):
        raise FitError(f"{source}: expected an RGB image (H, W, 3), got shape {a.shape}")
    if a.shape[-1] == 4:
        opaque = np.iinfo(a.dtype).max if np.issubdtype(a.dtype, np.integer) else 1.0
        if not np.all(a[..., 3] == opaque):
            raise FitError(f"{source}: RGBA with transparent pixels; the target must be opaque RGB")
        a = a[..., :3]
    if np.issubdtype(a.dtype, np.floating):
        if not np.all(np.isfinite(a)):
            raise FitError(f"{source}: the target has NaN or Inf values")
        if a.size and (a.max() > 1.5 or a.min() < -0.5):
            raise FitError(
                f"{source}: float values from {a.min():g} to {a.max():g}; a float target is in "
                "colour units [0, 1] (divide 8-bit values by 255, or pass the integer array)"
            )
        return Target(np.asarray(a, np.float64), source, "float", None)
    if a.dtype == np.uint8:
        bits = 8
    elif a.dtype == np.uint16:
        bits = 16
    else:
        raise FitError(
            f"{source}: unsupported pixel type {a.dtype} (8- or 16-bit unsigned, or float)"
        )
    if encoding == "auto":
        encoding = "hw4" if bits == 8 else "linear"
    if encoding == "hw4":
        if bits != 8:
            raise FitError(
                f"{source}: the hw4 encoding is for 8-bit images (intensity >> 4), this one is "
                f"{bits}-bit"
            )
        image = (16 * a.astype(np.float64) + 8) / MAX_INTENSITY
    else:
        image = a.astype(np.float64) / (2**bits - 1)
    return Target(image, source, encoding, bits)


def read_target(path, encoding: str = "auto") -> Target:
    """A target from a .ppm (8-bit P6) or .png (8- or 16-bit) file."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".ppm":
        return decode(read_ppm(path), encoding, str(path))
    if suffix != ".png":
        raise InputFileError(path, "target must be a .ppm or .png image")
    import imageio.v3 as iio

    try:
        raw = path.read_bytes()
    except OSError as err:
        raise InputFileError(path, f"cannot read image: {err.strerror or err}") from None
    if len(raw) > 25 and raw[:8] == b"\x89PNG\r\n\x1a\n" and raw[24] == 16:
        return decode(_read_png16(path, raw), encoding, str(path))
    try:
        data = iio.imread(raw, extension=".png")
    except Exception as err:  # imageio's decoders raise assorted types on corrupt files
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise InputFileError(path, f"not a readable PNG ({first})") from None
    return decode(data, encoding, str(path))


def _read_png16(path, raw: bytes) -> np.ndarray:
    """A 16-bit PNG as uint16 (H, W, channels), through pypng: imageio's Pillow reader
    silently truncates 16-bit RGB to 8 bits."""
    import png

    try:
        width, height, rows, info = png.Reader(bytes=raw).asDirect()
        data = np.vstack([np.asarray(row, np.uint16) for row in rows])
    except Exception as err:
        raise InputFileError(path, f"not a readable PNG ({type(err).__name__}: {err})") from None
    return data.reshape(height, width, info["planes"])


def as_target(value, encoding: str = "auto") -> Target:
    """A Target from a path, an array or a Target."""
    if isinstance(value, Target):
        return value
    if isinstance(value, (str, Path)):
        return read_target(value, encoding)
    return decode(np.asarray(value), encoding)


def check_size(target: Target, width: int, height: int) -> None:
    h, w = target.image.shape[:2]
    if (w, h) != (width, height):
        raise FitError(
            f"{target.source}: the target is {w}x{h}, the scene renders {width}x{height}"
        )
