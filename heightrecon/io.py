"""Files in and out: normal maps and height images through OpenImageIO, and `.npy` arrays.

Readers return pixels at the file's native type and say what they found (bit depth, layout,
value range, colour tagging); writers never overwrite without being asked and never leave a
half-written file. OpenImageIO reports failure by return value, not by raising: every call here is
checked and turned into a `ValueError` that names the file and the problem.

Formats: PNG (8/16-bit), TIFF (8/16-bit, 32-bit float), OpenEXR (half, float) and `.npy`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import os
import tempfile
import warnings
from pathlib import Path

import numpy as np
import OpenImageIO as oiio

#: File suffixes the readers and writers accept.
SUFFIXES = (".png", ".tif", ".tiff", ".exr", ".npy")

#: Pixel types each format can store, by suffix.
_STORABLE = {
    ".png": (np.uint8, np.uint16),
    ".tif": (np.uint8, np.uint16, np.float32),
    ".tiff": (np.uint8, np.uint16, np.float32),
    ".exr": (np.float16, np.float32),
}
_OIIO_TYPES = {np.dtype(np.uint8): oiio.UINT8, np.dtype(np.uint16): oiio.UINT16,
               np.dtype(np.float16): oiio.HALF, np.dtype(np.float32): oiio.FLOAT}

#: Metadata keys heightrecon records in the files it writes.
OFFSET_KEY, SCALE_KEY = "heightrecon:offset", "heightrecon:scale"
CONVENTION_KEY, ROUNDING_KEY = "heightrecon:convention", "heightrecon:rounding"
SCHEME_KEY, BOUNDARY_KEY, SIGMA_KEY = "heightrecon:scheme", "heightrecon:boundary", "heightrecon:sigma"

_DESCRIPTION_START = "heightrecon metadata\n"

#: Smallest z kept when rebuilding z of a two-channel map (slopes are at most 1/Z_MIN).
Z_MIN = 1e-3


class NormalMapWarning(UserWarning):
    """A map that can be read but is probably not what its maker meant (e.g. saved as sRGB)."""


# --------------------------------------------------------------------------------------------
# Raw pixels


def _suffix(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix not in SUFFIXES:
        raise ValueError(
            f"{path}: unsupported file type {path.suffix or '(no suffix)'!r}; use one of "
            f"{', '.join(SUFFIXES)}."
        )
    return suffix


@contextlib.contextmanager
def _quiet_stderr():
    """Silence what C libraries (libpng) print on file descriptor 2 themselves.

    Their message is also in OpenImageIO's error string, which the `ValueError` carries.
    """
    try:
        saved = os.dup(2)
    except OSError:  # no stderr to silence
        yield
        return
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def _clean(message: str) -> str:
    lines = [line.strip() for line in (message or "").splitlines() if line.strip()]
    return "; ".join(dict.fromkeys(lines)) or "no detail given"


def _check_file(path: Path) -> None:
    if not path.exists():
        raise ValueError(f"{path}: no such file.")
    if not path.is_file():
        raise ValueError(f"{path}: not a file.")
    if path.stat().st_size == 0:
        raise ValueError(f"{path}: the file is empty.")


def _read_oiio(path: Path) -> tuple[np.ndarray, dict]:
    config = oiio.ImageSpec()
    config.attribute("oiio:UnassociatedAlpha", 1)  # keep colour under partial alpha as stored
    with _quiet_stderr():
        image = oiio.ImageInput.open(str(path), config)
    if image is None:
        raise ValueError(f"{path}: cannot read as an image ({_clean(oiio.geterror())}).")
    try:
        spec = image.spec()
        if spec.width <= 0 or spec.height <= 0 or spec.nchannels <= 0:
            raise ValueError(f"{path}: the image has no pixels.")
        with _quiet_stderr():
            pixels = image.read_image(0, 0, 0, spec.nchannels, oiio.UNKNOWN)
        if pixels is None or image.has_error:
            raise ValueError(f"{path}: the file is damaged or truncated ({_clean(image.geterror())}).")
        info = {attr.name: attr.value for attr in spec.extra_attribs}
        info["channels"] = tuple(spec.channelnames)
    finally:
        image.close()
    pixels = np.asarray(pixels)
    if pixels.ndim == 2:
        pixels = pixels[:, :, None]
    if pixels.shape != (spec.height, spec.width, spec.nchannels):
        raise ValueError(f"{path}: read {pixels.shape} pixels but the header says "
                         f"{(spec.height, spec.width, spec.nchannels)}; the file is damaged.")
    return pixels, info


def _read_npy(path: Path) -> tuple[np.ndarray, dict]:
    try:
        pixels = np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as error:
        raise ValueError(f"{path}: not a readable .npy array ({error}).") from None
    if pixels.ndim == 2:
        pixels = pixels[:, :, None]
    if pixels.ndim != 3 or 0 in pixels.shape:
        raise ValueError(f"{path}: expected an array of shape (H, W) or (H, W, C); got {pixels.shape}.")
    if pixels.dtype.kind not in "uif":
        raise ValueError(f"{path}: expected a numeric array; got dtype {pixels.dtype}.")
    names = {1: ("Y",), 2: ("R", "G"), 3: ("R", "G", "B"), 4: ("R", "G", "B", "A")}
    return pixels, {"channels": names.get(pixels.shape[2], tuple(f"c{k}" for k in range(pixels.shape[2])))}


def check_readable(path) -> Path:
    """Raise `ValueError` naming `path` unless it is a non-empty file of a supported type;
    returns `path`. A cheap check before any work; `read_pixels` makes it too."""
    path = Path(path)
    _suffix(path)
    _check_file(path)
    return path


def read_pixels(path) -> tuple[np.ndarray, dict]:
    """Pixels of `path` at the file's native type, shape ``(H, W, C)``, and its metadata.

    The metadata dict holds the file's attributes (including any ``heightrecon:*`` keys this package
    recorded) and ``"channels"``, the channel names. Raises `ValueError` naming the file if it is
    missing, empty, truncated, corrupt or of an unsupported type.
    """
    path = Path(path)
    suffix = _suffix(path)
    _check_file(path)
    if suffix == ".npy":
        return _read_npy(path)
    pixels, info = _read_oiio(path)
    for key, value in _description_attributes(info).items():
        info.setdefault(key, value)
    if suffix == ".png":
        info["png:colour_chunks"] = _png_colour_chunks(path)
    return pixels, info


def read_image(path) -> np.ndarray:
    """Pixels of `path` at the file's native type, always shape ``(H, W, channels)``."""
    return read_pixels(path)[0]


