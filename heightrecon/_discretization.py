"""The one description of how a normal map is made from a height field."""

from __future__ import annotations

import dataclasses
import math
from typing import Literal, get_args

Scheme = Literal["one-sided", "centred", "sobel", "scharr", "prewitt", "spectral"]
Boundary = Literal["wrap", "extrapolate", "duplicate", "free"]
YAxis = Literal["down", "up"]
#: How a maker turned a normal component into a code (Section 2.5): the seed truncates, glTF and
#: most bakers round. Named here, beside the rules of the differences, so that the command line
#: can list it without loading the array code of `heightrecon._encoding`.
Rounding = Literal["truncate", "round"]

_SCHEME_ALIASES = {
    "one-sided": "one-sided",
    "onesided": "one-sided",
    "forward": "one-sided",
    "centred": "centred",
    "centered": "centred",
    "central": "centred",
    "sobel": "sobel",
    "scharr": "scharr",
    "prewitt": "prewitt",
    "spectral": "spectral",
    "fourier": "spectral",
}
_BOUNDARY_ALIASES = {
    "wrap": "wrap",
    "wrap-around": "wrap",
    "periodic": "wrap",
    "extrapolate": "extrapolate",
    "linear": "extrapolate",
    "duplicate": "duplicate",
    "free": "free",
}
_Y_AXES = get_args(YAxis)

#: Fewest samples along an axis for which each scheme's differences are defined (Section 2.4):
#: one-sided rules read ``h[n-2]`` (Eq 7), centred ones ``h[n-3]`` (Eq 9); a centred wrap-around on
#: two samples would make every difference ``h[1] - h[1] = 0``.
MIN_SAMPLES = {"one-sided": 2, "centred": 3, "sobel": 3, "scharr": 3, "prewitt": 3, "spectral": 3}

#: The operators other tools use (issue 16): a centred difference along one axis (Eq 5, with the
#: boundary rule's ghost samples) followed by these taps ``(b, a, b)`` along the other, normalised
#: to sum 1 so that taps ``(0, 1, 0)`` would be `"centred"` itself. Sobel is GIMP's and many
#: bakers' normal-map filter; Scharr's taps are rotation-optimised; Prewitt's are a box. They need
#: 3 samples per axis, as the centred difference and the duplicate ghost ``h[2]`` do.
SMOOTHING = {
    "sobel": (0.25, 0.5, 0.25),
    "scharr": (3 / 16, 10 / 16, 3 / 16),
    "prewitt": (1 / 3, 1 / 3, 1 / 3),
}


def smoothing_vanishes_at_nyquist(scheme: str) -> bool:
    """Whether the smoothing of `scheme` vanishes at the Nyquist frequency, ``a = 2b`` for taps
    ``(b, a, b)``: its symbol ``a + 2b cos ω`` has a double zero at ``π``, where the centred
    difference vanishes too, so the gradient's symbol near ``(π, π)`` is of third order and a map's
    rounding there comes back amplified. Sobel's; Prewitt's smoothing vanishes at ``2π/3`` only to
    first order, Scharr's nowhere."""
    if scheme not in SMOOTHING:
        return False
    b, a, _ = SMOOTHING[scheme]
    return abs(a - 2 * b) <= 1e-12


#: Schemes whose raw x difference is the centred one (Eq 5), smoothed or not: ``σ = 1/(2Δ)``.
#: The others (one-sided, spectral) take a derivative per sample: ``σ = 1/Δ``. The spectral
#: derivative ``iω`` needs 3 samples like the centred one: on 2 its only frequencies, 0 and the
#: Nyquist frequency, both have derivative 0.
CENTRED_FAMILY = ("centred", "sobel", "scharr", "prewitt")

#: Schemes whose gradient is the weighted incidence matrix of a graph (`_stencil`): the seed's.
GRAPH_SCHEMES = ("one-sided", "centred")


def difference_scheme(scheme: str) -> str:
    """The 1-D difference table (`_stencil`) a scheme applies along its own axis: `"centred"`
    for the smoothed operators, the scheme itself for the seed's two (none for `"spectral"`)."""
    return "centred" if scheme in SMOOTHING else scheme


#: Boundaries whose rules also hold on a single sample, so that a strip one pixel across can be
#: reconstructed along its length: wrap-around differences across it vanish (Eq 8, 11) and free
#: ones do not exist. The other rules extrapolate from neighbours (Eq 7, 9, 10) a strip lacks.
STRIP_BOUNDARIES = ("wrap", "free")


def fits_axis(scheme: str, boundary: str, n: int) -> bool:
    """Whether the rule of `scheme` and `boundary` is defined on an axis of `n` samples."""
    # A smoothed operator's free boundary has no x slope on a strip one row high (its taps read
    # the missing rows above and below), so only wrap-around strips are kept for them.
    strips = ("wrap",) if scheme in SMOOTHING else STRIP_BOUNDARIES
    return n >= MIN_SAMPLES[scheme] or (n == 1 and boundary in strips)


