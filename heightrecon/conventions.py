"""Which stored channel holds which axis, with which sign, and how to tell from the data.

The canonical frame is OpenGL's: x to the right, y up the image, z out of the surface,
right-handed. A `Convention` says which canonical axis each stored channel holds and with which
sign. A sign pair ``(sx, sy)`` needs no change to the data: it is exactly a `Discretization`
setting, ``left_handed = (sx == -1)`` and ``y_axis = "up" if sx * sy == 1 else "down"``, so that

- ``opengl`` (x+ y+) is right-handed with y up the image,
- ``directx`` (x+ y-) is right-handed with y down the image,
- ``seed`` (x- y-) is left-handed with y up the image (the author's brick example, Section 2.5).

Only the channel order (and a sign on z) is applied to the decoded normals.

What the data can tell (`detect_convention`): swapping x and y, or flipping one of their signs,
makes the slopes non-integrable, so the channel order and the relative sign ``sx·sy`` are
detectable. Flipping both signs gives the exact normal map of ``-h``, so whether bright means high
or deep is a convention or a prior, never a residual.
"""

from __future__ import annotations

import dataclasses
import itertools
import re

import numpy as np

from ._discretization import GRAPH_SCHEMES, Discretization
from ._stencil import stencil_1d

_AXES = "xyz"
_SPEC = re.compile(r"^([xyz])([+-])([xyz])([+-])([xyz])([+-])$")


@dataclasses.dataclass(frozen=True)
class Convention:
    """The frame a normal map is stored in, relative to OpenGL's (x right, y up, z out).

    - `axes`: the canonical axis (0 = x, 1 = y, 2 = z) that each stored channel holds.
    - `signs`: the sign (+1 or -1) with which each stored channel holds it.

    The spec string lists the stored channels in order: ``"x+y-z+"`` is DirectX (red +x, green -y,
    blue +z), ``"y-x+z+"`` stores -y in red and +x in green. Use `as_convention` to make one from a
    preset name or a spec.
    """

    axes: tuple[int, ...] = (0, 1, 2)  # three entries, checked in __post_init__
    signs: tuple[int, ...] = (1, 1, 1)

    def __post_init__(self):
        axes = tuple(int(a) for a in self.axes)
        signs = tuple(int(s) for s in self.signs)
        if sorted(axes) != [0, 1, 2]:
            raise ValueError(f"axes must be a permutation of (0, 1, 2); got {self.axes!r}.")
        if any(s not in (-1, 1) for s in signs) or len(signs) != 3:
            raise ValueError(f"signs must be three values of +1 or -1; got {self.signs!r}.")
        object.__setattr__(self, "axes", axes)
        object.__setattr__(self, "signs", signs)

    @property
    def spec(self) -> str:
        """The spec string, e.g. ``"x+y-z+"``."""
        return "".join(_AXES[a] + ("+" if s > 0 else "-") for a, s in zip(self.axes, self.signs, strict=True))

    @property
    def name(self) -> str:
        """The preset name if this is a preset, else the spec string."""
        for name, preset in PRESETS.items():
            if preset == self:
                return name
        return self.spec

    def sign(self, axis: int) -> int:
        """The sign with which canonical `axis` (0, 1, 2) is stored."""
        return self.signs[self.axes.index(axis)]

    @property
    def sign_pair(self) -> tuple[int, int]:
        """``(sx, sy)``: the signs of x and y, which `discretization` turns into handedness and y axis."""
        return self.sign(0), self.sign(1)

    def flipped(self) -> Convention:
        """The same channel order with both x and y signs flipped: the map of ``-h``."""
        signs = tuple(-s if a < 2 else s for a, s in zip(self.axes, self.signs, strict=True))
        return Convention(self.axes, signs)

    def discretization(
        self, scheme: str = "centred", boundary: str = "wrap", scale=None, *, spacing=None
    ) -> Discretization:
        """The `Discretization` of a map in this convention made by `scheme`, `boundary`, `scale`.

        ``left_handed = (sx == -1)``, ``y_axis = "up" if sx * sy == 1 else "down"``; the x/y signs
        are applied through it, not to the data.
        """
        sx, sy = self.sign_pair
        return Discretization(
            scheme, boundary, scale, spacing=spacing, left_handed=sx == -1, y_axis="up" if sx * sy == 1 else "down"
        )

    @classmethod
    def from_discretization(cls, disc: Discretization, axes=(0, 1, 2)) -> Convention:
        """The convention whose `discretization` has `disc`'s handedness and y axis."""
        sx = -1 if disc.left_handed else 1
        sy = sx if disc.y_up else -sx
        by_axis = (sx, sy, 1)
        return cls(tuple(axes), tuple(by_axis[a] for a in axes))

    def channels_to_axes(self, stored: np.ndarray) -> np.ndarray:
        """Reorder stored channels ``(..., 3)`` to x, y, z (z sign applied; x/y signs left to
        `discretization`)."""
        stored = np.asarray(stored)
        out = np.empty_like(stored, dtype=np.result_type(stored.dtype, np.float32))
        for channel, axis in enumerate(self.axes):
            out[..., axis] = stored[..., channel] * (self.signs[channel] if axis == 2 else 1)
        return out

    def axes_to_channels(self, normals: np.ndarray) -> np.ndarray:
        """The inverse of `channels_to_axes`: x, y, z ``(..., 3)`` to stored channel order."""
        normals = np.asarray(normals)
        out = np.empty_like(normals, dtype=np.result_type(normals.dtype, np.float32))
        for channel, axis in enumerate(self.axes):
            out[..., channel] = normals[..., axis] * (self.signs[channel] if axis == 2 else 1)
        return out

    def __str__(self) -> str:
        name = self.name
        return name if name == self.spec else f"{name} ({self.spec})"