def _png_colour_chunks(path: Path) -> tuple[str, ...]:
    """The PNG chunks before the image data that tag colour: sRGB, iCCP, gAMA (as 'gAMA=1/2.2').

    OpenImageIO reports every PNG as sRGB whether tagged or not, so the chunks are read directly.
    """
    found = []
    with open(path, "rb") as f:
        if f.read(8) != b"\x89PNG\r\n\x1a\n":
            return ()
        while True:
            head = f.read(8)
            if len(head) < 8:
                break
            length, kind = int.from_bytes(head[:4], "big"), head[4:]
            if kind in (b"IDAT", b"IEND"):
                break
            body = f.read(length)
            f.seek(4, os.SEEK_CUR)
            if kind == b"sRGB" or kind == b"iCCP":
                found.append(kind.decode())
            elif kind == b"gAMA" and len(body) == 4:
                gamma = int.from_bytes(body, "big") / 100000
                found.append("gAMA=1/2.2" if abs(gamma - 1 / 2.2) < 0.01 else f"gAMA={gamma:g}")
    return tuple(found)


# --------------------------------------------------------------------------------------------
# Writing


def _check_storable(path: Path, suffix: str, dtype: np.dtype) -> None:
    allowed = _STORABLE[suffix]
    if dtype.type not in allowed:
        names = ", ".join(np.dtype(t).name for t in allowed)
        raise ValueError(f"{path}: {suffix} files store {names} pixels, not {dtype}; convert first "
                         "(write_height and write_normal_map do it for you).")


def _write_oiio(tmp: str, spec: oiio.ImageSpec, pixels: np.ndarray, path: Path) -> None:
    def detail(message: str) -> str:  # OpenImageIO names the temporary file: name the user's
        return _clean(message).replace(tmp, str(path)).replace(os.path.basename(tmp), path.name)

    out = oiio.ImageOutput.create(tmp)
    if out is None:
        raise ValueError(f"{path}: cannot write this format ({detail(oiio.geterror())}).")
    if not out.open(tmp, spec):
        raise ValueError(f"{path}: cannot open for writing ({detail(out.geterror())}).")
    ok = out.write_image(pixels)
    error = out.geterror()
    if not out.close() or not ok:
        raise ValueError(f"{path}: write failed ({detail(error or out.geterror())}).")


def _write_npy(tmp: str, pixels: np.ndarray) -> None:
    with open(tmp, "wb") as f:
        np.save(f, pixels, allow_pickle=False)
        f.flush()
        os.fsync(f.fileno())


def _tiff_attributes(attributes: dict) -> dict:
    """TIFF keeps only its own tags: carry ``heightrecon:*`` keys in the ImageDescription tag."""
    ours = {k: v for k, v in attributes.items() if k.startswith("heightrecon:")}
    rest = {k: v for k, v in attributes.items() if k not in ours}
    if ours:
        rest["ImageDescription"] = _DESCRIPTION_START + "\n".join(f"{k}={v}" for k, v in ours.items())
    return rest


def _description_attributes(info: dict) -> dict:
    """The ``heightrecon:*`` keys `_tiff_attributes` put in an ImageDescription."""
    text = str(info.get("ImageDescription", ""))
    if not text.startswith(_DESCRIPTION_START):
        return {}
    pairs = (line.split("=", 1) for line in text[len(_DESCRIPTION_START):].splitlines() if "=" in line)
    return {k: v for k, v in pairs if k.startswith("heightrecon:")}


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


#: What `os.link` raises where the file system has no hard links.
_NO_HARD_LINKS = {errno.EPERM, errno.EOPNOTSUPP, errno.ENOTSUP, errno.EMLINK, errno.ENOSYS,
                  errno.EXDEV}


def _existing_ancestor(path: Path) -> Path:
    """The nearest folder above `path` that exists (`path`'s own folder if it does)."""
    folder = path.parent
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    return folder


