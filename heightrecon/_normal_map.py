"""What a stored map means: normal maps and height images as files hold them, and the settings
that read them.

`heightrecon.io` moves pixels in and out of files; this module says what those pixels are:

- normal maps: layouts (RGB, BC5's rg, DXT5nm's ag), value ranges (integer codes, float colour,
  raw float), sRGB by mistake, the ``heightrecon:*`` settings `write_normal_map` records, and the
  decoding of stored pixels into normals and the pixels that can be used (`normal_map_from_pixels`);
- height images: heights from codes with a recorded offset and scale, from float values, or from
  the intensity of a colour texture (`read_height`, `write_height`);
- the settings a map is reconstructed with, each decided once with where it came from
  (`Setting`): given by the caller, recorded in the file, detected from the data (with a
  confidence) or the default (`read_map`, `decide_convention`, `inspect_map`).

The command line only prints what these return. Messages name the library's keywords
(``scheme='one-sided'``); the command line turns them into its flags.

JAX-backed modules (`_encoding`, `_forward`, `_reconstruct`) are imported where they are used, so
that reading a file's header or refusing a missing one starts no JAX.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import warnings
from pathlib import Path
from typing import TYPE_CHECKING, Generic, Literal, TypeVar, cast, get_args

import numpy as np

from . import io
from ._discretization import (
    GRAPH_SCHEMES,
    MIN_SAMPLES,
    STRIP_BOUNDARIES,
    Boundary,
    Discretization,
    Rounding,
    Scheme,
    fits_axis,
)
from ._identify import Identification, identify, identify_rounding
from .conventions import Convention, Detection, as_convention, detect_convention, stored_z

if TYPE_CHECKING:
    from ._solution import AbstractMethod, Reconstruction

#: Channel layouts of a normal map: ``"rgb"``, ``"rg"`` (x, y as in BC5) or ``"ag"`` (x in alpha,
#: y in green as in DXT5nm); ``"auto"`` detects.
Layout = Literal["auto", "rgb", "rg", "ag"]
#: Value ranges of float maps: colour ``0..1`` (``"unit"``) or raw ``-1..1`` (``"signed"``).
ValueRange = Literal["auto", "unit", "signed"]
#: What alpha is: ignored, or a mask of the pixels that belong to the map.
Alpha = Literal["ignore", "mask"]
#: Where a setting came from.
Source = Literal["given", "recorded in the file", "detected", "default"]

_LAYOUTS = get_args(Layout)
_RANGES = get_args(ValueRange)
_ALPHA = get_args(Alpha)
_SCHEMES = get_args(Scheme)
_BOUNDARIES = get_args(Boundary)

#: The discretization of a map that records none (Section 2.5's centred wrap-around, scale 1).
DEFAULT_SCHEME: Scheme = "centred"
DEFAULT_BOUNDARY: Boundary = "wrap"
DEFAULT_SCALE = (1.0, 1.0)

#: Smallest z kept when rebuilding z of a two-channel map (slopes are at most 1/Z_MIN).
Z_MIN = 1e-3

#: Below this confidence a detected convention is reported as a guess (`decide_convention`).
CONFIDENT = 0.5


class NormalMapWarning(UserWarning):
    """A map that can be read but is probably not what its maker meant (e.g. saved as sRGB)."""


@contextlib.contextmanager
def _naming(path):
    """Name `path` in the `ValueError`s raised inside that do not name it yet."""
    try:
        yield
    except ValueError as error:
        message = str(error)
        if str(path) in message:
            raise
        if message[1:2].islower():
            message = message[0].lower() + message[1:]
        raise ValueError(f"{path}: {message}") from error


# --------------------------------------------------------------------------------------------
# Settings: each decided once, with where it came from

T = TypeVar("T")


@dataclasses.dataclass(frozen=True)
class Setting(Generic[T]):
    """One setting and where it came from: ``"given"`` (by the caller, or on the command line),
    ``"recorded in the file"``, ``"detected"`` from the data (with its `confidence` in
    ``[0, 1]``) or the ``"default"``."""

    value: T
    source: Source
    confidence: float | None = None


@dataclasses.dataclass(frozen=True)
class Request:
    """What the caller gives for reading a map; `None` (or ``"auto"``) leaves a setting to the
    file, the data or the default.

    - `scheme`, `boundary`, `scale`: the discretization that made the map.
    - `convention`: its convention (a `Convention`, a preset name or a spec); `None` for the one
      recorded in the file, else detected with the prior `x_sign` (see `detect_convention`).
    - `layout`, `value_range`, `rounding`, `alpha`: how the pixels decode (see `read_normal_map`).
    - `mask`: an image file whose nonzero pixels (first channel) belong to the map.
    - `maker`: what is known of the map's maker from other maps it made (`pool` of their
      `identify`): used, where confident, for the settings the caller and the file leave open,
      instead of identifying this map alone.
    """

    scheme: Scheme | None = None
    boundary: Boundary | None = None
    scale: tuple[float, float] | None = None
    convention: Convention | str | None = None
    x_sign: int = 1
    layout: Layout = "auto"
    value_range: ValueRange = "auto"
    rounding: str | None = None
    alpha: Alpha = "ignore"
    mask: str | Path | None = None
    maker: Identification | None = None


@dataclasses.dataclass(frozen=True)
class Settings:
    """The settings a map is reconstructed with, each with where it came from.

    `convention` is `None` until `decide_convention`; `detection` is what the detection found
    when only the convention was detected, `identification` what `identify` found when the scheme
    or boundary was left to the data.
    """

    scheme: Setting[str]
    boundary: Setting[str]
    scale: Setting[tuple[float, float]]
    convention: Setting[Convention] | None = None
    detection: Detection | None = None
    identification: Identification | None = None

    @property
    def decided_convention(self) -> Setting[Convention]:
        """`convention`, once `decide_convention` has decided it."""
        if self.convention is None:
            raise ValueError("the convention is not decided yet; call decide_convention first.")
        return self.convention

    @property
    def discretization(self) -> Discretization:
        """The `Discretization` of these settings (the convention's signs applied through it)."""
        return self.decided_convention.value.discretization(self.scheme.value, self.boundary.value, self.scale.value)


def _damaged(key: str, value, keyword: str) -> ValueError:
    return ValueError(f"the file's {key} metadata {value!r} is damaged; pass {keyword}=.")


def _recorded_scale(text: str) -> tuple[float, float]:
    values = [float(v) for v in str(text).replace(",", " ").split()]
    if len(values) == 1:
        values *= 2
    if len(values) != 2 or not all(np.isfinite(v) and v > 0 for v in values):
        raise ValueError(text)
    return values[0], values[1]


def _setting(given, name: str, metadata: dict, key: str, parse, default) -> Setting:
    """A discretization setting: `given`, recorded in the file under `key`, or `default`."""
    if given is not None:
        return Setting(given, "given")
    if key in metadata:
        try:
            return Setting(parse(metadata[key]), "recorded in the file")
        except ValueError:
            raise _damaged(key, metadata[key], name) from None
    return Setting(default, "default")


def _one_of(allowed):
    def parse(text):
        if text not in allowed:
            raise ValueError(text)
        return text

    return parse


def discretization_settings(metadata: dict, request: Request = Request()) -> Settings:
    """Scheme, boundary and scale of a map with ``heightrecon:*`` `metadata`: given in `request`,
    recorded in the file, or the defaults (centred, wrap, 1). A damaged recorded value raises
    `ValueError` saying which keyword to pass."""
    return Settings(
        _setting(request.scheme, "scheme", metadata, io.SCHEME_KEY, _one_of(_SCHEMES), DEFAULT_SCHEME),
        _setting(request.boundary, "boundary", metadata, io.BOUNDARY_KEY, _one_of(_BOUNDARIES), DEFAULT_BOUNDARY),
        _setting(request.scale, "scale", metadata, io.SIGMA_KEY, _recorded_scale, DEFAULT_SCALE),
    )


def check_size(path, shape, scheme: str, boundary: str, what: str = "map") -> None:
    """Raise, saying why and what to do, if an image of `shape` ``(H, W)`` is too small for
    `scheme` and `boundary` (`what` is "map" or "height image")."""
    height, width = shape
    if all(fits_axis(scheme, boundary, n) for n in shape) and max(shape) > 1:
        return
    need, least = MIN_SAMPLES[scheme], MIN_SAMPLES["one-sided"]
    size = f"{path}: the {what} is {width} x {height} pixels"
    if min(height, width) == 1:
        if max(height, width) == 1:
            raise ValueError(
                f"{size}, a single sample with no differences to reconstruct from; "
                f"use a {what} of at least {least} x {least} pixels."
            )
        axis = "high" if height == 1 else "wide"
        if boundary not in STRIP_BOUNDARIES:
            raise ValueError(
                f"{size}: a {what} 1 pixel {axis} has no neighbours for "
                f"boundary={boundary} to extrapolate from; pass boundary='free' (no "
                "differences across the strip)."
            )
    text = (
        f"{size}, but {scheme} differences need at least {need} pixels along each axis "
        "(or exactly 1 with boundary='free' or wrap)"
    )
    if min(height, width) >= least or min(height, width) == 1:
        made = " if the map was made by one-sided differences" if what == "map" else ""
        raise ValueError(f"{text}; pass scheme='one-sided'{made}.")
    raise ValueError(f"{text}; use a {what} of at least {least} x {least} pixels.")


def read_mask(path, shape, map_path=None) -> np.ndarray:
    """The pixels of the image `path` whose first channel is nonzero: the pixels of a map of
    `shape` ``(H, W)`` (the map `map_path`) that belong to it."""
    inside = io.read_image(path)[..., 0] > 0
    of = f" ({map_path})" if map_path is not None else ""
    return _checked_mask(
        inside, shape, path, f"but the map is {shape[1]} x {shape[0]}{of}; pass a mask of the map's size"
    )


def _checked_mask(inside: np.ndarray, shape, name, mismatch: str) -> np.ndarray:
    """`inside` if it is ``(H, W)`` like `shape` and selects some pixel; else a `ValueError` that
    names `name` and, for a wrong shape, says `mismatch`."""
    if inside.shape != tuple(shape):
        raise ValueError(
            f"{name}: the mask is {inside.shape[1] if inside.ndim > 1 else 1} x "
            f"{inside.shape[0] if inside.ndim else 1} {mismatch}."
        )
    if not inside.any():
        raise ValueError(
            f"{name}: the mask selects no pixel (every one is 0 or False); its "
            "nonzero pixels are the ones read and reconstructed."
        )
    return inside


# --------------------------------------------------------------------------------------------
# A normal map file, read for reconstruction


@dataclasses.dataclass(frozen=True, eq=False)
class MapReading:
    """A normal map file as read for reconstruction (`read_map`).

    - `path`, `pixel_shape` ``(H, W, C)``, `dtype`: the file (as the caller named it) and its
      stored pixels.
    - `normal_map`: the decoded `NormalMap` (`plausible` may be `False`: `decide_convention` says).
    - `settings`: scheme, boundary and scale decided; the convention not yet.
    """

    path: Path | str
    pixel_shape: tuple[int, int, int]
    dtype: str
    normal_map: NormalMap
    settings: Settings


def decode_pixels(path, pixels, info: dict, request: Request = Request()) -> NormalMap:
    """The `NormalMap` of the stored `pixels` of file `path` read as `request` says (its layout,
    range, rounding, alpha and mask file)."""
    mask = None if request.mask is None else read_mask(request.mask, pixels.shape[:2], path)
    rounding, maker = request.rounding, request.maker
    if rounding is None and maker is not None and io.ROUNDING_KEY not in io.recorded(info):
        rounding = maker.rounding if maker.rounding is not None and maker.confident("rounding") else None
    with _naming(path):
        return normal_map_from_pixels(
            pixels,
            layout=request.layout,
            value_range=request.value_range,
            rounding=rounding,
            alpha=request.alpha,
            mask=mask,
            info=info,
            path=path,
        )


def read_map(path, request: Request = Request()) -> MapReading:
    """Read the normal map `path` and decide its discretization: the settings given in
    `request`, else recorded in the file, else the defaults. Raises `ValueError` naming the file
    if it cannot be read, is too small for the discretization, or cannot be decoded."""
    pixels, info = io.read_pixels(path)
    with _naming(path):
        settings = discretization_settings(io.recorded(info), request)
    check_size(path, pixels.shape[:2], settings.scheme.value, settings.boundary.value)
    nm = decode_pixels(path, pixels, info, request)
    return MapReading(path, tuple(pixels.shape), str(pixels.dtype), nm, settings)


def _not_a_normal_map(path, nm: NormalMap, request: Request) -> ValueError:
    options = "layout=" + (" and value_range=" if nm.bits is None else "")
    masks = "alpha='mask' or mask=FILE" if len(nm.channels) == 4 else "mask=FILE"
    unmasked = request.mask is None and request.alpha == "ignore"
    background = f", or pass {masks} if only a background is not" if unmasked else ""
    return ValueError(
        f"{path}: the pixels do not decode to unit normals with z > 0 (is this a "
        f"normal map?); check {options}{background}."
    )


def decide_convention(reading: MapReading, request: Request = Request()) -> Settings:
    """`reading`'s settings with the convention decided, and the scheme and boundary where neither
    the caller nor the file decided them: each given in `request`, else recorded in the file, else
    identified from the map (`identify`, with `request.x_sign` as the prior for the sign pair no
    data can tell), with its confidence. When only the convention is left, it is
    detected under the given or recorded rule (`detect_convention`). A convention told with a
    confidence below `CONFIDENT` warns. Raises `ValueError` if the map does not decode to normals."""
    nm, path, settings = reading.normal_map, reading.path, reading.settings
    convention = _given_or_recorded_convention(nm, path, request)
    if not (nm.plausible or (convention is not None and _plausible_as(nm, convention.value))):
        raise _not_a_normal_map(path, nm, request)
    open_rule = settings.scheme.source == "default" or settings.boundary.source == "default"
    pooled = request.maker is not None  # the maker's maps told it together: reported once, by the caller
    if open_rule or (pooled and convention is None):
        if request.maker is not None:
            found = request.maker
        else:
            with _naming(path):
                found = identify_map(nm, settings.scale.value, request.x_sign)
            if not found.explained and any(note.startswith("no candidate") for note in found.notes):
                # (Vectors that are not unit length were reported when the map was read.)
                warnings.warn(f"{path}: {_unexplained(found)}", NormalMapWarning, stacklevel=2)
        if not nm.valid.all() and found.scheme not in GRAPH_SCHEMES:
            found = _masked_candidate(found)
        settings = dataclasses.replace(
            settings,
            scheme=_identified(settings.scheme, found.scheme, found.confidence["scheme"]),
            boundary=_identified(settings.boundary, found.boundary, found.confidence["boundary"]),
            identification=found,
        )
        if convention is None:
            confidence = found.confidence["convention"]
            if not pooled:
                _warn_unsure(path, confidence)
            convention = Setting(found.convention, "detected", confidence)
        return dataclasses.replace(settings, convention=convention)
    if convention is not None:
        return dataclasses.replace(settings, convention=convention)
    with _naming(path):
        detected = detect_convention(
            nm.normals,
            scheme=settings.scheme.value,
            boundary=settings.boundary.value,
            scale=settings.scale.value,
            valid=nm.valid,
            x_sign=request.x_sign,
        )
    _warn_unsure(path, detected.confidence if np.isfinite(detected.curl) else 0.0)
    convention = Setting(detected.convention, "detected", detected.confidence)
    return dataclasses.replace(settings, convention=convention, detection=detected)


def _plausible_as(nm: NormalMap, convention: Convention) -> bool:
    """Whether `nm` looks like a normal map stored by `convention` (given by the caller), whose
    z may be stored negated (``x+y+z-``): read on a subsample of its valid pixels."""
    z_sign = _stored_z_sign(convention)
    if z_sign > 0:
        return False  # the reading's own check held for z stored as it is
    stride = max(1, int(np.sqrt(nm.valid.size / _FEWEST_SAMPLED)))
    sample = nm.normals[::stride, ::stride][nm.valid[::stride, ::stride]]
    return sample.size > 0 and _plausible(sample, z_sign)


def identify_map(nm: NormalMap, scale, x_sign: int = 1) -> Identification:
    """`identify` on a decoded map, with the rounding it was decoded with (and the confidence of
    that rounding where it was identified from the codes)."""
    # The codes where their rounding was identified from them as `identify` identifies it (the same
    # subsample): it decodes only what it reads. Otherwise the normals decoded by the map's rounding.
    if nm.codes is not None and nm.rounding_confidence is not None and nm.rounding_confidence >= CONFIDENT:
        found = identify(nm.codes, bits=nm.bits, scale=scale, x_sign=x_sign, valid=nm.valid)
    else:
        found = identify(nm.normals, scale=scale, x_sign=x_sign, valid=nm.valid)
    if nm.rounding is None:
        return found
    confidence = dict(found.confidence)
    if nm.rounding_confidence is not None:
        confidence["rounding"] = nm.rounding_confidence
    return dataclasses.replace(found, rounding=cast(Rounding, nm.rounding), confidence=confidence)


def _masked_candidate(found: Identification) -> Identification:
    """`found` with the best candidate of the seed's two schemes: the map has pixels to leave
    out, and a mask is solved for those only. Its scheme confidence is 0: it is not the data's
    choice, and the note says which operator fit best."""
    ranked = [c for c in found.candidates if c.scheme in GRAPH_SCHEMES and c.convention == found.convention]
    if not ranked:
        return found
    best = ranked[0]
    confidence = dict(found.confidence, scheme=0.0)
    note = f"a masked map is read with the seed's schemes: {best.scheme} (the {found.scheme} operator fits best)"
    return dataclasses.replace(
        found, scheme=best.scheme, boundary=best.boundary, confidence=confidence, notes=(*found.notes, note)
    )


def _given_or_recorded_convention(nm: NormalMap, path, request: Request) -> Setting[Convention] | None:
    if request.convention is not None:
        with _naming(path):
            return Setting(as_convention(request.convention), "given")
    if io.CONVENTION_KEY in nm.metadata:
        recorded = nm.metadata[io.CONVENTION_KEY]
        try:
            return Setting(as_convention(recorded), "recorded in the file")
        except ValueError:
            damaged = _damaged(io.CONVENTION_KEY, recorded, "convention")
            raise ValueError(f"{path}: {damaged}") from None
    return None


def _identified(setting: Setting, value, confidence: float) -> Setting:
    """`setting` if the caller or the file gave it; else `value`, the candidate with the smallest
    least-squares residual (`identify`), with its confidence: where that is low the candidates fit
    the map about equally well, and the confidence is printed and kept with the setting."""
    if setting.source != "default":
        return setting
    return Setting(value, "detected", confidence)


def _warn_unsure(path, confidence: float) -> None:
    if confidence < CONFIDENT:
        warnings.warn(
            f"{path}: the convention cannot be told from this map (confidence {confidence:.2f}); pass convention=.",
            UserWarning,
            stacklevel=3,
        )


def _unexplained(found: Identification) -> str:
    note = next(n for n in found.notes if n.startswith("no candidate"))
    return f"{note}; the reconstruction may mean nothing"


@dataclasses.dataclass(frozen=True, eq=False)
class Solved:
    """A map reconstructed (`reconstruct_map`): the `result`, whether every solve `converged`,
    and how many of the map's `pixels` were `unusable` (masked, transparent, ``z <= 0`` or not
    finite; reconstructed with a mask when there are any)."""

    result: Reconstruction
    converged: bool
    unusable: int
    pixels: int

    @property
    def gradient_residual(self) -> float:
        return float(np.max(np.asarray(self.result.gradient_residual)))


def reconstruct_map(
    reading: MapReading,
    settings: Settings,
    method: str | AbstractMethod = "auto",
    *,
    boundary_height: float | None = None,
    prior: tuple[np.ndarray, np.ndarray] | None = None,
) -> Solved:
    """Reconstruct the heights of `reading` with `settings` (convention decided) by `method`, the
    first and last rows and columns held at `boundary_height` if given (a Dirichlet boundary),
    with the depth prior ``(depth, weight)`` if given.

    The unusable pixels are left out by a mask; if none is usable, `ValueError`. A solve that does
    not converge warns."""
    from ._reconstruct import reconstruct

    path = reading.path
    normals, valid = reading.normal_map.arranged_for_solve(settings.decided_convention.value)
    unusable = int(np.count_nonzero(~valid))
    if unusable == valid.size:
        raise ValueError(
            f"{path}: no pixel is usable (each is masked, transparent, has z <= 0 "
            "or is not finite); check convention= and mask=."
        )
    with _naming(path):
        result = reconstruct(
            normals,
            settings.discretization,
            method=method,
            mask=valid if unusable else None,
            bits=reading.normal_map.bits,
            rounding=cast(Rounding, reading.normal_map.rounding or "truncate"),
            boundary_heights=boundary_height,
            prior=prior,
            residual=True,
        )
    converged = bool(np.all(np.asarray(result.converged)))
    if not converged:
        warnings.warn(f"{path}: the solver did not converge; the heights are approximate.", UserWarning, stacklevel=2)
    return Solved(result, converged, unusable, valid.size)


def heights_to_write(height, output, *, normalize: bool = False) -> tuple[np.ndarray, int]:
    """The heights ``(H, W)`` to store in `output`, and how many unknown (NaN) ones were filled.

    With `normalize` the known heights are rescaled to ``0..1``. A PNG has no NaN: there unknown
    heights become the lowest known height; float formats keep NaN."""
    height = np.asarray(height, np.float64)
    unknown = np.isnan(height)
    if normalize and not unknown.all():
        lo, hi = float(np.nanmin(height)), float(np.nanmax(height))
        height = (height - lo) / (hi - lo) if hi > lo else np.where(unknown, np.nan, 0.0)
    if unknown.any() and Path(output).suffix.lower() == ".png":
        fill = float(np.nanmin(height)) if not unknown.all() else 0.0
        return np.where(unknown, fill, height), int(np.count_nonzero(unknown))
    return height, 0


def write_reconstruction(
    solved: Solved, output, *, normalize: bool = False, bits: int = 16, overwrite: bool = False
) -> tuple[HeightImage, int]:
    """Write the heights of `solved` to `output` (see `heights_to_write`, `write_height`);
    returns what the file holds and how many unknown heights a PNG got as the lowest one."""
    height, filled = heights_to_write(solved.result.height, output, normalize=normalize)
    return write_height(output, height, bits=bits, overwrite=overwrite), filled


# --------------------------------------------------------------------------------------------
# Describing a file (`heightrecon info`)


def is_height_image(pixels, info: dict) -> bool:
    """Whether stored pixels are heights rather than a normal map: one channel, or the offset
    and scale `write_height` records."""
    return pixels.shape[2] == 1 or io.OFFSET_KEY in info


@dataclasses.dataclass(frozen=True, eq=False)
class Inspection:
    """What `inspect_map` found in a normal map.

    - `settings`: the scheme and boundary the detection assumed (given, recorded or default).
    - `detection`: the detected convention, or `None` if the map is smaller than `need` pixels
      along an axis, too small for the scheme's differences.
    - `recorded`: the convention recorded in the file, if any.
    - `convention`: the one that arranges the map: recorded, else detected, else OpenGL.
    - `invalid`: how many pixels are unusable under it.
    - `identification`: how the map was most probably made (`identify`), with its confidences.
    """

    settings: Settings
    detection: Detection | None
    need: int
    recorded: Convention | None
    convention: Convention
    invalid: int
    identification: Identification


def inspect_map(path, nm: NormalMap, request: Request = Request()) -> Inspection:
    """Detect and read the convention of the decoded map `nm` of file `path`.

    The detection assumes the scheme and boundary given in `request`, else recorded, else the
    defaults (and scale 1: the detection does not depend on it when the two scales are equal)."""
    with _naming(path):
        settings = discretization_settings(nm.metadata, request)
    scheme, boundary = settings.scheme.value, settings.boundary.value
    need = MIN_SAMPLES[scheme]
    found = None
    if min(nm.shape) >= need:
        with _naming(path):
            found = detect_convention(
                nm.normals, scheme=scheme, boundary=boundary, valid=nm.valid, x_sign=request.x_sign
            )
    recorded = None
    if io.CONVENTION_KEY in nm.metadata:
        with _naming(path):
            recorded = as_convention(nm.metadata[io.CONVENTION_KEY])
    convention = recorded or (found.convention if found is not None else as_convention("opengl"))
    _, valid = nm.arranged(convention)
    with _naming(path):
        identified = identify_map(nm, settings.scale.value, request.x_sign)
    return Inspection(settings, found, need, recorded, convention, int(np.count_nonzero(~valid)), identified)


# --------------------------------------------------------------------------------------------
# Height image -> normal map (`heightrecon normals`)


def normals_of_height(
    heights: HeightImage,
    convention,
    scheme: str = DEFAULT_SCHEME,
    boundary: str = DEFAULT_BOUNDARY,
    scale=None,
    *,
    name=None,
) -> tuple[np.ndarray, Discretization]:
    """The normal map of the height image `heights` made by `scheme`, `boundary`, `scale` in
    `convention`, and its `Discretization`. Raises `ValueError` naming the file (`name`, else the
    image's path) if the image is too small for the rule or has unknown (NaN) heights."""
    from ._forward import normals_from_height

    path = name if name is not None else heights.path
    check_size(path, heights.height.shape, scheme, boundary, "height image")
    unknown = int(np.count_nonzero(~np.isfinite(heights.height)))
    if unknown:
        raise ValueError(
            f"{path}: {unknown} height value(s) are unknown (NaN); a normal map "
            "needs a height at every pixel, so fill them first."
        )
    disc = as_convention(convention).discretization(scheme, boundary, scale)
    with _naming(path):
        return np.asarray(normals_from_height(heights.height, disc)), disc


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
    pixels, info = io.read_pixels(path)
    return height_from_pixels(pixels, info, path)


def height_from_pixels(pixels, info: dict | None = None, path=None, *, allow_infinite: bool = False) -> HeightImage:
    """Heights from stored pixels ``(H, W, C)`` and the file's metadata `info` (see
    `read_height`); infinite heights raise `ValueError` unless `allow_infinite`."""
    pixels = np.asarray(pixels)
    if pixels.ndim == 2:
        pixels = pixels[:, :, None]
    info = info or {}
    path = Path(path) if path is not None else None
    name = path if path is not None else "height image"
    channels = pixels.shape[2]
    dtype = pixels.dtype
    kind = f"{channels}-channel {dtype}"
    if channels in (1, 2):
        values = pixels[..., 0]
    elif channels in (3, 4):
        values = None
    else:
        raise ValueError(f"{name}: a height image has 1 to 4 channels; this one has {channels}.")
    offset = scale = None
    if dtype.kind in "ui":
        top = {np.dtype(np.uint8): 255, np.dtype(np.uint16): 65535}.get(dtype)
        if top is None:
            raise ValueError(
                f"{name}: integer pixels of type {dtype} are not supported; use 8- or 16-bit integers or float."
            )
        if values is None:
            height = _intensity64(pixels) / top
            source = f"{kind}: intensity (0.2125 R + 0.7154 G + 0.0721 B) / {top}"
        elif io.OFFSET_KEY in info and io.SCALE_KEY in info:
            offset = _parse_float(info[io.OFFSET_KEY], name)
            scale = _parse_float(info[io.SCALE_KEY], name)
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
    if not allow_infinite and np.any(np.isinf(height)):
        bad = int(np.count_nonzero(np.isinf(height)))
        raise ValueError(f"{name}: {bad} height value(s) are infinite.")
    return HeightImage(height, offset, scale, path, source)


def _parse_float(value, path) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        raise ValueError(
            f"{path}: metadata value {value!r} is not a number; the file's heightrecon metadata is damaged."
        ) from None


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


def write_height(
    path, height, *, bits: int = 16, overwrite: bool = False, attributes: dict | None = None
) -> HeightImage:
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
    suffix = io.suffix_of(path)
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
            raise ValueError(
                f"{path}: a PNG cannot store unknown (NaN) heights; fill them first or "
                "write .exr, .tif or .npy, which keep NaN."
            )
        codes, offset, scale = quantize_height(h, bits)
        extra.update(
            {
                io.OFFSET_KEY: repr(offset),
                io.SCALE_KEY: repr(scale),
                "ImageDescription": f"heights = {io.OFFSET_KEY} + {io.SCALE_KEY} * code",
            }
        )
        io.write_image(path, codes, overwrite=overwrite, attributes=extra)
        stored = offset + scale * codes.astype(np.float64)
        source = f"{bits}-bit codes, height = {offset!r} + {scale!r} * code"
        return HeightImage(stored, offset, scale, path, source)
    if suffix == ".npy":
        values = h if h.dtype.kind == "f" else h.astype(np.float64)
        io.write_image(path, values, overwrite=overwrite)
        return HeightImage(values.astype(np.float64), None, None, path, f"{values.dtype} array")
    values = h.astype(np.float32)
    io.write_image(path, values, overwrite=overwrite, attributes=extra)
    return HeightImage(values.astype(np.float64), None, None, path, "float32 heights")


# --------------------------------------------------------------------------------------------
# Normal maps


@dataclasses.dataclass(frozen=True, eq=False)
class NormalMap:
    """A normal map as read: decoded vectors in the file's channel order, and what was found.

    - `normals`: float64 ``(H, W, 3)`` in ``[-1, 1]``, channels as stored (for two-channel maps the
      two stored channels then the rebuilt z). No convention is applied yet: see `arranged`. For
      a three-channel map of integer codes it is decoded from `codes` on first use only: the
      command line hands the codes to `reconstruct`, which decodes them inside the solve.
    - `codes`: the three stored channels of an integer map (a view of the pixels), else `None`.
    - `decoded`: the normals decoded when the map was read (float maps, two-channel layouts), else
      `None`.
    - `valid`: ``(H, W)`` pixels that can be used: finite, inside the mask if one was given, and
      opaque if alpha was used as a mask.
    - `bits`: 8 or 16 for integer codes, `None` for float maps.
    - `layout`: ``"rgb"``, ``"rg"`` (BC5: x, y) or ``"ag"`` (DXT5nm: x in alpha, y in green).
    - `value_range`: ``"codes"`` (integers), ``"unit"`` (float colour ``0..1``, Eq 2) or
      ``"signed"`` (float ``-1..1``).
    - `rounding`: the encoder rule used to decode integer codes (`None` for float maps), and
      `rounding_confidence` that of `identify_rounding` when it was left to the codes.
    - `srgb`: ``"looks"`` if the values look sRGB-encoded (neutral ≈ 188 of 255), ``"tagged"`` if
      only the file says sRGB, `None` otherwise.
    - `dtype`, `channels`: the file's pixel type and channel names.
    - `metadata`: the ``heightrecon:*`` attributes found in the file.
    - `notes`: what was detected or assumed, in words.
    - `plausible`: whether the decoded vectors look like normals (near unit length, z mostly
      positive); `False` for a colour texture or a map read with the wrong layout or range.
    """

    decoded: np.ndarray | None
    valid: np.ndarray
    bits: int | None
    layout: str
    value_range: str
    rounding: str | None
    rounding_confidence: float | None
    srgb: str | None
    dtype: str
    channels: tuple[str, ...]
    metadata: dict
    notes: tuple[str, ...]
    plausible: bool = True
    path: Path | None = None
    codes: np.ndarray | None = None

    @functools.cached_property
    def normals(self) -> np.ndarray:
        if self.decoded is not None:
            return self.decoded
        assert self.codes is not None
        return _decode_channels(self.codes, "codes", cast("Rounding | None", self.rounding))

    @property
    def shape(self) -> tuple[int, int]:
        return self.valid.shape

    def arranged(self, convention) -> tuple[np.ndarray, np.ndarray]:
        """Normals with `convention`'s channel order undone, and the pixels that are usable.

        Returns ``(normals, valid)``: normals ``(H, W, 3)`` ordered x, y, z for
        ``convention.discretization(...)``, with unusable pixels (invalid, or ``z <= 0``) set to
        ``(0, 0, 1)`` so that they can be passed to `reconstruct` together with ``mask=valid``.
        """
        n = as_convention(convention).channels_to_axes(self.normals)
        facing = n[..., 2] > 0  # False where z is NaN
        valid = self.valid & facing if self.bits is not None else self.valid & np.all(np.isfinite(n), axis=-1) & facing
        if not valid.all():
            n = np.where(valid[..., None], n, np.array([0.0, 0.0, 1.0]))
        return n, valid

    def arranged_for_solve(self, convention) -> tuple[np.ndarray, np.ndarray]:
        """`arranged`, but the codes themselves (channels reordered, none decoded) where the map is
        integer codes and `convention` keeps z's sign: `reconstruct` then decodes them where it
        reads them, with `rounding`. Pixels whose z code decodes to ``z <= 0`` are not `valid`."""
        conv = as_convention(convention)
        if self.codes is None or self.rounding is None or conv.signs[conv.axes.index(2)] != 1:
            return self.arranged(conv)
        order = [conv.axes.index(axis) for axis in range(3)]  # the stored channel of x, y, z
        codes = self.codes[..., order]
        from ._encoding import decode

        levels = np.arange(2 ** (self.bits or 8), dtype=self.codes.dtype)
        decoded = np.asarray(
            decode(np.stack([levels] * 3, -1), bits=self.bits or 8, rounding=cast(Rounding, self.rounding))
        )
        facing_code = decoded[:, 2] > 0
        return codes, self.valid & facing_code[codes[..., 2]]


#: Fewest pixels the statistics of `normal_map_from_pixels` read, where the map has that many.
_FEWEST_SAMPLED = 4096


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


def _plausible(n: np.ndarray, z_sign: int = 1) -> bool:
    """Whether decoded vectors look like a normal map: near unit length, z mostly positive (times
    `z_sign`, -1 for a convention such as ``x+y+z-`` that stores it negated), in whichever channel
    holds it (a BGR map's first)."""
    z_channel, _ = stored_z(n)
    return _unit_error(n) < 0.2 and z_sign * float(np.median(n[..., z_channel])) > 0


def _stored_z_sign(convention) -> int:
    """The sign with which `convention` stores z (-1 for ``x+y+z-``); +1 where it cannot be read
    (a damaged record is reported where the convention is decided)."""
    try:
        conv = as_convention(convention)
    except ValueError:
        return 1
    return conv.signs[conv.axes.index(2)]


def _plausible_xy(xy: np.ndarray) -> bool:
    """Whether two decoded channels look like the x, y of a two-channel map: varying, and mostly
    inside the unit disc (a flat colour or a black or white image is not)."""
    varying = np.ptp(xy, axis=0).max() > 0
    return bool(varying) and float(np.median(np.hypot(xy[..., 0], xy[..., 1]))) < 1


def _decode_channels(values: np.ndarray, value_range: str, rounding: Rounding | None) -> np.ndarray:
    from ._encoding import decode

    if value_range == "codes":
        return np.asarray(decode(values, rounding=rounding or "truncate"), np.float64)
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


def _stored_encoding(
    dtype: np.dtype, value_range: str, rounding, metadata: dict, name: str, notes: list, codes=None
) -> tuple[int | None, str, Rounding | None, float | None]:
    """``(bits, value_range, rounding, confidence)`` of stored pixels of `dtype`; `value_range` may
    stay auto; `confidence` is that of a rounding identified from the codes, else `None`.
    A rounding neither given nor recorded is identified from `codes` (a subsample of the pixels
    that count) where they tell it, else the seed's truncation."""
    from ._encoding import storage_bits

    if dtype.kind == "f":
        return None, value_range, None, None
    if dtype.kind not in "ui":
        raise ValueError(f"{name}: pixels of type {dtype} are not supported.")
    bits = storage_bits(dtype)
    if bits is None:
        raise ValueError(
            f"{name}: integer pixels of type {dtype} are not supported; normal maps are 8- or 16-bit codes or float."
        )
    if value_range != "auto":
        notes.append(f"value range {value_range} ignored: integer codes are decoded by their rounding rule")
    confidence = None
    if rounding is None and io.ROUNDING_KEY in metadata:
        rounding = str(metadata[io.ROUNDING_KEY])
        notes.append(f"rounding {rounding!r} (recorded in the file)")
    elif rounding is None:
        rounding = "truncate"
        found = identify_rounding(codes[..., :3], bits) if codes is not None and codes.shape[-1] >= 3 else None
        confidence = None if found is None else found[1]
        if found is not None and found[1] >= CONFIDENT:
            rounding = found[0]
            notes.append(f"rounding {rounding!r} (identified from the codes, confidence {found[1]:.2f})")
        else:
            told = "" if found is None else f"; the codes cannot tell (confidence {found[1]:.2f})"
            notes.append(
                f"rounding 'truncate' (assumed: the seed default{told}; pass rounding='round' if the maker rounded)"
            )
    if rounding not in get_args(Rounding):
        raise ValueError(f"{name}: unknown rounding {rounding!r}; use {' or '.join(map(repr, get_args(Rounding)))}.")
    return bits, "codes", cast(Rounding, rounding), confidence  # one of the literal's values, checked above


def _pixels_that_count(pixels: np.ndarray, alpha: str, mask, name: str, notes: list):
    """``(inside, finite)``: the pixels whose values decide layout, range and plausibility (finite,
    in `mask`, opaque if alpha is the mask), and those with every channel finite."""
    height, width, channels = pixels.shape
    finite = np.all(np.isfinite(pixels), axis=-1) if pixels.dtype.kind == "f" else np.ones((height, width), bool)
    inside = finite.copy()
    if not finite.any():
        raise ValueError(f"{name}: no pixel is finite (each has a NaN or infinite channel); there is nothing to read.")
    if mask is not None:
        mask = np.asarray(mask)
        if mask.dtype != bool:
            raise ValueError(
                f"{name}: the mask must be a boolean array of shape {(height, width)} "
                f"like the map; got {mask.dtype} {mask.shape}."
            )
        inside &= _checked_mask(
            mask, (height, width), name, f"but must be a boolean array of shape {(height, width)} like the map"
        )
    if alpha == "mask":
        if channels != 4:
            raise ValueError(
                f"{name}: alpha as a mask needs a fourth channel; this map has {channels} (pass alpha='ignore')."
            )
        opaque = pixels[..., 3] > 0
        if not opaque.any():
            raise ValueError(
                f"{name}: every pixel is transparent (alpha 0), so alpha='mask' leaves "
                "nothing to read; pass alpha='ignore' if alpha is not a mask."
            )
        inside &= opaque
        notes.append(f"alpha as mask: {int(np.count_nonzero(~opaque))} transparent pixel(s)")
    if not inside.any():
        raise ValueError(f"{name}: no pixel is finite, inside the mask and opaque; there is nothing to read.")
    return inside, finite


def _detect_range(sample: np.ndarray, decoded, notes: list) -> str:
    """Value range of float pixels `sample` ``(N, C)``: negative values, or the reading of three
    channels closer to unit length."""
    if float(sample.min()) < -1e-3:
        notes.append("float values below 0: raw -1..1 normals (detected)")
        return "signed"
    if sample.shape[1] >= 3 and _unit_error(decoded((0, 1, 2), "signed")) < _unit_error(decoded((0, 1, 2), "unit")):
        notes.append("float values 0..1 that are unit vectors as they stand: raw -1..1 normals (detected)")
        return "signed"
    notes.append("float values 0..1: colour, decoded as 2C - 1 (detected)")
    return "unit"


def _detect_layout(sample: np.ndarray, decoded, z_sign: int = 1) -> Layout:
    """Layout of pixels `sample` ``(N, C)`` whose channel count leaves a choice; `z_sign` is the
    sign with which the recorded convention stores z."""
    channels = sample.shape[1]
    if channels == 2:
        return "rg"
    if _plausible(decoded((0, 1, 2)), z_sign):
        return "rgb"
    if channels == 4 and np.ptp(sample[:, 3]) > 0 and np.ptp(sample[:, 0]) == 0 and _plausible_xy(decoded((3, 1))):
        return "ag"
    if np.ptp(sample[:, 2]) == 0 and _plausible_xy(decoded((0, 1))):
        return "rg"
    return "rgb"


def _not_unit_note(normals: np.ndarray, channels: int, bits) -> str:
    hints = ["layout='rg'"] + (["layout='ag'"] if channels == 4 else [])
    if bits is None:
        hints.append("another value_range=")
    return (
        f"the vectors are not unit vectors with z > 0 (median length error "
        f"{_unit_error(normals):.2f}): is this a normal map? (try {', '.join(hints[:-1])}"
        f"{' or ' if len(hints) > 1 else ''}{hints[-1]})"
    )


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
        NormalMapWarning,
        stacklevel=4,
    )
    return True