def _parse(spec: str) -> Convention:
    match = _SPEC.match(spec.replace(" ", "").replace(",", "").lower())
    if not match:
        raise ValueError(
            f"Unknown convention {spec!r}. Use a preset ({', '.join(sorted(PRESETS))}) or a spec "
            "naming the axis and sign each stored channel holds, such as 'x+y-z+' or 'y-x+z+'."
        )
    parts = match.groups()
    axes = tuple(_AXES.index(a) for a in parts[0::2])
    if sorted(axes) != [0, 1, 2]:
        raise ValueError(f"Convention {spec!r} must name each of x, y and z once.")
    return Convention(axes, tuple(1 if s == "+" else -1 for s in parts[1::2]))


#: The named conventions. OpenGL, glTF, Blender, Unity, Godot: green is +y (up the image); DirectX,
#: Unreal, 3ds Max: green is -y; the seed's brick example: left-handed with y up (Section 2.3, 2.5);
#: OpenCV's camera frame (x right, y down, z forward, normals towards the camera), as photometric
#: stereo and networks give camera-space normals: green is -y and blue -z.
PRESETS: dict[str, Convention] = {
    "opengl": Convention((0, 1, 2), (1, 1, 1)),
    "directx": Convention((0, 1, 2), (1, -1, 1)),
    "seed": Convention((0, 1, 2), (-1, -1, 1)),
    "opencv": Convention((0, 1, 2), (1, -1, -1)),
}

#: Other names for the presets.
ALIASES = {
    "gl": "opengl",
    "gltf": "opengl",
    "blender": "opengl",
    "unity": "opengl",
    "godot": "opengl",
    "dx": "directx",
    "unreal": "directx",
    "eberly": "seed",
    "camera": "opencv",
}


def as_convention(value) -> Convention:
    """A `Convention` from itself, a preset name (see `PRESETS`, `ALIASES`) or a spec string."""
    if isinstance(value, Convention):
        return value
    if not isinstance(value, str):
        raise ValueError(f"A convention is a name or spec string such as 'opengl' or 'x+y-z+'; got {value!r}.")
    key = value.strip().lower()
    key = ALIASES.get(key, key)
    return PRESETS[key] if key in PRESETS else _parse(value)


# --------------------------------------------------------------------------------------------
# Integrability