def check_writable(path, *, overwrite: bool = False) -> Path:
    """Raise `ValueError` naming `path` unless `write_image` can create it; returns `path`.

    Checks what can go wrong before any work is done: an unsupported suffix, a folder of that name,
    an existing file (unless `overwrite`), and a folder that cannot be written into or created (a
    read-only folder or file system, or a file where a folder should be). Missing folders are
    created by `write_image`; here the nearest existing one is tried with a temporary file.
    """
    path = Path(path)
    _suffix(path)
    if path.is_dir():
        raise ValueError(f"{path}: is a folder, not a file name.")
    if (path.exists() or path.is_symlink()) and not overwrite:
        raise ValueError(f"{path}: file exists; pass overwrite=True to replace it.")
    folder = _existing_ancestor(path)
    if not folder.is_dir():
        raise ValueError(f"{path}: {folder} is a file, not a folder; choose another path.")
    try:
        fd, probe = tempfile.mkstemp(prefix=f".{path.stem}-", dir=folder)
    except OSError as error:
        raise ValueError(f"{path}: cannot write into the folder {folder} "
                         f"({error.strerror or error}); choose another path.") from None
    os.close(fd)
    os.unlink(probe)
    return path


def _publish(tmp: str, path: Path, overwrite: bool) -> None:
    """Move the finished file `tmp` to `path`; without `overwrite`, never replace a file there.

    The name is taken atomically: a hard link fails if `path` exists, even if another program
    created it since `check_writable`. Where hard links are not supported, an empty placeholder
    made with ``O_EXCL`` claims the name and the file then replaces it.
    """
    if overwrite:
        os.replace(tmp, path)
        return
    try:
        os.link(tmp, path)
    except FileExistsError:
        raise _lost_race(path) from None
    except OSError as error:
        if error.errno not in _NO_HARD_LINKS:
            raise
        _publish_by_placeholder(tmp, path)


def _publish_by_placeholder(tmp: str, path: Path) -> None:
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        raise _lost_race(path) from None
    os.close(fd)
    try:
        os.replace(tmp, path)
    except BaseException:
        os.unlink(path)
        raise


def _lost_race(path: Path) -> ValueError:
    return ValueError(f"{path}: file exists (another program created it while this one was "
                      "working; it was kept); pass overwrite=True to replace it.")


def _storable(path: Path, suffix: str, pixels) -> np.ndarray:
    """`pixels` as an array the format of `suffix` stores, or `ValueError`."""
    pixels = np.ascontiguousarray(pixels)
    if suffix == ".npy":
        if pixels.dtype.kind not in "uif" or pixels.ndim not in (2, 3):
            raise ValueError(f"{path}: expected a numeric (H, W) or (H, W, C) array; got "
                             f"{pixels.dtype} {pixels.shape}.")
        return pixels
    if pixels.ndim == 2:
        pixels = pixels[:, :, None]  # OpenImageIO writes a 2-D array wrongly
    if pixels.ndim != 3:
        raise ValueError(f"pixels must have shape (H, W) or (H, W, C); got {pixels.shape}.")
    _check_storable(path, suffix, pixels.dtype)
    return pixels


def _image_spec(suffix: str, pixels: np.ndarray, attributes: dict | None) -> oiio.ImageSpec:
    height, width, channels = pixels.shape
    spec = oiio.ImageSpec(width, height, channels, _OIIO_TYPES[pixels.dtype])
    spec.attribute("oiio:ColorSpace", "Raw")  # no sRGB/gamma chunks: the values are data
    spec.attribute("oiio:UnassociatedAlpha", 1)
    attributes = dict(attributes or {})
    if suffix in (".tif", ".tiff"):
        attributes = _tiff_attributes(attributes)
    for key, value in attributes.items():
        spec.attribute(key, value)
    return spec


def write_image(path, pixels: np.ndarray, *, overwrite: bool = False,
                attributes: dict | None = None) -> Path:
    """Write `pixels` ``(H, W)`` or ``(H, W, C)`` to `path` at their own type, atomically.

    The image goes to a temporary file in the same folder, moved into place once complete, so an
    interrupted write never leaves a half-written file and an old file stays intact until then.
    An existing file is kept unless `overwrite`, also one that another program creates while this
    one writes. Missing folders are created. PNG takes `uint8`/`uint16`, TIFF also `float32`, EXR
    `float16`/`float32`, `.npy` any numeric array. `attributes` become file metadata (PNG text
    chunks, EXR header attributes); they are not stored in `.npy` files. Every failure is a
    `ValueError` naming `path`.
    """
    path = Path(path)
    suffix = _suffix(path)
    pixels = _storable(path, suffix, pixels)
    check_writable(path, overwrite=overwrite)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}-", suffix=path.suffix, dir=path.parent)
    except OSError as error:
        raise ValueError(f"{path}: cannot write ({error.strerror or error}).") from None
    os.close(fd)
    try:
        if suffix == ".npy":
            _write_npy(tmp, pixels)
        else:
            _write_oiio(tmp, _image_spec(suffix, pixels, attributes), pixels, path)
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes files private; give the usual mode
        _publish(tmp, path, overwrite)
    except OSError as error:
        raise ValueError(f"{path}: cannot write ({error.strerror or error}).") from None
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


# --------------------------------------------------------------------------------------------
# Height images