def _pair(value: float | tuple[float, float] | list[float], name: str) -> tuple[float, float]:
    if isinstance(value, (tuple, list)):
        if len(value) != 2:
            raise ValueError(f"{name} must be one number or a pair (x, y); got {value!r}.")
        pair = (float(value[0]), float(value[1]))
    else:
        pair = (float(value), float(value))
    for v in pair:
        if not (math.isfinite(v) and v > 0):
            raise ValueError(
                f"{name} must be finite and positive; got {value!r}. Pass a positive number such as {name}=1.0."
            )
    return pair


@dataclasses.dataclass(frozen=True)
class Discretization:
    """How a normal map was made from a height field (Sections 2.1–2.4).

    Immutable and hashable, so it can be a static argument of `jax.jit`. The same object drives
    the forward model (`normals_from_height`) and every inverse (`reconstruct`), so the two match by
    construction.

    **Arguments:**

    - `scheme`: `"one-sided"` differences ``h[i+1] - h[i]`` (Eq 3–4) or `"centred"` differences
      ``h[i+1] - h[i-1]`` (Eq 5–6). Aliases: `"forward"`, `"centered"`, `"central"`. Or an operator
      other tools use: `"sobel"`, `"scharr"`, `"prewitt"` (the centred difference smoothed across
      by the taps of `SMOOTHING`, the ghost samples of the boundary rule on both axes; a free
      boundary has no equation where the taps read a missing sample), or `"spectral"`: the exact
      Fourier derivative ``iω`` that Frankot–Chellappa assume (``boundary="wrap"`` only; the
      Nyquist frequency of an even axis has derivative 0).
    - `boundary`: how samples outside the grid are defined (Section 2.4):
        - `"wrap"`: wrap-around, Eq 8 (one-sided) and Eq 11 (centred). Alias `"periodic"`.
        - `"extrapolate"`: linear extrapolation ``h[c] = 2 h[c-1] - h[c-2]``, Eq 7 (one-sided) and
          Eq 10 (centred, i.e. one-sided differences at the boundary). Alias `"linear"`.
        - `"duplicate"`: duplicate the neighbouring derivative estimate, Eq 9. For one-sided
          differences this *is* Eq 7, so it is stored as `"extrapolate"`.
        - `"free"`: not in the seed. Only differences whose samples both exist are equations of
          the inverse problem (the natural boundary of variational methods). The forward model fills
          the missing boundary derivative by duplicating its neighbour (Eq 7 / Eq 9), so a map made
          with any non-periodic rule can be inverted with `"free"`.
    - `scale`: the scales ``(σx, σy)`` multiplying the raw differences in Eq 4 and Eq 6, one number
      for both axes or a pair. The seed's brick example uses 4.
    - `spacing`: alternatively the sample spacings ``(Δx, Δy)``; then ``σ = 1/Δ`` for one-sided and
      ``σ = 1/(2Δ)`` for centred differences and the smoothed operators (Section 2.1–2.2); the
      spectral derivative is per sample, ``σ = 1/Δ``. Give `scale` or `spacing`, not both.
      Only `scale` is stored.
    - `left_handed`: if `True`, use ``+σ`` in the first two normal components instead of ``-σ``
      (Section 2.3): the normal map of ``-h`` in a right-handed frame.
    - `y_axis`: `"down"` if the height field's y axis runs down the image rows (row 0 at the top,
      as files are read), `"up"` if it runs up them. The seed's example takes y up the image: its
      tool stored images bottom-up.

    Arrays are indexed ``[row, column]``; the seed's ``h_{i,j}`` has ``i`` = column (x) and ``j`` = row
    (y, counted in the direction of `y_axis`).
    """

    scheme: Scheme = "one-sided"
    boundary: Boundary = "wrap"
    scale: tuple[float, float] = (1.0, 1.0)
    left_handed: bool = False
    y_axis: YAxis = "down"

    def __init__(
        self,
        scheme: str = "one-sided",
        boundary: str = "wrap",
        scale: float | tuple[float, float] | None = None,
        *,
        spacing: float | tuple[float, float] | None = None,
        left_handed: bool = False,
        y_axis: str = "down",
    ):
        # Callers without a type checker pass anything: the checks below are for them.
        if not isinstance(scheme, str) or scheme.lower() not in _SCHEME_ALIASES:  # pyright: ignore[reportUnnecessaryIsInstance]
            raise ValueError(
                f"Unknown scheme {scheme!r}. Use scheme='one-sided' (Eq 3-4) or scheme='centred' (Eq 5-6), "
                "or an operator other tools use: 'sobel', 'scharr', 'prewitt' or 'spectral'."
            )
        scheme = _SCHEME_ALIASES[scheme.lower()]
        if not isinstance(boundary, str) or boundary.lower() not in _BOUNDARY_ALIASES:  # pyright: ignore[reportUnnecessaryIsInstance]
            raise ValueError(
                f"Unknown boundary {boundary!r}. Use boundary='wrap' (Eq 8/11), 'extrapolate' "
                f"(Eq 7/10), 'duplicate' (Eq 9) or 'free'."
            )
        boundary = _BOUNDARY_ALIASES[boundary.lower()]
        if scheme == "spectral" and boundary != "wrap":
            raise ValueError(
                f"scheme='spectral' (the Fourier derivative iω) is defined only with boundary='wrap', "
                f"not {boundary!r}: it assumes a periodic height field. Use boundary='wrap', or a "
                "difference scheme ('centred', 'sobel', ...) for other boundaries."
            )
        if scheme == "one-sided" and boundary == "duplicate":
            boundary = "extrapolate"  # Eq 7 is both rules for one-sided differences.
        if scale is not None and spacing is not None:
            raise ValueError(
                "Give scale or spacing, not both: scale = 1/spacing (one-sided) or 1/(2*spacing) (centred)."
            )
        if spacing is not None:
            dx, dy = _pair(spacing, "spacing")
            factor = 2.0 if scheme in CENTRED_FAMILY else 1.0
            scale_pair = (1.0 / (factor * dx), 1.0 / (factor * dy))
        else:
            scale_pair = _pair(1.0 if scale is None else scale, "scale")
        if not isinstance(left_handed, bool):  # pyright: ignore[reportUnnecessaryIsInstance]
            raise ValueError(f"left_handed must be True or False; got {left_handed!r}.")
        if y_axis not in _Y_AXES:
            raise ValueError(
                f"Unknown y_axis {y_axis!r}. Use y_axis='down' (y grows with the row index) or "
                f"y_axis='up' (y grows up the image, as in the seed's example)."
            )
        object.__setattr__(self, "scheme", scheme)
        object.__setattr__(self, "boundary", boundary)
        object.__setattr__(self, "scale", scale_pair)
        object.__setattr__(self, "left_handed", left_handed)
        object.__setattr__(self, "y_axis", y_axis)

    @property
    def spacing(self) -> tuple[float, float]:
        """The sample spacings ``(Δx, Δy)`` implied by `scale` (Section 2.1–2.2)."""
        factor = 2.0 if self.scheme in CENTRED_FAMILY else 1.0
        return (1.0 / (factor * self.scale[0]), 1.0 / (factor * self.scale[1]))

    @property
    def normal_sign(self) -> float:
        """The sign of ``σ`` in the first two normal components: -1 (Eq 4, 6) or +1 (Section 2.3)."""
        return 1.0 if self.left_handed else -1.0

    @property
    def y_up(self) -> bool:
        """Whether y grows up the image (``y_axis="up"``): row 0 is then the largest y, and the y
        differences run against the row index."""
        return self.y_axis == "up"

    @property
    def periodic(self) -> bool:
        return self.boundary == "wrap"

    def replace(
        self,
        *,
        scheme: str | None = None,
        boundary: str | None = None,
        scale: float | tuple[float, float] | None = None,
        left_handed: bool | None = None,
        y_axis: str | None = None,
    ) -> Discretization:
        """A copy with the fields given changed, validated like a new one."""
        return Discretization(
            self.scheme if scheme is None else scheme,
            self.boundary if boundary is None else boundary,
            self.scale if scale is None else scale,
            left_handed=self.left_handed if left_handed is None else left_handed,
            y_axis=self.y_axis if y_axis is None else y_axis,
        )

    def check_shape(self, shape: tuple[int, ...]) -> tuple[int, int]:
        """Raise `ValueError` unless a height field of `shape` ``(H, W)`` fits this rule."""
        if len(shape) != 2:
            raise ValueError(f"A height field must be 2-D (H, W); got shape {tuple(shape)}.")
        need = MIN_SAMPLES[self.scheme]
        height, width = (int(s) for s in shape)
        for name, n in (("width", width), ("height", height)):
            if fits_axis(self.scheme, self.boundary, n):
                continue
            if n == 1:
                raise ValueError(
                    f"Image too small for boundary={self.boundary!r}: its {name} is 1 sample, and "
                    "that rule extrapolates from neighbours a strip does not have. Use "
                    "boundary='free' (no differences across the strip) or a larger image."
                )
            raise ValueError(
                f"Image too small for {self.scheme} differences: {name} is {n} but the rule "
                f"needs at least {need} samples along each axis (or exactly 1 with boundary='free' "
                "or 'wrap'). Use a larger image" + (" or scheme='one-sided'." if self.scheme == "centred" else ".")
            )
        if max(height, width) == 1:
            raise ValueError(
                "A single sample has no differences to reconstruct a height from; "
                f"use an image of at least {MIN_SAMPLES['one-sided']} samples along "
                "one axis."
            )
        return height, width


def seed_example() -> Discretization:
    """The discretization of the seed's brick example (Section 2.5).

    Centred differences (Eq 6), wrap-around (Eq 11), ``σx = σy = 4``, left-handed (Section 2.3) and
    y up the image.
    """
    return Discretization("centred", "wrap", 4.0, left_handed=True, y_axis="up")