def _diff(values: np.ndarray, st, axis: int, flip: bool) -> np.ndarray:
    """Raw differences by the 1-D table `st` along `axis` (rows without an equation are zero).

    With `flip` the table runs against the array's index (y up the image)."""
    v = np.flip(values, axis) if flip else values
    shape = [1] * v.ndim
    shape[axis] = st.n
    coef = np.where(st.valid, st.coef, 0.0).reshape(shape)
    d = coef * (np.take(v, st.plus, axis=axis) - np.take(v, st.minus, axis=axis))
    return np.flip(d, axis) if flip else d


def _reads_usable(ok: np.ndarray, st, axis: int, flip: bool) -> np.ndarray:
    """Where the difference along `axis` exists and both samples it reads are usable."""
    v = np.flip(ok, axis) if flip else ok
    shape = [1] * v.ndim
    shape[axis] = st.n
    both = np.take(v, st.plus, axis=axis) & np.take(v, st.minus, axis=axis) & st.valid.reshape(shape)
    return np.flip(both, axis) if flip else both


def curl_ratio(normals: np.ndarray, disc: Discretization, valid: np.ndarray | None = None) -> float:
    """The normalized discrete curl of the slopes that `normals` encode under `disc`.

    The x and y differences act on different axes, so they commute for every scheme and boundary
    rule: for slopes ``p = σx Dx h``, ``q = σy Dy h`` of any height field,
    ``σy Dy p - σx Dx q = 0`` exactly. This returns
    ``‖σy Dy p - σx Dx q‖ / (‖σy Dy p‖ + ‖σx Dx q‖)`` over the pixels whose differences read only
    usable pixels: 0 for an exact map, small for a quantized one, of order 1 for a map read in the
    wrong channel order or with one sign wrong. `nan` if the map is flat.
    """
    n = np.asarray(normals, np.float64)
    if n.ndim != 3 or n.shape[2] != 3:
        raise ValueError(f"normals must have shape (H, W, 3); got {n.shape}.")
    height, width = disc.check_shape(n.shape[:2])
    # The operators other tools use are measured with the centred difference they smooth (the
    # spectral derivative with the centred one under wrap-around): small on their smooth maps.
    scheme = disc.scheme if disc.scheme in GRAPH_SCHEMES else "centred"
    st_x = stencil_1d(scheme, disc.boundary, width)
    st_y = stencil_1d(scheme, disc.boundary, height)
    ok = np.all(np.isfinite(n), axis=-1) & (np.nan_to_num(n[..., 2]) > 1e-6)
    if valid is not None:
        ok &= np.asarray(valid, bool)
    s = disc.normal_sign
    z = np.where(ok, n[..., 2], 1.0)
    p = np.where(ok, s * n[..., 0] / z, 0.0)
    q = np.where(ok, s * n[..., 1] / z, 0.0)
    up = disc.y_up
    # Dy(p) at (r, c) reads p down column c; Dx(q) reads q along row r.
    good = _reads_usable(ok, st_y, 0, up) & _reads_usable(ok, st_x, 1, False)
    sx, sy = disc.scale
    a = (sy * _diff(p, st_y, 0, up))[good]
    b = (sx * _diff(q, st_x, 1, False))[good]
    denominator = np.linalg.norm(a) + np.linalg.norm(b)
    if denominator == 0:
        return float("nan")
    return float(np.linalg.norm(a - b) / denominator)


@dataclasses.dataclass(frozen=True, eq=False)
class Detection:
    """What `detect_convention` found.

    - `convention`: the choice: the most integrable channel order and relative sign, with the x
      sign of the prior.
    - `alternative`: the same with both x and y signs flipped: equally integrable, since it is the
      map of ``-h``; the data cannot choose between the two.
    - `curl`: the normalized curl (`curl_ratio`) of the choice.
    - `confidence`: ``1 - best / second best`` curl ratio, in ``[0, 1]``: near 1 when every other
      reading is far less integrable, 0 when the map cannot tell (flat, or a function of x or y
      only).
    - `candidates`: every reading tried and its curl ratio, best first.
    """

    convention: Convention
    alternative: Convention
    curl: float
    confidence: float
    candidates: tuple[tuple[Convention, float], ...]

    def describe(self) -> str:
        """One line for people."""
        if not np.isfinite(self.curl):
            return f"{self.convention} (flat map: nothing to detect; confidence 0)"
        runner_up, second = self.candidates[1] if len(self.candidates) > 1 else ("none", float("nan"))
        return (
            f"{self.convention}, confidence {self.confidence:.2f} (curl ratio {self.curl:.2g} "
            f"vs {second:.2g} for {runner_up}); equally the {self.alternative} map "
            f"of the negated height"
        )