@dataclasses.dataclass(frozen=True, eq=False)
class HeightImage:
    """A height field as a file holds it.

    - `height`: float64 heights ``(H, W)``; for integer files ``offset + scale * code``; NaN
      where a float file marks a height unknown.
    - `offset`, `scale`: the map from codes to heights (`None` for float files).
    - `path`: the file, if any.
    - `source`: how the heights were obtained, in words.
    """

    height: np.ndarray
    offset: float | None
    scale: float | None
    path: Path | None
    source: str


def _intensity64(colour: np.ndarray) -> np.ndarray:
    from ._forward import INTENSITY_WEIGHTS

    return np.asarray(colour[..., :3], np.float64) @ np.asarray(INTENSITY_WEIGHTS)


def read_height(path) -> HeightImage:
    """Heights from an image file or `.npy` array.

    - One channel (or grey plus alpha): the values. Integer files carrying the offset and scale
      that `write_height` records give ``offset + scale * code`` exactly; other integer files give
      ``code / (2^bits - 1)`` in ``[0, 1]``.
    - Three or four channels (a colour texture, as in the seed's example): the intensity
      ``(0.2125 R + 0.7154 G + 0.0721 B) / μ`` of Section 2.5; alpha is ignored.
    """
    path = Path(path)
    pixels, info = read_pixels(path)
    channels = pixels.shape[2]
    dtype = pixels.dtype
    kind = f"{channels}-channel {dtype}"
    if channels in (1, 2):
        values = pixels[..., 0]
    elif channels in (3, 4):
        values = None
    else:
        raise ValueError(f"{path}: a height image has 1 to 4 channels; this one has {channels}.")
    offset = scale = None
    if dtype.kind in "ui":
        top = {np.dtype(np.uint8): 255, np.dtype(np.uint16): 65535}.get(dtype)
        if top is None:
            raise ValueError(f"{path}: integer pixels of type {dtype} are not supported; use 8- or "
                             "16-bit integers or float.")
        if values is None:
            height = _intensity64(pixels) / top
            source = f"{kind}: intensity (0.2125 R + 0.7154 G + 0.0721 B) / {top}"
        elif OFFSET_KEY in info and SCALE_KEY in info:
            offset, scale = _parse_float(info[OFFSET_KEY], path), _parse_float(info[SCALE_KEY], path)
            height = offset + scale * values.astype(np.float64)
            source = f"{kind}: height = {offset!r} + {scale!r} * code (recorded in the file)"
        else:
            offset, scale = 0.0, 1.0 / top
            height = values.astype(np.float64) / top
            source = f"{kind}: height = code / {top} (no offset and scale recorded)"
    else:
        if values is None:
            height = _intensity64(pixels)
            source = f"{kind}: intensity 0.2125 R + 0.7154 G + 0.0721 B"
        else:
            height = values.astype(np.float64)
            source = f"{kind}: heights as stored"
    if np.any(np.isinf(height)):
        bad = int(np.count_nonzero(np.isinf(height)))
        raise ValueError(f"{path}: {bad} height value(s) are infinite.")
    return HeightImage(height, offset, scale, path, source)


def _parse_float(value, path: Path) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{path}: metadata value {value!r} is not a number; the file's "
                         "heightrecon metadata is damaged.") from None


def quantize_height(height, bits: int = 16) -> tuple[np.ndarray, float, float]:
    """Heights as `bits`-bit codes with the offset and scale that map them back.

    ``height ≈ offset + scale * code`` with ``offset = min``, ``scale = (max - min) / (2^bits - 1)``;
    the error is at most ``scale / 2``. A flat field gets scale 1.
    """
    if bits not in (8, 16):
        raise ValueError(f"bits must be 8 or 16 for a PNG height image; got {bits!r}.")
    h = np.asarray(height, np.float64)
    top = 2**bits - 1
    lo, hi = float(h.min()), float(h.max())
    scale = (hi - lo) / top if hi > lo else 1.0
    codes = np.clip(np.round((h - lo) / scale), 0, top).astype(np.uint8 if bits == 8 else np.uint16)
    return codes, lo, scale


def write_height(path, height, *, bits: int = 16, overwrite: bool = False,
                 attributes: dict | None = None) -> HeightImage:
    """Write heights ``(H, W)`` to `path`; returns what the file now holds.

    - `.png`: `bits` (16 by default, or 8) unsigned codes with ``heightrecon:offset`` and
      ``heightrecon:scale`` recorded as text, ``height = offset + scale * code``; `read_height` reads
      them back exactly.
    - `.exr`, `.tif`/`.tiff`: float32.
    - `.npy`: the array's own float dtype (float64 stays float64).

    Float formats keep NaN, which marks unknown heights (pixels outside a mask); a PNG cannot.
    The returned `HeightImage` has the heights exactly as `read_height` will return them.
    """
    path = Path(path)
    suffix = _suffix(path)
    h = np.asarray(height)
    if h.ndim == 3 and h.shape[2] == 1:
        h = h[..., 0]
    if h.ndim != 2 or h.dtype.kind not in "uif":
        raise ValueError(f"heights must be a numeric (H, W) array; got {h.dtype} {h.shape}.")
    if np.any(np.isinf(h)):
        raise ValueError("heights contain infinite values; they cannot be stored.")
    extra = dict(attributes or {})
    if suffix == ".png":
        if np.any(np.isnan(h)):
            raise ValueError(f"{path}: a PNG cannot store unknown (NaN) heights; fill them first or "
                             "write .exr, .tif or .npy, which keep NaN.")
        codes, offset, scale = quantize_height(h, bits)
        extra.update({OFFSET_KEY: repr(offset), SCALE_KEY: repr(scale),
                      "ImageDescription": f"heights = {OFFSET_KEY} + {SCALE_KEY} * code"})
        write_image(path, codes, overwrite=overwrite, attributes=extra)
        stored = offset + scale * codes.astype(np.float64)
        source = f"{bits}-bit codes, height = {offset!r} + {scale!r} * code"
        return HeightImage(stored, offset, scale, path, source)
    if suffix == ".npy":
        values = h if h.dtype.kind == "f" else h.astype(np.float64)
        write_image(path, values, overwrite=overwrite)
        return HeightImage(values.astype(np.float64), None, None, path, f"{values.dtype} array")
    values = h.astype(np.float32)
    write_image(path, values, overwrite=overwrite, attributes=extra)
    return HeightImage(values.astype(np.float64), None, None, path, "float32 heights")


