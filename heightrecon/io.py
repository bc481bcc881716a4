"""Image files in and out through OpenImageIO, at their native pixel type.

OpenImageIO reports failure by return value, not by raising: every call here is checked and turned
into a `ValueError` that names the file.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np
import OpenImageIO as oiio


def read_image(path) -> np.ndarray:
    """Pixels of `path` at the file's native type, shape ``(H, W, channels)``."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such file.")
    image = oiio.ImageInput.open(str(path))
    if image is None:
        raise ValueError(f"{path}: cannot read as an image ({oiio.geterror() or 'unknown format'}).")
    try:
        spec = image.spec()
        pixels = image.read_image(0, 0, 0, spec.nchannels, oiio.UNKNOWN)
        if pixels is None:
            raise ValueError(f"{path}: the file is damaged or truncated ({image.geterror()}).")
    finally:
        image.close()
    pixels = np.asarray(pixels)
    if pixels.ndim == 2:
        pixels = pixels[:, :, None]
    return pixels


def write_image(path, pixels: np.ndarray, *, overwrite: bool = False, attributes: dict | None = None):
    """Write `pixels` ``(H, W)`` or ``(H, W, C)`` to `path`, atomically.

    The image goes to a temporary file in the same folder, renamed into place once complete, so an
    interrupted write never leaves a half-written file. An existing file is kept unless
    `overwrite`.
    """
    path = Path(path)
    if path.exists() and not overwrite:
        raise ValueError(f"{path}: file exists; pass overwrite=True (--overwrite) to replace it.")
    pixels = np.ascontiguousarray(pixels)
    if pixels.ndim == 2:
        pixels = pixels[:, :, None]  # a 2-D array would be written wrongly
    if pixels.ndim != 3:
        raise ValueError(f"pixels must have shape (H, W) or (H, W, C); got {pixels.shape}.")
    types = {np.dtype(np.uint8): oiio.UINT8, np.dtype(np.uint16): oiio.UINT16,
             np.dtype(np.float16): oiio.HALF, np.dtype(np.float32): oiio.FLOAT}
    if pixels.dtype not in types:
        raise ValueError(f"cannot store pixels of dtype {pixels.dtype}; use uint8, uint16 or float32.")
    height, width, channels = pixels.shape
    spec = oiio.ImageSpec(width, height, channels, types[pixels.dtype])
    spec.attribute("oiio:ColorSpace", "Raw")
    spec.attribute("oiio:UnassociatedAlpha", 1)
    for key, value in (attributes or {}).items():
        spec.attribute(key, value)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}-", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    try:
        out = oiio.ImageOutput.create(tmp)
        if out is None:
            raise ValueError(f"{path}: cannot write this format ({oiio.geterror()}).")
        if not out.open(tmp, spec):
            raise ValueError(f"{path}: cannot open for writing ({out.geterror()}).")
        ok = out.write_image(pixels)
        error = out.geterror()
        if not out.close() or not ok:
            raise ValueError(f"{path}: write failed ({error or out.geterror()}).")
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path
