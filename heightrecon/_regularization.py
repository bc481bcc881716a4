"""The curvature regularizer that resolves the centred-difference degrees of freedom.

Centred differences cannot see the checkerboards ``(-1)^i``, ``(-1)^j``, ``(-1)^(i+j)`` (Section
3.2's four free constants) and barely see frequencies near them, where noise is amplified without
bound. The regularizer

    R(h) = Σ (h[i-1] - 2 h[i] + h[i+1])²  along rows  +  the same along columns

is the squared second difference: its symbol ``16 sin⁴(ω/2)`` per axis is largest at ``ω = π`` and
vanishes to fourth order at ``ω = 0``, so it fixes the checkerboards and damps their neighbourhood
while leaving smooth surfaces (whose slopes the data determine) almost untouched. It does not fix
the mean: that remains a gauge.

Default weight. Quantizing a normal to ``b`` bits perturbs each decoded slope by about
``δ/√12`` with ``δ = 2/(2^b − 1)`` the code width (`quantization_step`), a noise variance of
``δ²/12``. The default weight is

    λ = δ² / 12 · max(σx, σy)²

— the slope noise variance expressed per unit of height curvature at the map's scale. A float map
(``δ = 0``) gets ``λ = 0``, the minimum-norm least-squares solution, exact on noise-free data.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ._discretization import Discretization
from ._operators import add_rows, pad_along, row_at


#: The taps ``(offset, coefficient)`` of the second difference ``x[i-1] - 2 x[i] + x[i+1]``.
SECOND_DIFFERENCE = ((-1, 1.0), (0, -2.0), (1, 1.0))


def _three_point(x: jax.Array, axis: int, periodic: bool) -> jax.Array:
    """`SECOND_DIFFERENCE` along `axis`; the end rows wrap around, or are 0.

    Written as one padded run and its end rows updated in place, which XLA fuses (see `apply_1d`).
    """
    axis = axis % x.ndim
    n = x.shape[axis]
    run = sum(a * jax.lax.slice_in_dim(x, 1 + o, n - 1 + o, axis=axis) for o, a in SECOND_DIFFERENCE)
    ends = {}
    if periodic:
        for i in (0, n - 1):
            ends[i] = [sum(a * row_at(x, (i + o) % n, axis) for o, a in SECOND_DIFFERENCE)]
    return add_rows(pad_along(run, 1, 1, axis), ends, axis)


def _three_point_transpose(r: jax.Array, axis: int, periodic: bool) -> jax.Array:
    """The transpose of `_three_point`: itself when periodic (a symmetric circulant), otherwise
    the run's rows spread back over their three samples."""
    if periodic:
        return _three_point(r, axis, periodic)
    axis = axis % r.ndim
    run = jax.lax.slice_in_dim(r, 1, r.shape[axis] - 1, axis=axis)
    return sum(a * pad_along(run, 1 + o, 1 - o, axis) for o, a in SECOND_DIFFERENCE)


def curvature_weights(disc: Discretization, mask: np.ndarray | None):
    """Which second differences count: all three samples inside `mask` (None: every one)."""
    if mask is None:
        return None, None
    m = np.asarray(mask, dtype=bool)
    periodic = disc.periodic
    def triple(axis):
        if periodic:
            return m & np.roll(m, 1, axis) & np.roll(m, -1, axis)
        out = np.zeros_like(m)
        inner = [slice(None)] * 2
        inner[axis] = slice(1, -1)
        lo = [slice(None)] * 2
        lo[axis] = slice(0, -2)
        hi = [slice(None)] * 2
        hi[axis] = slice(2, None)
        out[tuple(inner)] = m[tuple(inner)] & m[tuple(lo)] & m[tuple(hi)]
        return out
    return triple(-1), triple(-2)


def curvature(h: jax.Array, disc: Discretization, weights=(None, None)) -> tuple[jax.Array, jax.Array]:
    """The second differences ``(rx, ry)`` whose squares `R` sums; periodic under wrap-around.
    `weights` (from `curvature_weights`) keep only the second differences inside a mask."""
    return tuple(
        _weighted(_three_point(h, axis, disc.periodic), w) for axis, w in ((-1, weights[0]), (-2, weights[1]))
    )


def curvature_transpose(rx: jax.Array, ry: jax.Array, disc: Discretization, weights=(None, None)) -> jax.Array:
    """The exact transpose of `curvature`: ``Rᵀ (rx, ry)``."""
    return sum(
        _three_point_transpose(_weighted(r, w), axis, disc.periodic)
        for r, axis, w in ((rx, -1, weights[0]), (ry, -2, weights[1]))
    )


def _weighted(x: jax.Array, weight) -> jax.Array:
    return x if weight is None else jnp.where(weight, x, 0)


def curvature_matrix(disc: Discretization, shape, mask=None) -> np.ndarray:
    """The dense ``(2 H W) × (H W)`` matrix of `curvature`, for tests."""
    height, width = shape
    eye = np.eye(height * width)
    wx, wy = curvature_weights(disc, mask)
    columns = [np.concatenate([np.ravel(r) for r in curvature(jnp.asarray(e.reshape(shape)), disc, (wx, wy))])
               for e in eye]
    return np.stack(columns, axis=1)


def default_weight(disc: Discretization, quantization_step: float) -> float:
    """``λ = δ²/12 · max(σx, σy)²`` for centred schemes, 0 otherwise (see the module docstring)."""
    if disc.scheme != "centred":
        return 0.0
    return quantization_step**2 / 12 * max(disc.scale) ** 2