# --------------------------------------------------------------------------------------------
# Normal maps


@dataclasses.dataclass(frozen=True, eq=False)
class NormalMap:
    """A normal map as read: decoded vectors in the file's channel order, and what was found.

    - `normals`: float64 ``(H, W, 3)`` in ``[-1, 1]``, channels as stored (for two-channel maps the
      two stored channels then the rebuilt z). No convention is applied yet: see `arranged`.
    - `valid`: ``(H, W)`` pixels that can be used: finite, inside the mask if one was given, and
      opaque if alpha was used as a mask.
    - `bits`: 8 or 16 for integer codes, `None` for float maps.
    - `layout`: ``"rgb"``, ``"rg"`` (BC5: x, y) or ``"ag"`` (DXT5nm: x in alpha, y in green).
    - `value_range`: ``"codes"`` (integers), ``"unit"`` (float colour ``0..1``, Eq 2) or
      ``"signed"`` (float ``-1..1``).
    - `rounding`: the encoder rule used to decode integer codes (`None` for float maps).
    - `srgb`: ``"looks"`` if the values look sRGB-encoded (neutral ≈ 188 of 255), ``"tagged"`` if
      only the file says sRGB, `None` otherwise.
    - `dtype`, `channels`: the file's pixel type and channel names.
    - `metadata`: the ``heightrecon:*`` attributes found in the file.
    - `notes`: what was detected or assumed, in words.
    - `plausible`: whether the decoded vectors look like normals (near unit length, z mostly
      positive); `False` for a colour texture or a map read with the wrong layout or range.
    """

    normals: np.ndarray
    valid: np.ndarray
    bits: int | None
    layout: str
    value_range: str
    rounding: str | None
    srgb: str | None
    dtype: str
    channels: tuple[str, ...]
    metadata: dict
    notes: tuple[str, ...]
    plausible: bool = True
    path: Path | None = None

    @property
    def shape(self) -> tuple[int, int]:
        return self.normals.shape[:2]

    def arranged(self, convention) -> tuple[np.ndarray, np.ndarray]:
        """Normals with `convention`'s channel order undone, and the pixels that are usable.

        Returns ``(normals, valid)``: normals ``(H, W, 3)`` ordered x, y, z for
        ``convention.discretization(...)``, with unusable pixels (invalid, or ``z <= 0``) set to
        ``(0, 0, 1)`` so that they can be passed to `reconstruct` together with ``mask=valid``.
        """
        from .conventions import as_convention

        n = as_convention(convention).channels_to_axes(self.normals)
        valid = self.valid & np.all(np.isfinite(n), axis=-1) & (np.nan_to_num(n[..., 2]) > 0)
        n = np.where(valid[..., None], n, np.array([0.0, 0.0, 1.0]))
        return n, valid


_LAYOUTS = ("auto", "rgb", "rg", "ag")
_RANGES = ("auto", "unit", "signed")
_ALPHA = ("ignore", "mask")


def _choice(value, allowed, name):
    if value not in allowed:
        raise ValueError(f"Unknown {name} {value!r}; use one of {', '.join(map(repr, allowed))}.")
    return value


def _length(n: np.ndarray) -> np.ndarray:
    """Length of the vectors ``(..., 3)``, without overflow for huge components."""
    return np.hypot(np.hypot(n[..., 0], n[..., 1]), n[..., 2])


def _unit_error(n: np.ndarray) -> float:
    """Median distance of the vectors' length from 1."""
    return float(np.median(np.abs(_length(n) - 1)))


def _plausible(n: np.ndarray) -> bool:
    """Whether decoded vectors look like a normal map: near unit length, z mostly positive."""
    return _unit_error(n) < 0.2 and float(np.median(n[..., 2])) > 0


def _plausible_xy(xy: np.ndarray) -> bool:
    """Whether two decoded channels look like the x, y of a two-channel map: varying, and mostly
    inside the unit disc (a flat colour or a black or white image is not)."""
    varying = np.ptp(xy, axis=0).max() > 0
    return bool(varying) and float(np.median(np.hypot(xy[..., 0], xy[..., 1]))) < 1


def _decode_channels(values: np.ndarray, value_range: str, rounding: str) -> np.ndarray:
    from ._encoding import decode

    if value_range == "codes":
        return np.asarray(decode(values, rounding=rounding), np.float64)
    v = values.astype(np.float64)
    return 2 * v - 1 if value_range == "unit" else v