def normal_map_from_pixels(
    pixels,
    *,
    layout: Layout = "auto",
    value_range: ValueRange = "auto",
    rounding: str | None = None,
    alpha: Alpha = "ignore",
    mask=None,
    info: dict | None = None,
    path=None,
) -> NormalMap:
    """Decode stored pixels ``(H, W, C)`` into a `NormalMap` (see `read_normal_map`)."""
    name = str(path) if path is not None else "normal map"
    pixels = np.asarray(pixels)
    if pixels.ndim == 2:
        pixels = pixels[:, :, None]
    info = dict(info or {})
    _choice(layout, _LAYOUTS, "layout")
    _choice(value_range, _RANGES, "value_range")
    _choice(alpha, _ALPHA, "alpha")
    metadata = io.recorded(info)
    recorded_convention = metadata.get(io.CONVENTION_KEY)
    z_sign = _stored_z_sign(recorded_convention or "opengl")  # x+y+z- stores z negated
    notes = []
    channels = pixels.shape[2]
    if channels == 1:
        raise ValueError(
            f"{name}: one channel is a height image, not a normal map; make a normal "
            "map from it with `heightrecon normals` (normals_from_height)."
        )
    if channels > 4:
        raise ValueError(f"{name}: a normal map has 2 to 4 channels; this one has {channels}.")
    if layout == "ag" and alpha == "mask":
        raise ValueError(f"{name}: alpha holds x in the 'ag' (DXT5nm) layout, so it cannot be a mask.")
    inside, finite = _pixels_that_count(pixels, alpha, mask, name, notes)
    stride = max(1, int(np.sqrt(pixels.shape[0] * pixels.shape[1] / 2**18)))
    codes = pixels[::stride, ::stride][inside[::stride, ::stride]]
    bits, stored_range, rounding, rounding_confidence = _stored_encoding(
        pixels.dtype, value_range, rounding, metadata, name, notes, codes[:, None] if codes.size else None
    )
    stored = np.where(finite[..., None], pixels, 0) if not finite.all() else pixels
    # Range, layout, plausibility and sRGB are statistics: read from every stride-th pixel that
    # counts (about 2^18 of them), or from all where that leaves too few.
    sampled = np.zeros_like(inside)
    sampled[::stride, ::stride] = inside[::stride, ::stride]
    if np.count_nonzero(sampled) < min(np.count_nonzero(inside), _FEWEST_SAMPLED):
        sampled = inside
    sample = stored[sampled]

    def decoded(idx, rng=None):
        return _decode_channels(sample[:, list(idx)], rng or stored_range, rounding)

    if stored_range == "auto":
        stored_range = _detect_range(sample, decoded, notes)
    detected = layout == "auto"
    if detected:
        layout = _detect_layout(sample, decoded, z_sign)
    if layout != "rgb":
        what = "x in alpha, y in green, as DXT5nm" if layout == "ag" else "x, y as in BC5"
        notes.append(f"layout {layout!r} ({what}{', detected' if detected else ''}): z rebuilt")
    if layout == "ag" and channels != 4:
        raise ValueError(f"{name}: layout 'ag' needs four channels (x in alpha); this map has {channels}.")
    if layout == "rgb" and channels < 3:
        raise ValueError(f"{name}: layout 'rgb' needs three channels; this map has {channels}.")
    if detected and layout == "ag" and alpha == "mask":
        raise ValueError(f"{name}: alpha holds x in the 'ag' (DXT5nm) layout, so it cannot be a mask.")

    codes = None
    if layout == "rgb":
        if stored_range == "codes" and pixels.dtype.kind in "iu":
            codes, normals = stored[..., :3], None  # decoded where they are read (`NormalMap.normals`)
            sampled_normals = decoded((0, 1, 2))
        else:
            normals = _decode_channels(stored[..., :3], stored_range, rounding)
            sampled_normals = normals[sampled]
        plausible = _plausible(sampled_normals, z_sign)
        if not plausible and recorded_convention is None and _plausible(sampled_normals, -z_sign):
            # Unit vectors whose z is mostly negative: a convention such as x+y+z- made them,
            # and the convention's detection keeps the sign the data show.
            plausible = True
            notes.append("z is stored negated (below 0 on most pixels, as x+y+z- stores it): read so")
        elif not plausible:
            notes.append(_not_unit_note(sampled_normals, channels, bits))
    else:
        xy = _decode_channels(stored[..., [0, 1] if layout == "rg" else [3, 1]], stored_range, rounding)
        normals, clamped = _rebuild_z(xy)
        sampled_normals = normals[sampled]
        clipped = int(np.count_nonzero(clamped & inside))
        plausible = True
        if clipped:
            notes.append(f"{clipped} pixel(s) with x² + y² ≥ 1: z clamped to {Z_MIN:g}")
    if not finite.all() and normals is not None:
        normals = np.where(finite[..., None], normals, np.nan)
    if channels == 4 and alpha == "ignore" and layout != "ag":
        notes.append(
            "alpha ignored"
            + ("" if np.ptp(pixels[..., 3]) == 0 else " (it varies: pass alpha='mask' to use it as a mask)")
        )

    srgb = None
    tags = tuple(c for c in info.get("png:colour_chunks", ()) if c in ("sRGB", "iCCP", "gAMA=1/2.2"))
    if stored_range in ("codes", "unit"):
        if _srgb_check(sample, bits, layout, sampled_normals, tags, name):
            srgb = "looks"
            if not plausible:  # a normal map after all, only wrongly encoded
                plausible = True
                notes = [n for n in notes if not n.startswith("the vectors are not unit vectors")]
        elif tags:
            srgb = "tagged"
            notes.append(
                f"the file is tagged sRGB ({', '.join(tags)}) but its values look linear "
                "(neutral ≈ 128): read as linear data"
            )
    return NormalMap(
        decoded=normals,
        codes=codes,
        valid=inside,
        bits=bits,
        layout=layout,
        value_range=stored_range,
        rounding=rounding,
        rounding_confidence=rounding_confidence,
        srgb=srgb,
        dtype=str(pixels.dtype),
        channels=tuple(info.get("channels", ())),
        metadata=metadata,
        notes=tuple(notes),
        plausible=plausible,
        path=Path(path) if path is not None else None,
    )


