"""Files in and out: image pixels through OpenImageIO, and `.npy` arrays.

Readers return pixels at the file's native type with the file's metadata (its attributes, the
``heightrecon:*`` keys this package records, and the colour tags of a PNG); writers never
overwrite without being asked and never leave a half-written file. OpenImageIO reports failure by
return value, not by raising: every call here is checked and turned into a `ValueError` that names
the file and the problem.

Formats: PNG (8/16-bit), TIFF (8/16-bit, 32-bit float), OpenEXR (half, float) and `.npy`.

What the pixels mean (normal maps, height images, the settings recorded with them) is
`heightrecon._normal_map`'s; its public names (`read_normal_map`, `normal_map_from_pixels`,
`write_normal_map`, `NormalMap`, `NormalMapWarning`, `Z_MIN`, `read_height`, `write_height`,
`quantize_height`, `HeightImage`) are also importable from here.
"""

from __future__ import annotations

import contextlib
import errno
import os
import tempfile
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
_OIIO_TYPES = {
    np.dtype(np.uint8): oiio.UINT8,
    np.dtype(np.uint16): oiio.UINT16,
    np.dtype(np.float16): oiio.HALF,
    np.dtype(np.float32): oiio.FLOAT,
}

#: Metadata keys heightrecon records in the files it writes.
OFFSET_KEY, SCALE_KEY = "heightrecon:offset", "heightrecon:scale"
CONVENTION_KEY, ROUNDING_KEY = "heightrecon:convention", "heightrecon:rounding"
SCHEME_KEY, BOUNDARY_KEY, SIGMA_KEY = "heightrecon:scheme", "heightrecon:boundary", "heightrecon:sigma"

_DESCRIPTION_START = "heightrecon metadata\n"

#: The names that `heightrecon._normal_map` defines and this module still offers (see `__getattr__`).
_MEANING = frozenset(
    {
        "HeightImage",
        "NormalMap",
        "NormalMapWarning",
        "Z_MIN",
        "normal_map_from_pixels",
        "quantize_height",
        "read_height",
        "read_normal_map",
        "write_height",
        "write_normal_map",
    }
)


def __getattr__(name: str):
    """The names of `_MEANING`, from `heightrecon._normal_map` on first use (PEP 562): this
    module reads and writes files and never calls into what their pixels mean."""
    if name not in _MEANING:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    from . import _normal_map

    value = getattr(_normal_map, name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | _MEANING)


def recorded(info: dict) -> dict:
    """The ``heightrecon:*`` keys of a file's metadata `info` (as `read_pixels` returns it)."""
    return {k: v for k, v in info.items() if str(k).startswith("heightrecon:")}


# --------------------------------------------------------------------------------------------
# Raw pixels


def suffix_of(path) -> str:
    """The lower-case suffix of `path`; `ValueError` naming `path` unless it is one of `SUFFIXES`."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in SUFFIXES:
        raise ValueError(
            f"{path}: unsupported file type {path.suffix or '(no suffix)'!r}; use one of {', '.join(SUFFIXES)}."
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
        raise ValueError(
            f"{path}: read {pixels.shape} pixels but the header says "
            f"{(spec.height, spec.width, spec.nchannels)}; the file is damaged."
        )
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
    suffix_of(path)
    _check_file(path)
    return path


def read_pixels(path) -> tuple[np.ndarray, dict]:
    """Pixels of `path` at the file's native type, shape ``(H, W, C)``, and its metadata.

    The metadata dict holds the file's attributes (including any ``heightrecon:*`` keys this package
    recorded) and ``"channels"``, the channel names. Raises `ValueError` naming the file if it is
    missing, empty, truncated, corrupt or of an unsupported type.
    """
    path = Path(path)
    suffix = suffix_of(path)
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
        raise ValueError(
            f"{path}: {suffix} files store {names} pixels, not {dtype}; convert first "
            "(write_height and write_normal_map do it for you)."
        )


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
    pairs = (line.split("=", 1) for line in text[len(_DESCRIPTION_START) :].splitlines() if "=" in line)
    return {k: v for k, v in pairs if k.startswith("heightrecon:")}


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


#: What `os.link` raises where the file system has no hard links.
_NO_HARD_LINKS = {errno.EPERM, errno.EOPNOTSUPP, errno.ENOTSUP, errno.EMLINK, errno.ENOSYS, errno.EXDEV}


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
    suffix_of(path)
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
        raise ValueError(
            f"{path}: cannot write into the folder {folder} ({error.strerror or error}); choose another path."
        ) from None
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
    return ValueError(
        f"{path}: file exists (another program created it while this one was "
        "working; it was kept); pass overwrite=True to replace it."
    )


def _storable(path: Path, suffix: str, pixels) -> np.ndarray:
    """`pixels` as an array the format of `suffix` stores, or `ValueError`."""
    pixels = np.ascontiguousarray(pixels)
    if suffix == ".npy":
        if pixels.dtype.kind not in "uif" or pixels.ndim not in (2, 3):
            raise ValueError(
                f"{path}: expected a numeric (H, W) or (H, W, C) array; got {pixels.dtype} {pixels.shape}."
            )
        return pixels
    if pixels.ndim == 2:
        pixels = pixels[:, :, None]  # OpenImageIO writes a 2-D array wrongly
    if pixels.ndim != 3:
        raise ValueError(f"pixels must have shape (H, W) or (H, W, C); got {pixels.shape}.")
    _check_storable(path, suffix, pixels.dtype)
    return pixels


#: How PNGs are compressed: zlib level 3 with the Up filter (each row less the one above). On a
#: 4096² 16-bit height this writes 2.5–3 times faster than libpng's defaults (level 6, a filter
#: chosen per row) in files of the same size within 2 %: heights are smooth down the columns.
PNG_COMPRESSION = {"png:compressionLevel": 3, "png:filter": 32}


def _image_spec(suffix: str, pixels: np.ndarray, attributes: dict | None) -> oiio.ImageSpec:
    height, width, channels = pixels.shape
    spec = oiio.ImageSpec(width, height, channels, _OIIO_TYPES[pixels.dtype])
    spec.attribute("oiio:ColorSpace", "Raw")  # no sRGB/gamma chunks: the values are data
    spec.attribute("oiio:UnassociatedAlpha", 1)
    attributes = {**(PNG_COMPRESSION if suffix == ".png" else {}), **(attributes or {})}
    if suffix in (".tif", ".tiff"):
        attributes = _tiff_attributes(attributes)
    for key, value in attributes.items():
        spec.attribute(key, value)
    return spec


def write_image(path, pixels: np.ndarray, *, overwrite: bool = False, attributes: dict | None = None) -> Path:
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
    suffix = suffix_of(path)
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