def _rebuild_z(xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``z = sqrt(1 - x² - y²)``; where that is below `Z_MIN`, (x, y) shrink so that ``z = Z_MIN``.

    Returns the normals and where z was clamped."""
    radius = np.hypot(xy[..., 0], xy[..., 1])
    limit = np.sqrt(1 - Z_MIN**2)
    low = radius > limit
    xy = xy * np.where(low, limit / np.where(low, radius, 1), 1.0)[..., None]
    z = np.sqrt(np.maximum(1 - np.sum(xy**2, axis=-1), Z_MIN**2))
    return np.concatenate([xy, z[..., None]], axis=-1), low


def _srgb_encode(linear: float) -> float:
    return 12.92 * linear if linear <= 0.0031308 else 1.055 * linear ** (1 / 2.4) - 0.055


def _stored_encoding(dtype: np.dtype, value_range: str, rounding, metadata: dict, name: str,
                     notes: list) -> tuple[int | None, str, str | None]:
    """``(bits, value_range, rounding)`` of stored pixels of `dtype`; `value_range` may stay auto."""
    from ._encoding import storage_bits

    if dtype.kind == "f":
        return None, value_range, None
    if dtype.kind not in "ui":
        raise ValueError(f"{name}: pixels of type {dtype} are not supported.")
    bits = storage_bits(dtype)
    if bits is None:
        raise ValueError(f"{name}: integer pixels of type {dtype} are not supported; normal maps "
                         "are 8- or 16-bit codes or float.")
    if value_range != "auto":
        notes.append(f"value range {value_range} ignored: integer codes are decoded by their "
                     "rounding rule")
    if rounding is None:
        rounding = str(metadata.get(ROUNDING_KEY, "truncate"))
        source = ("recorded in the file" if ROUNDING_KEY in metadata else
                  "assumed: the seed default; pass rounding='round' if the maker rounded")
        notes.append(f"rounding {rounding!r} ({source})")
    if rounding not in ("truncate", "round"):
        raise ValueError(f"{name}: unknown rounding {rounding!r}; use 'truncate' or 'round'.")
    return bits, "codes", rounding


def _pixels_that_count(pixels: np.ndarray, alpha: str, mask, name: str, notes: list):
    """``(inside, finite)``: the pixels whose values decide layout, range and plausibility (finite,
    in `mask`, opaque if alpha is the mask), and those with every channel finite."""
    height, width, channels = pixels.shape
    finite = (np.all(np.isfinite(pixels), axis=-1) if pixels.dtype.kind == "f"
              else np.ones((height, width), bool))
    inside = finite.copy()
    if not finite.any():
        raise ValueError(f"{name}: no pixel is finite (each has a NaN or infinite channel); there "
                         "is nothing to read.")
    if mask is not None:
        mask = np.asarray(mask)
        if mask.dtype != bool or mask.shape != (height, width):
            raise ValueError(f"{name}: the mask must be a boolean array of shape {(height, width)} "
                             f"like the map; got {mask.dtype} {mask.shape}.")
        if not mask.any():
            raise ValueError(f"{name}: the mask selects no pixel; there is nothing to read.")
        inside &= mask
    if alpha == "mask":
        if channels != 4:
            raise ValueError(f"{name}: alpha as a mask needs a fourth channel; this map has "
                             f"{channels} (pass alpha='ignore').")
        opaque = pixels[..., 3] > 0
        if not opaque.any():
            raise ValueError(f"{name}: every pixel is transparent (alpha 0), so alpha='mask' leaves "
                             "nothing to read; pass alpha='ignore' if alpha is not a mask.")
        inside &= opaque
        notes.append(f"alpha as mask: {int(np.count_nonzero(~opaque))} transparent pixel(s)")
    if not inside.any():
        raise ValueError(f"{name}: no pixel is finite, inside the mask and opaque; there is "
                         "nothing to read.")
    return inside, finite


def _detect_range(sample: np.ndarray, decoded, notes: list) -> str:
    """Value range of float pixels `sample` ``(N, C)``: negative values, or the reading of three
    channels closer to unit length."""
    if float(sample.min()) < -1e-3:
        notes.append("float values below 0: raw -1..1 normals (detected)")
        return "signed"
    if sample.shape[1] >= 3 and _unit_error(decoded((0, 1, 2), "signed")) < _unit_error(
            decoded((0, 1, 2), "unit")):
        notes.append("float values 0..1 that are unit vectors as they stand: raw -1..1 normals (detected)")
        return "signed"
    notes.append("float values 0..1: colour, decoded as 2C - 1 (detected)")
    return "unit"


def _detect_layout(sample: np.ndarray, decoded) -> str:
    """Layout of pixels `sample` ``(N, C)`` whose channel count leaves a choice."""
    channels = sample.shape[1]
    if channels == 2:
        return "rg"
    if _plausible(decoded((0, 1, 2))):
        return "rgb"
    if (channels == 4 and np.ptp(sample[:, 3]) > 0 and np.ptp(sample[:, 0]) == 0
            and _plausible_xy(decoded((3, 1)))):
        return "ag"
    if np.ptp(sample[:, 2]) == 0 and _plausible_xy(decoded((0, 1))):
        return "rg"
    return "rgb"


def _not_unit_note(normals: np.ndarray, channels: int, bits) -> str:
    hints = ["layout='rg'"] + (["layout='ag'"] if channels == 4 else [])
    if bits is None:
        hints.append("another value_range=")
    return (f"the vectors are not unit vectors with z > 0 (median length error "
            f"{_unit_error(normals):.2f}): is this a normal map? (try {', '.join(hints[:-1])}"
            f"{' or ' if len(hints) > 1 else ''}{hints[-1]})")


def _srgb_check(sample: np.ndarray, bits, layout: str, normals: np.ndarray, tags, name: str) -> bool:
    """Whether the map looks saved as sRGB, and if so a `NormalMapWarning`: the neutral value of
    the stored x, y is sRGB's 188 instead of 128, and linearizing brings the vectors closer to
    unit length. `sample` are the pixels that count, `normals` their decoded vectors."""
    top = 2**bits - 1 if bits else 1.0
    stored_xy = (1,) if layout == "ag" else (0, 1)
    medians = [float(np.median(sample[:, k].astype(np.float64))) / top for k in stored_xy]
    neutral = _srgb_encode(0.5)
    looks = all(abs(m - neutral) < 0.04 for m in medians)
    if looks and layout == "rgb":
        colour = sample[:, :3].astype(np.float64) / top
        linear = np.where(colour <= 0.04045, colour / 12.92, ((colour + 0.055) / 1.055) ** 2.4)
        looks = _unit_error(2 * linear - 1) < _unit_error(normals)
    if not looks:
        return False
    shown = ", ".join(f"{m * 255:.0f}" for m in medians)
    warnings.warn(
        f"{name}: the neutral value is {shown} of 255 instead of 128: the map looks saved as "
        f"sRGB by mistake{' (the file is tagged sRGB)' if tags else ''}. Re-export it as "
        "linear (raw) data; the heights read from it will be wrong.",
        NormalMapWarning, stacklevel=4)
    return True


def normal_map_from_pixels(pixels, *, layout: str = "auto", value_range: str = "auto",
                           rounding: str | None = None, alpha: str = "ignore", mask=None,
                           info: dict | None = None, path=None) -> NormalMap:
    """Decode stored pixels ``(H, W, C)`` into a `NormalMap` (see `read_normal_map`)."""
    name = str(path) if path is not None else "normal map"
    pixels = np.asarray(pixels)
    if pixels.ndim == 2:
        pixels = pixels[:, :, None]
    info = dict(info or {})
    _choice(layout, _LAYOUTS, "layout")
    _choice(value_range, _RANGES, "value_range")
    _choice(alpha, _ALPHA, "alpha")
    metadata = {k: v for k, v in info.items() if str(k).startswith("heightrecon:")}
    notes = []
    channels = pixels.shape[2]
    if channels == 1:
        raise ValueError(f"{name}: one channel is a height image, not a normal map; make a normal "
                         "map from it with `heightrecon normals` (normals_from_height).")
    if channels > 4:
        raise ValueError(f"{name}: a normal map has 2 to 4 channels; this one has {channels}.")
    if layout == "ag" and alpha == "mask":
        raise ValueError(f"{name}: alpha holds x in the 'ag' (DXT5nm) layout, so it cannot be a mask.")
    bits, value_range, rounding = _stored_encoding(pixels.dtype, value_range, rounding, metadata,
                                                   name, notes)
    inside, finite = _pixels_that_count(pixels, alpha, mask, name, notes)
    stored = np.where(finite[..., None], pixels, 0) if not finite.all() else pixels
    sample = stored[inside]

    def decoded(idx, rng=None):
        return _decode_channels(sample[:, list(idx)], rng or value_range, rounding)

    if value_range == "auto":
        value_range = _detect_range(sample, decoded, notes)
    detected = layout == "auto"
    if detected:
        layout = _detect_layout(sample, decoded)
    if layout != "rgb":
        what = "x in alpha, y in green, as DXT5nm" if layout == "ag" else "x, y as in BC5"
        notes.append(f"layout {layout!r} ({what}{', detected' if detected else ''}): z rebuilt")
    if layout == "ag" and channels != 4:
        raise ValueError(f"{name}: layout 'ag' needs four channels (x in alpha); this map has {channels}.")
    if layout == "rgb" and channels < 3:
        raise ValueError(f"{name}: layout 'rgb' needs three channels; this map has {channels}.")
    if detected and layout == "ag" and alpha == "mask":
        raise ValueError(f"{name}: alpha holds x in the 'ag' (DXT5nm) layout, so it cannot be a mask.")

    if layout == "rgb":
        normals = _decode_channels(stored[..., :3], value_range, rounding)
        plausible = _plausible(normals[inside])
        if not plausible:
            notes.append(_not_unit_note(normals[inside], channels, bits))
    else:
        xy = _decode_channels(stored[..., [0, 1] if layout == "rg" else [3, 1]], value_range, rounding)
        normals, clamped = _rebuild_z(xy)
        clipped = int(np.count_nonzero(clamped & inside))
        plausible = True
        if clipped:
            notes.append(f"{clipped} pixel(s) with x² + y² ≥ 1: z clamped to {Z_MIN:g}")
    if not finite.all():
        normals = np.where(finite[..., None], normals, np.nan)
    if channels == 4 and alpha == "ignore" and layout != "ag":
        notes.append("alpha ignored" + ("" if np.ptp(pixels[..., 3]) == 0 else
                                        " (it varies: pass alpha='mask' to use it as a mask)"))

    srgb = None
    tags = tuple(c for c in info.get("png:colour_chunks", ()) if c in ("sRGB", "iCCP", "gAMA=1/2.2"))
    if value_range in ("codes", "unit"):
        if _srgb_check(sample, bits, layout, normals[inside], tags, name):
            srgb = "looks"
            if not plausible:  # a normal map after all, only wrongly encoded
                plausible = True
                notes = [n for n in notes if not n.startswith("the vectors are not unit vectors")]
        elif tags:
            srgb = "tagged"
            notes.append(f"the file is tagged sRGB ({', '.join(tags)}) but its values look linear "
                         "(neutral ≈ 128): read as linear data")
    return NormalMap(normals=normals, valid=inside, bits=bits, layout=layout,
                     value_range=value_range, rounding=rounding, srgb=srgb, dtype=str(pixels.dtype),
                     channels=tuple(info.get("channels", ())), metadata=metadata,
                     notes=tuple(notes), plausible=plausible,
                     path=Path(path) if path is not None else None)


def read_normal_map(path, *, layout: str = "auto", value_range: str = "auto",
                    rounding: str | None = None, alpha: str = "ignore", mask=None) -> NormalMap:
    """Read and decode a normal map file: PNG, TIFF, EXR or `.npy`.

    - `layout`: ``"auto"``, ``"rgb"``, ``"rg"`` (two channels x, y as in BC5; z rebuilt as
      ``sqrt(1 - x² - y²)``) or ``"ag"`` (x in alpha, y in green as in DXT5nm). Auto picks ``"rg"``
      for two channels and for maps whose RGB are not unit vectors but whose blue is constant, and
      ``"ag"`` for four channels whose RGB are not unit vectors, red constant and alpha varying;
      either only where the two channels vary and mostly lie in the unit disc.
    - `value_range` of float maps: ``"unit"`` (colour ``0..1``, decoded ``2C - 1``), ``"signed"``
      (raw ``-1..1``) or ``"auto"`` (negative values, or the reading closer to unit length).
    - `rounding` of integer codes: ``"truncate"`` or ``"round"`` (see `heightrecon.decode`); by
      default the rule recorded in the file by `write_normal_map`, else ``"truncate"``.
    - `alpha`: ``"ignore"``, or ``"mask"`` to treat transparent pixels as outside the map.
    - `mask`: boolean ``(H, W)``, the pixels that belong to the map (a photometric-stereo map's
      object, say); the background outside is left out of `valid`.

    Layout, value range, plausibility and sRGB are judged on the pixels that count only: finite,
    inside `mask` and opaque if alpha is the mask, so a white or black background does not make
    a map implausible. Pixels with a non-finite channel decode to NaN and are not `valid`.
    A map whose neutral value looks sRGB-encoded (≈ 188 instead of 128) raises a
    `NormalMapWarning`. Bad files raise `ValueError` naming the file.
    """
    pixels, info = read_pixels(path)
    return normal_map_from_pixels(pixels, layout=layout, value_range=value_range,
                                  rounding=rounding, alpha=alpha, mask=mask, info=info, path=path)


def write_normal_map(path, normals, *, bits: int = 8, rounding: str = "truncate",
                     convention=None, value_range: str = "unit", disc=None,
                     overwrite: bool = False) -> Path:
    """Write unit normals ``(H, W, 3)`` (x, y, z as `normals_from_height` makes them).

    - `.png`, `.tif`: `bits`-bit codes (8 or 16) by `rounding` (``"truncate"``, the seed's, or
      ``"round"``; see `heightrecon.encode`).
    - `.exr`: float32, as colour ``(n + 1)/2`` (`value_range="unit"`) or raw (``"signed"``);
      `.npy`: raw float normals.

    With `convention` the channels are stored in its order (its x/y signs are part of the
    `Discretization` that made `normals`, see `Convention.discretization`). The rounding rule,
    convention and `disc` are recorded as ``heightrecon:*`` metadata so that `read_normal_map` and
    the command line use them by default.
    """
    from ._encoding import encode
    from .conventions import as_convention

    path = Path(path)
    suffix = _suffix(path)
    n = np.asarray(normals, np.float64)
    if n.ndim != 3 or n.shape[2] != 3:
        raise ValueError(f"normals must have shape (H, W, 3); got {n.shape}.")
    attributes = {ROUNDING_KEY: rounding}
    if convention is not None:
        conv = as_convention(convention)
        n = conv.axes_to_channels(n)
        attributes[CONVENTION_KEY] = conv.spec
    if disc is not None:
        attributes.update({SCHEME_KEY: disc.scheme, BOUNDARY_KEY: disc.boundary,
                           SIGMA_KEY: f"{disc.scale[0]!r} {disc.scale[1]!r}"})
    if suffix in (".png", ".tif", ".tiff"):
        pixels = np.asarray(encode(n, bits=bits, rounding=rounding))
    elif suffix == ".exr":
        _choice(value_range, ("unit", "signed"), "value_range")
        attributes.pop(ROUNDING_KEY)
        pixels = ((n + 1) / 2 if value_range == "unit" else n).astype(np.float32)
    else:
        attributes = {}
        pixels = n
    return write_image(path, pixels, overwrite=overwrite, attributes=attributes)
