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


def _second_difference(x: jax.Array, axis: int, periodic: bool, weight) -> jax.Array:
    if periodic:
        d = jnp.roll(x, 1, axis) - 2 * x + jnp.roll(x, -1, axis)
    else:
        n = x.shape[axis]
        inner = (
            jax.lax.slice_in_dim(x, 0, n - 2, axis=axis)
            - 2 * jax.lax.slice_in_dim(x, 1, n - 1, axis=axis)
            + jax.lax.slice_in_dim(x, 2, n, axis=axis)
        )
        zero = jnp.zeros_like(jax.lax.slice_in_dim(x, 0, 1, axis=axis))
        d = jnp.concatenate([zero, inner, zero], axis=axis)
    return d if weight is None else d * weight


def curvature_weights(disc: Discretization, mask: np.ndarray | None):
    """Which second differences count: all three samples inside `mask` (None: every one)."""
    if mask is None:
        return None, None
    m = np.asarray(mask, dtype=np.float64)
    periodic = disc.periodic
    def triple(axis):
        if periodic:
            return m * np.roll(m, 1, axis) * np.roll(m, -1, axis)
        out = np.zeros_like(m)
        inner = [slice(None)] * 2
        inner[axis] = slice(1, -1)
        lo = [slice(None)] * 2
        lo[axis] = slice(0, -2)
        hi = [slice(None)] * 2
        hi[axis] = slice(2, None)
        out[tuple(inner)] = m[tuple(inner)] * m[tuple(lo)] * m[tuple(hi)]
        return out
    return triple(-1), triple(-2)


def curvature(h: jax.Array, disc: Discretization, weights=(None, None)) -> tuple[jax.Array, jax.Array]:
    """The second differences ``(rx, ry)`` whose squares `R` sums; periodic under wrap-around."""
    wx, wy = weights
    wx = None if wx is None else jnp.asarray(wx, h.dtype)
    wy = None if wy is None else jnp.asarray(wy, h.dtype)
    return (
        _second_difference(h, -1, disc.periodic, wx),
        _second_difference(h, -2, disc.periodic, wy),
    )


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