def read_normal_map(
    path,
    *,
    layout: Layout = "auto",
    value_range: ValueRange = "auto",
    rounding: str | None = None,
    alpha: Alpha = "ignore",
    mask=None,
) -> NormalMap:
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
    Unit vectors whose z is mostly negative are a map of a convention that stores z negated
    (``x+y+z-``): read so where the file records no convention, with a note. A map whose neutral
    value looks sRGB-encoded (≈ 188 instead of 128) raises a `NormalMapWarning`. Bad files raise
    `ValueError` naming the file.
    """
    pixels, info = io.read_pixels(path)
    return normal_map_from_pixels(
        pixels, layout=layout, value_range=value_range, rounding=rounding, alpha=alpha, mask=mask, info=info, path=path
    )


def write_normal_map(
    path,
    normals,
    *,
    bits: int = 8,
    rounding: Rounding = "truncate",
    convention=None,
    value_range: str = "unit",
    disc=None,
    overwrite: bool = False,
) -> Path:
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

    path = Path(path)
    suffix = io.suffix_of(path)
    n = np.asarray(normals, np.float64)
    if n.ndim != 3 or n.shape[2] != 3:
        raise ValueError(f"normals must have shape (H, W, 3); got {n.shape}.")
    attributes = {io.ROUNDING_KEY: rounding}
    if convention is not None:
        conv = as_convention(convention)
        n = conv.axes_to_channels(n)
        attributes[io.CONVENTION_KEY] = conv.spec
    if disc is not None:
        attributes.update(
            {
                io.SCHEME_KEY: disc.scheme,
                io.BOUNDARY_KEY: disc.boundary,
                io.SIGMA_KEY: f"{disc.scale[0]!r} {disc.scale[1]!r}",
            }
        )
    if suffix in (".png", ".tif", ".tiff"):
        pixels = np.asarray(encode(n, bits=bits, rounding=rounding))
    elif suffix == ".exr":
        _choice(value_range, tuple(r for r in _RANGES if r != "auto"), "value_range")
        attributes.pop(io.ROUNDING_KEY)
        pixels = ((n + 1) / 2 if value_range == "unit" else n).astype(np.float32)
    else:
        attributes = {}
        pixels = n
    return io.write_image(path, pixels, overwrite=overwrite, attributes=attributes)