def stored_z(normals: np.ndarray, valid: np.ndarray | None = None) -> tuple[int, int]:
    """The stored channel that holds z in `normals` ``(..., 3)``, the one of largest mean
    magnitude over the `valid` pixels (all where `None`), and the sign of its mean."""
    if valid is not None and not valid.any():
        return 2, 1
    means = [float(np.mean(normals[..., c] if valid is None else normals[..., c][valid])) for c in range(3)]
    channel = int(np.argmax(np.abs(means)))
    return channel, 1 if means[channel] >= 0 else -1


def candidate_readings(normals: np.ndarray, valid: np.ndarray, x_sign: int = 1) -> list[Convention]:
    """The readings of stored `normals` ``(H, W, 3)`` that the data can tell apart: z in the
    channel of largest mean magnitude over the `valid` pixels (its sign kept), the other two in
    both orders with both relative signs, x's sign set by the prior `x_sign`."""
    z_channel, z_sign = stored_z(normals, valid)
    others = [c for c in range(3) if c != z_channel]
    readings = []
    for (cx, cy), relative in itertools.product(itertools.permutations(others), (1, -1)):
        axes, signs = [0, 0, 0], [0, 0, 0]
        for channel, axis, sign in ((cx, 0, x_sign), (cy, 1, x_sign * relative), (z_channel, 2, z_sign)):
            axes[channel], signs[channel] = axis, sign
        readings.append(Convention(tuple(axes), tuple(signs)))
    return readings


def detect_convention(
    normals, *, scheme: str = "centred", boundary: str = "wrap", scale=None, valid=None, x_sign: int = 1
) -> Detection:
    """Pick the convention whose slopes are most integrable (smallest `curl_ratio`).

    `normals` ``(H, W, 3)`` are in stored channel order (as `heightrecon.io.read_normal_map`
    returns them). The z channel is the one with the largest mean magnitude (its sign is kept);
    the two others are tried in both orders with both relative signs ``sx·sy``, using `scheme`,
    `boundary` and `scale` (the curl vanishes exactly only for the rule that made the map; for
    another rule it is small on smooth maps). Both signs flipped cannot be detected (the map of
    ``-h``), so the prior `x_sign` sets the sign of x: +1 (red is +x to the right, as in OpenGL and
    DirectX) or -1 (as in the seed's left-handed example).
    """
    if x_sign not in (1, -1):
        raise ValueError(f"x_sign must be +1 or -1; got {x_sign!r}.")
    n = np.asarray(normals, np.float64)
    if n.ndim != 3 or n.shape[2] != 3:
        raise ValueError(f"normals must have shape (H, W, 3); got {n.shape}.")
    ok = np.all(np.isfinite(n), axis=-1) if valid is None else np.asarray(valid, bool)
    results = []
    for conv in candidate_readings(n, ok, x_sign):
        disc = conv.discretization(scheme, boundary, scale)
        arranged = conv.channels_to_axes(n)
        results.append((conv, curl_ratio(arranged, disc, ok)))
    # Prefer, on ties, the usual order: the given channel order and the opengl/directx presets.
    results.sort(key=lambda item: np.inf if not np.isfinite(item[1]) else item[1])
    best, ratio = results[0]
    second = results[1][1]
    if np.isfinite(ratio) and np.isfinite(second) and second > 0:
        confidence = max(0.0, 1.0 - ratio / second)
    else:
        confidence = 0.0
    return Detection(best, best.flipped(), ratio, confidence, tuple(results))
