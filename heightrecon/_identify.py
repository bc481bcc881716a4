"""How was this map made? The convention, scheme, boundary rule and rounding that explain it best.

Each candidate reading of a map is scored by the least-squares residual of its slopes under the
candidate's operator, split into the two parts that tell the settings apart:

- **the interior** (scheme): the discrete curl ``σy Ay Sx p - σx Ax Sy q`` (each axis's difference
  ``A`` and smoothing ``S``; identity for the seed's schemes) vanishes for every height field in the
  interior, where the boundary rule does not enter. Whitened by its exact response to white noise
  on the window and read where the slopes stand above the storage noise (`heightrecon._interior`),
  it is the slopes' noise variance under the operator that made them, whatever that operator, and
  more under another: the smooth misfit of a wrong operator comes on top of the noise.
- **the boundary** (rule): the same curl at the first and last two rows and columns, the
  differences across the edge taken with each rule's ghost samples (Eq 7–11): for the rule that
  made the map it vanishes there too, for another it reads samples the rule did not (the far side
  of the map under wrap-around, the missing neighbour elsewhere). It reads only the edges. A free
  or duplicating maker leaves each edge derivative equal to its neighbour; Sobel's Eq 10, which no
  edge test tells, is told by exclusion.
- **the rounding** (codes only): with the decoder that matches the encoder, ``|n| - 1`` is centred
  on 0; with the other one each component is off by half a code, and so is the length.

The four readings of the channels (x and y swapped, relative sign; `conventions`) are tried with the
centred operator; the schemes and rules for the best one. The scale ``σ`` cannot be told from the
normals (a height ``h / σ`` makes the same map under ``σ``): it is never identified.

What the data cannot tell: a free boundary's forward model duplicates the neighbouring derivative,
so its maps are those of Eq 9 (centred) or Eq 7 (one-sided); both are reported as ``"free"``, the
rule that reads either exactly. Smooth 8-bit maps differ between smoothed operators by less than a
code: the confidence says so, and the notes name the setting to pass. The spectral derivative exists only
under wrap-around: where the interior cannot tell it from the best local operator and that
operator's edges say the map does not wrap, the local operator is the answer.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Sequence
from typing import TYPE_CHECKING, cast, get_args

import numpy as np

from ._discretization import GRAPH_SCHEMES, SMOOTHING, Boundary, Discretization, Rounding, Scheme
from ._interior import (
    MARGIN,
    Family,
    difference as _difference,
    family as _family,
    local_curl,
    signal_band,
    smoothing as _smoothing,
    whitened_residual,
    window,
)
from ._stencil import smoothing_1d, spectral_derivative, spectral_symbol, stencil_1d
from .conventions import Convention, candidate_readings, stored_z

if TYPE_CHECKING:  # jaxtyping imports JAX, which reading a file's header must not start
    from ._arrays import MaskLike, NormalsLike

#: The schemes `identify` tells apart (every `Scheme`).
SCHEMES: tuple[Scheme, ...] = ("one-sided", "centred", "sobel", "scharr", "prewitt", "spectral")
#: The boundary rules a map can be told to follow: wrap-around, Eq 10's linear extrapolation of
#: centred differences, and the duplicated derivative (Eq 7, Eq 9 or a free boundary's forward
#: model), read exactly by ``"free"``.
BOUNDARIES: tuple[Boundary, ...] = ("wrap", "extrapolate", "free")
#: The largest interior window the scheme test reads (a statistic needs no more).
WINDOW = 512


def _window(n: int, most: int = WINDOW) -> np.ndarray:
    """The samples of an axis of `n` that the interior test reads (`heightrecon._interior.window`)."""
    return window(n, most)


#: Below this confidence a setting is reported as not told by the data.
CONFIDENT = 0.5
#: A best candidate whose residual is above this share of the slopes' energy explains nothing.
UNEXPLAINED = 0.3


@dataclasses.dataclass(frozen=True)
class Candidate:
    """One reading of a map and its least-squares residual: the mean square of the interior part
    (the whitened curl) plus that of the boundary part (the 1-D consistency conditions)."""

    convention: Convention
    scheme: Scheme
    boundary: Boundary
    interior: float
    boundary_residual: float

    @property
    def residual(self) -> float:
        return self.interior + self.boundary_residual


@dataclasses.dataclass(frozen=True, eq=False)
class Identification:
    """What `identify` found: how a map was most probably made.

    - `convention`, `scheme`, `boundary`: the best candidate; `rounding` the decoder whose lengths
      are centred on 1 (`None` for a map of float normals).
    - `confidence`: per setting, in ``[0, 1]``: ``1 - best / second best`` of its residual; 0 when
      the data cannot tell (flat, one-dimensional or tiny maps, smooth maps of similar operators).
    - `candidates`: every reading scored, best first; `roundings` each decoder's mean ``|n| - 1``.
    - `explained`: whether the best candidate explains the map at all (its residual below
      `UNEXPLAINED` of the slopes' energy): a photo, noise or a height image does not.
    - `notes`: what could not be told and which setting to pass instead.
    """

    convention: Convention
    scheme: Scheme
    boundary: Boundary
    rounding: Rounding | None
    confidence: dict[str, float]
    candidates: tuple[Candidate, ...]
    roundings: tuple[tuple[Rounding, float], ...]
    explained: bool
    relative_residual: float
    notes: tuple[str, ...]

    @property
    def overall(self) -> float:
        """The smallest confidence of the settings identified."""
        return min(self.confidence.values())

    def confident(self, setting: str) -> bool:
        return self.confidence[setting] >= CONFIDENT

    def discretization(self, scale=None) -> Discretization:
        """The `Discretization` of the identified settings with `scale` (never identified)."""
        return self.convention.discretization(self.scheme, self.boundary, scale)

    def describe(self) -> str:
        """One line for people, the form ``heightrecon info`` prints after ``identified:``."""
        c = self.confidence
        parts = [
            f"convention {self.convention} ({c['convention']:.2f}; equally the {self.convention.flipped()} map of the "
            "negated height)",
            f"scheme {self.scheme} ({c['scheme']:.2f})",
            f"boundary {self.boundary} ({c['boundary']:.2f})",
        ]
        if self.rounding is not None:
            told = f" ({c['rounding']:.2f})" if "rounding" in c else " (given or recorded)"
            parts.append(f"rounding {self.rounding}{told}")
        line = ", ".join(parts) + f"; confidence {self.overall:.2f}"
        if not self.explained:
            line += f"; no candidate explains this map (residual {self.relative_residual:.0%} of the slopes)"
        return line


# --------------------------------------------------------------------------------------------
# Rounding


def _lengths_bias(codes: np.ndarray, bits: int, rounding: Rounding, valid: np.ndarray) -> float:
    n = _decoded(codes, bits, rounding)
    length = np.sqrt(np.sum(n * n, axis=-1))
    return float(np.mean(length[valid] - 1.0))


def identify_rounding(
    codes: np.ndarray, bits: int, valid: np.ndarray | None = None
) -> tuple[Rounding, float, tuple[tuple[Rounding, float], ...]]:
    """The rounding rule whose decoder centres ``|n| - 1`` on 0 for `codes` ``(..., 3)``, its
    confidence (``1 - |best| / |other|``), and each rule's mean ``|n| - 1``."""
    ok = np.ones(codes.shape[:-1], bool) if valid is None else valid
    rules: tuple[Rounding, ...] = get_args(Rounding)
    scores: tuple[tuple[Rounding, float], ...] = tuple((r, _lengths_bias(codes, bits, r, ok)) for r in rules)
    ranked = sorted(scores, key=lambda item: abs(item[1]))
    best: Rounding = ranked[0][0]
    b, s = ranked[0][1], ranked[1][1]
    confidence = 0.0 if abs(s) == 0 else 1.0 - abs(b) / abs(s)
    return best, confidence, scores


# --------------------------------------------------------------------------------------------
# Boundary: the curl at the edges, with each rule's ghost samples


def _rules(scheme: str) -> tuple[Boundary, ...]:
    """The reading rules a map of `scheme` can be told apart by: a free boundary's forward model
    duplicates the neighbouring derivative (Eq 7 / Eq 9), so a one-sided map has two."""
    return ("wrap", "free") if scheme == "one-sided" else BOUNDARIES


#: Samples the edge tests read at each end of an axis.
_EDGE = 8


def _edge_samples(n: int) -> tuple[int, ...]:
    """The samples the edge tests read: the first and last `_EDGE` (all of a short axis)."""
    if n <= 2 * _EDGE:
        return tuple(range(n))
    return (*range(_EDGE), *range(n - _EDGE, n))


#: An edge test: weights ``a``, ``b`` over samples of the x axis such that ``aᵀ Cx = bᵀ Sx``.
EdgeTest = tuple[dict[int, float], dict[int, float]]


def _filled(matrix: np.ndarray, valid: np.ndarray, fill: np.ndarray) -> np.ndarray:
    """`matrix` with the rows that have no equation copied as the forward model copies them."""
    return matrix[np.where(valid, np.arange(len(valid)), fill)]


def _forward_matrices(scheme: str, rule: str, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The maker's 1-D difference ``C`` and smoothing ``S`` (identity for the seed's schemes) on `n`
    samples, with the ghosts of `rule` and the forward model's filled rows."""
    family = _family(scheme)
    table = stencil_1d(family, "extrapolate" if family == "one-sided" and rule == "duplicate" else rule, n)
    difference = _filled(table.matrix(), table.valid, table.fill)
    if scheme not in SMOOTHING:
        return difference, np.eye(n)
    smoothing = smoothing_1d(scheme, rule, n)
    return difference, _filled(smoothing.matrix(), smoothing.valid, smoothing.fill)


def _sparse(vector: np.ndarray, samples) -> dict[int, float]:
    return {int(k): float(w) for k, w in zip(samples, vector, strict=True) if abs(w) > 1e-12}


def _null(system: np.ndarray) -> np.ndarray:
    """An orthonormal basis (columns) of the row vectors ``v`` with ``v @ system = 0``."""
    u, values, _ = np.linalg.svd(system)
    return u[:, int(np.sum(values > 1e-10 * max(values[0], 1.0))) :]


def _without(space: np.ndarray, other: np.ndarray) -> np.ndarray:
    """An orthonormal basis of the part of `space` (orthonormal columns) orthogonal to the
    projection of `other` (columns) onto it: what `space` holds beyond `other`."""
    if other.size == 0 or space.size == 0:
        return space
    u, values, _ = np.linalg.svd(space.T @ other)
    return space @ u[:, int(np.sum(values > 1e-8)) :]


def _edge_curls(scheme: str, rule: str, n: int) -> tuple[EdgeTest, ...]:
    """The curls at the first two and last two samples of an axis of `n`: ``a = S[e]``,
    ``b = C[e]``. The rows near an end read samples near the ends only, so on a long axis they
    come from an axis of `_EDGE_AXIS` samples, its second half moved to the far end."""
    short = n if n <= _EDGE_AXIS else _EDGE_AXIS
    difference, smoothing = _forward_matrices(scheme, rule, short)
    samples = np.arange(short)
    samples[short // 2 :] += n - short

    def sparse(row: np.ndarray) -> dict[int, float]:
        return _sparse(row, samples)

    return tuple((sparse(smoothing[e]), sparse(difference[e])) for e in (0, 1, short - 2, short - 1))


#: Samples of the axis on which `_edge_curls` of a longer one are found.
_EDGE_AXIS = 32


@functools.lru_cache(maxsize=256)
def _edge_tests(scheme: str, rule: str, n: int) -> tuple[EdgeTest, ...]:
    """Weights ``(a, b)`` near the ends of an axis of `n` samples with ``aᵀ C = bᵀ S`` for the
    maker's `rule` (`_forward_matrices`), so that ``aᵀ (σy Cy p) - bᵀ (σx Sy q)`` vanishes for the
    slopes ``p = σx C Sy h``, ``q = σy S Cy h`` of any height (Cy, Sy interior along y, where they
    commute), and tells the rule from the others.

    For the seed's schemes (``S = I``) and under wrap-around (``S`` and ``C`` circulant, so they
    commute) these are the curls at the first two and last two samples, ``a = S[e]``,
    ``b = C[e]``. A smoothed operator's other rules do not commute with their difference at the
    ends: there the weights are the solutions of ``aᵀ C = bᵀ S`` on the first and on the last
    samples (`_EDGE`, fewer on a short axis) that neither the interior curls nor the solutions
    of every rule at once span, found on an axis short enough to be cheap and long enough that the ends do
    not see each other; none, if no such test exists (Sobel's Eq 10, whose taps vanish at the
    Nyquist frequency: `_rule_residual` tells it by exclusion). A free boundary is told by
    `_duplicate_residual` instead."""
    edge_curls = _edge_curls(scheme, rule, n)
    if scheme not in SMOOTHING or rule == "wrap" or n < 8:
        return edge_curls
    short = min(n, 2 * _EDGE + 4)
    size = min(_EDGE, (short - 2) // 2)
    difference, smoothing = _forward_matrices(scheme, rule, short)
    others = [_forward_matrices(scheme, other, short) for other in ("wrap", "extrapolate", "duplicate")]
    tests: list[EdgeTest] = []
    for end in (np.arange(size), np.arange(short - size, short)):
        own = np.concatenate([difference[end], -smoothing[end]])  # (a, b) @ own = 0
        solutions = _null(own)
        inner = [i for i in end if 2 <= i <= short - 3 and {i - 1, i, i + 1} <= set(end.tolist())]
        shared = [np.concatenate([smoothing[i, end], difference[i, end]]) for i in inner]
        every = [own] + [
            np.concatenate([c[end], -s[end]])
            for c, s in others
            if not (np.array_equal(c, difference) and np.array_equal(s, smoothing))
        ]
        shared.extend(_null(np.concatenate(every, axis=1)).T)  # what holds under every rule
        solutions = _without(solutions, np.array(shared).T if shared else np.zeros((2 * size, 0)))
        at = end + (n - short if end[0] > 0 else 0)
        for vector in solutions.T:
            tests.append((_sparse(vector[:size], at), _sparse(vector[size:], at)))
    return tuple(tests)


@dataclasses.dataclass(frozen=True, eq=False)
class _Edges:
    """The slopes (y frame) at the columns `_edge_samples` (``(H, k)``) and the rows (``(W, k)``,
    transposed) of a map: all that the boundary test reads."""

    p_cols: np.ndarray
    q_cols: np.ndarray
    p_rows: np.ndarray
    q_rows: np.ndarray


def _edge_curl(u: np.ndarray, v: np.ndarray, n: int, scheme: str, rule: str, su: float, sv: float) -> np.ndarray:
    """The edge tests ``sv aᵀ Cy u - su bᵀ Sy v`` (`_edge_tests`) of an axis of `n` columns, for
    `u`, `v` at the columns `_edge_samples`, rows 1..H-2."""
    column = {k: i for i, k in enumerate(_edge_samples(n))}
    dy_u = _difference(u, 0, scheme)
    sy_v = _smoothing(v, 0, scheme)
    out = [
        sv * sum(w * dy_u[:, column[k]] for k, w in a.items()) - su * sum(w * sy_v[:, column[k]] for k, w in b.items())
        for a, b in _edge_tests(scheme, rule, n)
    ]
    return np.stack(out, axis=1) if out else np.zeros((u.shape[0] - 2, 0))


def _edge_residual(edges: _Edges, scheme: str, rule: str, scale) -> float:
    """Mean square of the edge tests at the four edges of the map; `nan` on axes under 6 samples."""
    sx, sy = scale
    height, width = edges.p_cols.shape[0], edges.p_rows.shape[0]
    parts = [
        _edge_curl(u, v, n, scheme, rule, su, sv).ravel()
        for u, v, n, su, sv in (
            (edges.p_cols, edges.q_cols, width, sx, sy),
            (edges.q_rows, edges.p_rows, height, sy, sx),
        )
        if n >= 6 and u.shape[0] >= 3
    ]
    values = np.concatenate(parts) if parts else np.zeros(0)
    return float(np.mean(values**2)) if values.size else float("nan")


def _duplicate_residual(edges: _Edges, family: Family) -> float:
    """Mean square of the edge derivatives minus their neighbours (the last ones for one-sided
    differences, both ends for centred ones): zero where the maker duplicated them (Eq 7, Eq 9, a
    free boundary's forward model), for every scheme, smoothed or not."""
    pairs = ((-1, -2),) if family == "one-sided" else ((0, 1), (-1, -2))
    parts = [
        (values[:, a] - values[:, b]).ravel()
        for values in (edges.p_cols, edges.q_rows)
        if values.shape[1] >= 4
        for a, b in pairs
    ]
    return float(np.mean(np.concatenate(parts) ** 2)) if parts else float("nan")


def _edge_reference(edges: _Edges, scheme: str, scale) -> float:
    """Mean square of the scheme's own curl a few samples in from each edge, where every rule's
    differences are the interior ones: what an edge test of the right rule shows on this map."""
    sx, sy = scale
    parts = []
    for u, v, su, sv in ((edges.p_cols, edges.q_cols, sx, sy), (edges.q_rows, edges.p_rows, sy, sx)):
        if u.shape[1] < 2 * _EDGE or u.shape[0] < 3:
            continue
        for half in (slice(0, _EDGE), slice(u.shape[1] - _EDGE, None)):
            a = sv * _smoothing(_difference(u[:, half], 0, scheme), 1, scheme)
            b = su * _smoothing(_difference(v[:, half], 1, scheme), 0, scheme)
            parts.append((a - b)[:, 1:-1].ravel())
    return float(np.mean(np.concatenate(parts) ** 2)) if parts else float("nan")


def _rule_residual(edges: _Edges, scheme: str, rule: str, scale) -> float:
    """The edge residual of reading rule `rule` for a map of `scheme`: the edge tests of the
    maker's rule, or for ``"free"`` the duplicated derivatives that every non-periodic maker's
    free or duplicate rule leaves. A rule no edge test tells (Sobel's Eq 10) is told by exclusion:
    it scores twice what the right rule's test shows on this map (`_edge_reference`), so that a
    rule that is tested and passes wins over it, and it wins where the tested rules fail."""
    if rule == "free":
        return _duplicate_residual(edges, _family(scheme))
    if min(edges.p_rows.shape[0], edges.p_cols.shape[0]) < 6:  # too short for an edge test
        return float("nan")
    if not _edge_tests(scheme, rule, edges.p_rows.shape[0]) and scheme in SMOOTHING:
        return 2 * _edge_reference(edges, scheme, scale)
    return _edge_residual(edges, scheme, rule, scale)


# --------------------------------------------------------------------------------------------
# Interior: the whitened curl


@functools.cache
def _spectral_curl_function():
    """`_spectral_curl`, compiled; JAX is imported here so that reading a file's header, which
    identifies the rounding, starts none."""
    import jax

    return jax.jit(_spectral_curl, static_argnames=("convention", "bits", "rounding", "scale"))


def _spectral_curl(raw, valid, *, convention: Convention, bits, rounding, scale):
    """``σy Dy p - σx Dx q`` with the Fourier derivative of the whole (periodic) map, in the y
    frame, from the stored pixels read in `convention`: one compiled pass (decode, two forward
    transforms and one inverse), in the working float dtype."""
    import jax.numpy as jnp

    from ._encoding import decode_codes

    n = raw.astype(jnp.result_type(float)) if bits is None else decode_codes(raw, bits, rounding)
    disc = convention.discretization()
    x, y, z = (n[..., convention.axes.index(axis)] for axis in range(3))
    z = z * convention.sign(2)
    z = jnp.where(valid & (z != 0), z, 1.0)
    p = jnp.where(valid, disc.normal_sign * x / z, 0.0)
    q = jnp.where(valid, disc.normal_sign * y / z, 0.0)
    if disc.y_up:
        p, q = p[::-1], q[::-1]
    height, width = p.shape
    dx = jnp.asarray(spectral_symbol(width)[None, :], jnp.result_type(1j))
    dy = jnp.asarray(spectral_derivative(height)[:, None], dx.dtype)
    sx, sy = scale
    spectrum = sy * dy * jnp.fft.rfft2(p) - sx * dx * jnp.fft.rfft2(q)
    return jnp.fft.irfft2(spectrum, s=(height, width))


def _interior_residual(p: np.ndarray, q: np.ndarray, scheme: str, scale, band: np.ndarray | None = None) -> float:
    """The whitened curl of the local operator `scheme` over the window (`heightrecon._interior`),
    from the slopes of the window with its margin (y frame), read in `band` (every frequency if
    None)."""
    return whitened_residual(local_curl(p, q, scheme, scale), scheme, scale, band=band)


# --------------------------------------------------------------------------------------------
# Putting it together


def _decoded(codes: np.ndarray, bits: int, rounding: str) -> np.ndarray:
    """`heightrecon.decode` in NumPy float64 (for statistics, not for a solve)."""
    top = 2**bits - 1
    c = codes.astype(np.float64)
    if rounding == "truncate":
        return np.minimum((c + 0.5) / (top / 2) - 1, 1.0)
    return c / top * 2 - 1


@dataclasses.dataclass(frozen=True, eq=False)
class _StoredMap:
    """A map in stored channel order, decoded (float64) region by region as the tests read it."""

    raw: np.ndarray
    bits: int | None
    rounding: Rounding | None
    valid: np.ndarray

    decoded: dict = dataclasses.field(default_factory=dict)

    def normals(self, rows: np.ndarray, cols: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Normals and usable pixels at image rows × columns; unusable ones 0. Each region is
        decoded once (the readings of the channels read the same pixels)."""
        if rows.size > 1 and rows[0] > rows[-1]:  # a reading with y up: the same rows, reversed
            n, ok = self.normals(rows[::-1], cols)
            return n[::-1], ok[::-1]
        key = (rows.tobytes(), cols.tobytes())
        if key not in self.decoded:
            self.decoded[key] = self._decode(rows, cols)
        return self.decoded[key]

    def _decode(self, rows: np.ndarray, cols: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        index = np.ix_(rows, cols)
        raw = self.raw[index]
        if self.bits is not None and self.rounding is not None:
            n = _decoded(raw, self.bits, self.rounding)
        else:
            n = raw.astype(np.float64)
        ok = self.valid[index] & np.all(np.isfinite(n), axis=-1)
        return np.where(ok[..., None], n, 0.0), ok

    def slopes(self, convention: Convention, rows: np.ndarray, cols: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The slopes ``(p, q)`` read in `convention` at y-frame rows × columns (counted up the
        image when y runs up it); unusable pixels get slope 0."""
        disc = convention.discretization()
        image_rows = self.raw.shape[0] - 1 - rows if disc.y_up else rows
        n, ok = self.normals(image_rows, cols)
        arranged = convention.channels_to_axes(n)
        z = np.where(ok & (arranged[..., 2] != 0), arranged[..., 2], 1.0)
        s = disc.normal_sign
        return np.where(ok, s * arranged[..., 0] / z, 0.0), np.where(ok, s * arranged[..., 1] / z, 0.0)

    def edges(self, convention: Convention) -> _Edges:
        height, width = self.raw.shape[:2]
        rows, cols = np.arange(height), np.arange(width)
        edge_cols, edge_rows = np.asarray(_edge_samples(width)), np.asarray(_edge_samples(height))
        p_cols, q_cols = self.slopes(convention, rows, edge_cols)
        p_rows, q_rows = self.slopes(convention, edge_rows, cols)
        return _Edges(p_cols, q_cols, p_rows.T, q_rows.T)


def _step(bits: int | None) -> float:
    return 2.0 / (2**bits - 1) if bits else 0.0


def _noise_floor(n: np.ndarray, ok: np.ndarray, bits: int | None, dtype) -> float:
    """Twice the mean square error that storage leaves in the slopes: a code's uniform error
    ``step² / 12`` per component (machine precision for float maps), carried into ``p = nx / nz``
    by ``(1 + p²) / nz²``; twice, since the best candidate's own residual is at that level."""
    if not ok.any():
        return 0.0
    step = _step(bits) or 4 * float(np.finfo(dtype).eps)
    z_channel, _ = stored_z(n, ok)  # in stored order: z may be any channel (a BGR map's first)
    x_channel, y_channel = (c for c in range(3) if c != z_channel)
    z = np.maximum(np.abs(n[..., z_channel][ok]), 1e-3)
    gain = (1 + (n[..., x_channel][ok] ** 2 + n[..., y_channel][ok] ** 2) / z**2) / z**2
    return 2 * step**2 / 12 * float(np.mean(gain))


def _confidence(best: float, second: float, floor: float) -> float:
    """``1 - (best + floor) / (second + floor)``: how far the best residual beats the runner-up's,
    `floor` being what storage noise alone leaves, so that two candidates within the noise are
    not told apart."""
    if not (np.isfinite(best) and np.isfinite(second)) or second + floor <= 0:
        return 0.0
    return float(min(1.0, max(0.0, 1.0 - (best + floor) / (second + floor))))


def _finite(value: float) -> float:
    return value if np.isfinite(value) else np.inf


def identify(
    normals: NormalsLike,
    *,
    bits: int | None = None,
    scale: float | tuple[float, float] | None = None,
    x_sign: int = 1,
    valid: MaskLike | None = None,
) -> Identification:
    """How was this map made? The convention, scheme, boundary rule and rounding that explain it.

    `normals` ``(H, W, 3)`` are in stored channel order: integer colour codes (their bit depth
    `bits` where given, else the dtype's; the rounding is identified from them) or decoded float
    normals (no `bits`). `scale`
    ``(σx, σy)`` is used as given (default 1): it cannot be told from the normals. `x_sign` is the
    prior for the sign pair no data can tell (see `heightrecon.conventions.detect_convention`);
    `valid` marks the usable pixels (others read as flat).

    Scores every candidate by its least-squares residual (the module's docstring says how) and
    returns an `Identification` with a confidence per setting; where the data cannot tell, the
    confidence is below `CONFIDENT` and `notes` names the setting to pass. Reads a central window
    of at most `WINDOW` pixels a side, the four edges and a subsample for the rounding, so that its
    cost stops growing with the map (the spectral candidate reads a wrap-around map whole).
    """
    from ._encoding import storage_bits

    if x_sign not in (1, -1):
        raise ValueError(f"x_sign must be +1 or -1; got {x_sign!r}.")
    raw = np.asarray(normals)
    if raw.ndim != 3 or raw.shape[2] != 3:
        raise ValueError(f"normals must have shape (H, W, 3); got {raw.shape}.")
    height, width = raw.shape[:2]
    usable = np.ones((height, width), bool) if valid is None else np.asarray(valid, bool)
    if usable.shape != (height, width):
        raise ValueError(f"valid must have shape {(height, width)}; got {usable.shape}.")
    confidence: dict[str, float] = {}
    rounding: Rounding | None = None
    roundings: tuple[tuple[Rounding, float], ...] = ()
    depth: int | None = None
    if raw.dtype.kind in "iu":
        depth = storage_bits(raw.dtype, bits)
        if depth is None:
            raise ValueError(f"integer codes of dtype {raw.dtype}: pass bits=8 or bits=16.")
        stride = max(1, int(np.sqrt(height * width / 2**18)))
        sample = raw[::stride, ::stride]
        rounding, confidence["rounding"], roundings = identify_rounding(sample, depth, usable[::stride, ::stride])
    elif raw.dtype.kind != "f":
        raise ValueError(f"normals must be integer codes or floats; got dtype {raw.dtype}.")
    elif bits is not None:
        raise ValueError(
            "bits is the bit depth of integer codes, and these normals are floats, decoded already: "
            "leave bits out, or pass the codes themselves (their rounding is identified from them)."
        )
    stored = _StoredMap(raw, depth, rounding, usable)
    sigma = (1.0, 1.0) if scale is None else (float(np.broadcast_to(scale, 2)[0]), float(np.broadcast_to(scale, 2)[1]))
    window_rows, window_cols = _window(height), _window(width)
    reading_rows, reading_cols = _window(height, WINDOW // 2), _window(width, WINDOW // 2)
    # Too small for an interior of 3 samples a side, the least any operator's symbol needs.
    small = min(window_rows.size, window_cols.size) - 2 * MARGIN < 3
    n, ok = stored.normals(window_rows, window_cols)
    floor = _noise_floor(n, ok, depth, raw.dtype if depth is None else np.float64)

    # The channel reading, by the seed's two operators inside (or, on a map too small for that,
    # by the curl across its edges under wrap-around and Eq 10, which both read only curls).
    by_reading: dict[Convention, float] = {}
    fitted: dict[Convention, Scheme] = {}
    for convention in candidate_readings(n, ok, x_sign):
        if small:
            edges = stored.edges(convention)
            fits = [_edge_residual(edges, s, rule, sigma) for s in GRAPH_SCHEMES for rule in ("wrap", "extrapolate")]
        else:  # a wrong reading is far off: a quarter of the window tells it
            p, q = stored.slopes(convention, reading_rows, reading_cols)
            band = signal_band(p, q, floor / 2)
            fits = [_interior_residual(p, q, s, sigma, band=band) for s in GRAPH_SCHEMES]
        by_reading[convention] = min(_finite(f) for f in fits)
        fitted[convention] = GRAPH_SCHEMES[int(np.argmin([_finite(f) for f in fits]))]
    readings = sorted(by_reading, key=by_reading.__getitem__)
    reading = readings[0]
    confidence["convention"] = _confidence(by_reading[readings[0]], by_reading[readings[1]], floor)

    # The scheme by the interior, where every rule agrees; then the rule of that scheme by the edges.
    # The Fourier derivative of the whole map (periodic, or it loses) is read in the same window:
    # its one compiled pass is started first and runs while the window's tests do.
    spectral = None
    if not small:
        spectral = _spectral_curl_function()(
            raw, usable, convention=reading, bits=depth, rounding=rounding, scale=sigma
        )
    p, q = stored.slopes(reading, window_rows, window_cols)
    edges = stored.edges(reading)
    # Each operator's curl over the window, read in the signal band for the scheme and at every
    # frequency for whether the best one explains the map.
    curls: dict[Scheme, np.ndarray] = {}
    band = None
    if spectral is not None:
        band = signal_band(p, q, floor / 2)
        curls = {scheme: local_curl(p, q, scheme, sigma) for scheme in SCHEMES if scheme != "spectral"}
        inner = np.ix_(window_rows[MARGIN:-MARGIN], window_cols[MARGIN:-MARGIN])
        curls["spectral"] = np.asarray(spectral)[inner].astype(np.float64)

    def whitened(scheme: Scheme, band: np.ndarray | None) -> float:
        return whitened_residual(curls[scheme], scheme, sigma, (height, width), band) if curls else float("nan")

    inside: dict[Scheme, float] = {s: whitened(s, band) for s in SCHEMES if s != "spectral" or curls}
    candidates = [
        Candidate(reading, scheme, rule, inside[scheme], _rule_residual(edges, edge_scheme, rule, sigma))
        for scheme in inside
        for edge_scheme in ("centred" if scheme == "spectral" else scheme,)
        for rule in (("wrap",) if scheme == "spectral" else _rules(scheme))
    ]
    if small:  # no interior: the edges alone
        candidates.sort(key=lambda c: _finite(c.boundary_residual))
    else:
        candidates.sort(key=lambda c: (_finite(c.interior), _finite(c.boundary_residual)))
    untold = False  # the rule read with an operator the interior did not tell
    if small:
        confidence["scheme"] = 0.0
    else:
        ranked = sorted(inside.values(), key=_finite)
        confidence["scheme"] = _confidence(ranked[0], ranked[1], floor)
        if candidates[0].scheme == "spectral" and confidence["scheme"] < CONFIDENT:
            # The spectral derivative exists only under wrap-around. Where the interior cannot
            # tell it from a local operator and that operator's edges say the map does not wrap,
            # the map is not periodic: the local operator with its rule explains it.
            local = next(c for c in candidates if c.scheme != "spectral")
            if local.boundary != "wrap":
                candidates.remove(local)
                candidates.insert(0, local)
                untold = True
    best = candidates[0]
    if small or untold or best.scheme == "spectral":
        # The edge tests depend on the operator, which a small map does not tell (nor the interior
        # where the spectral candidate was set aside); the spectral derivative exists only under
        # wrap-around: as sure of the rule as of the scheme.
        confidence["boundary"] = confidence["scheme"]
    else:
        rules = _rules(best.scheme)
        edge_of = {rule: _rule_residual(edges, best.scheme, rule, sigma) for rule in rules}
        runner_up = min(_finite(edge_of[rule]) for rule in rules if rule != best.boundary)
        confidence["boundary"] = _confidence(edge_of[best.boundary], runner_up, floor)
    # The other readings, scored by the seed's scheme that fitted them best (edges not read).
    candidates += [Candidate(c, fitted[c], "wrap", by_reading[c], float("nan")) for c in readings[1:]]

    # Whether the best candidate explains the map: its interior part (exact for every scheme; the
    # edges of smoothed ones hold a commutator) at every frequency of the window, since in the band
    # alone the staircase of a map whose slopes span a few codes can be all there is.
    residual = best.boundary_residual if small else whitened(best.scheme, None)
    if small:  # no window: the whole map, which is small
        n, ok = stored.normals(np.arange(height), np.arange(width))
        p, q = stored.slopes(reading, np.arange(height), np.arange(width))
    lengths = np.sqrt(np.sum(n * n, axis=-1))[ok]
    unit = bool(ok.any()) and float(np.mean(np.abs(lengths - 1))) <= max(3 * _step(depth), 0.01)
    energy = float(np.mean(p[ok] ** 2 + q[ok] ** 2)) if ok.any() else 0.0
    residual = residual if np.isfinite(residual) else 0.0
    relative = float(np.sqrt(max(residual, 0.0) / energy)) if energy > 0 else 0.0
    explained = unit and relative <= UNEXPLAINED
    notes = []
    if energy == 0:
        confidence = dict.fromkeys(confidence, 0.0)
        notes.append("the map is flat: nothing to identify")
    if not unit:
        notes.append("its pixels do not decode to unit normals: is this a normal map?")
    elif not explained:
        closest = ", ".join(f"{c.scheme}/{c.boundary}" for c in candidates[:3])
        notes.append(f"no candidate explains this map (closest: {closest}; residual {relative:.0%} of the slopes)")
    if small:
        notes.append(f"the map ({width} x {height}) is too small to tell the operator: pass scheme=")
    for setting in ("scheme", "boundary", "convention", "rounding"):
        if confidence.get(setting, 1.0) < CONFIDENT and not (small and setting == "scheme"):
            notes.append(f"the {setting} cannot be told from this map: pass {setting}=")
    notes.append("the scale σ cannot be told from normals (the height scales as 1/σ): pass scale=")
    return Identification(
        best.convention,
        best.scheme,
        best.boundary,
        rounding,
        confidence,
        tuple(candidates),
        roundings,
        explained,
        relative,
        tuple(notes),
    )


def pool(identifications: Sequence[Identification]) -> Identification:
    """The evidence of maps that share a maker, pooled: each setting takes the value with the
    largest total confidence over the maps, with confidence ``(total of that value - total of the
    runner-up) / number of maps`` (the mean confidence when the maps agree; less when they do
    not). The candidates are those of the first map that chose every pooled value (none if no map
    did); `explained` holds if most maps are explained."""
    if not identifications:
        raise ValueError("pool needs at least one identification.")
    count = len(identifications)
    chosen: dict[str, object] = {}
    confidence: dict[str, float] = {}
    for setting in ("convention", "scheme", "boundary", "rounding"):
        totals: dict[object, float] = {}
        for found in identifications:
            value = getattr(found, setting)
            if value is not None:
                totals[value] = totals.get(value, 0.0) + found.confidence.get(setting, 0.0)
        if not totals:
            continue
        ranked = sorted(totals.items(), key=lambda item: -item[1])
        chosen[setting] = ranked[0][0]
        confidence[setting] = (ranked[0][1] - (ranked[1][1] if len(ranked) > 1 else 0.0)) / count
    agreeing = [f for f in identifications if all(getattr(f, k) == v for k, v in chosen.items())]
    explained = sum(f.explained for f in identifications) * 2 > count
    notes = [f"pooled over {count} maps"]
    notes += [
        f"the {setting} cannot be told from these maps: pass {setting}="
        for setting, value in confidence.items()
        if value < CONFIDENT
    ]
    first = identifications[0]
    return Identification(
        cast(Convention, chosen["convention"]),
        cast(Scheme, chosen["scheme"]),
        cast(Boundary, chosen["boundary"]),
        cast("Rounding | None", chosen.get("rounding")),
        confidence,
        agreeing[0].candidates if agreeing else (),
        first.roundings,
        explained,
        float(np.median([f.relative_residual for f in identifications])),
        tuple(notes),
    )


#: The relative scales of gy that `slope_readings` tries besides 1.
SLOPE_RATIOS = (0.25, 0.5, 2.0, 4.0)


def slope_readings(
    p: np.ndarray, q: np.ndarray, disc: Discretization, mask: np.ndarray | None = None
) -> dict[str, float]:
    """The least-squares residual (the whitened interior curl) of a gradient field ``(p, q)``
    under `disc` as given, with its components swapped, with y reversed, both, and with ``q``
    scaled by each of `SLOPE_RATIOS`: the one far below the others is the reading that made the
    field."""
    keep = np.ones(p.shape, bool) if mask is None else np.asarray(mask, bool)
    p, q = np.where(keep, p, 0.0).astype(np.float64), np.where(keep, q, 0.0).astype(np.float64)
    rows, cols = _window(p.shape[0]), _window(p.shape[1])
    readings = {"as given": (p, q), "swapped": (q, p), "y reversed": (p, -q), "swapped and y reversed": (q, -p)}
    for factor in SLOPE_RATIOS:  # gy in other units than gx (a spacing given for one axis only)
        readings[f"gy × {factor:g}"] = (p, factor * q)
    fits = {}
    for name, (a, b) in readings.items():
        a, b = a[np.ix_(rows, cols)], b[np.ix_(rows, cols)]
        if disc.y_up:
            a, b = a[::-1], b[::-1]
        fits[name] = _finite(_interior_residual(a, b, disc.scheme, disc.scale)) if rows.size and cols.size else np.inf
    return fits
