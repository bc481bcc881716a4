"""Normal operators of wrap-around problems, applied in one pass over the grid.

Under wrap-around, every row of a difference table reads the same offsets (modulo the grid), and
so does the curvature regularizer's second difference: each is a list of taps ``(o, a)``,
``(K h)[e] = Σ_l a_l h[e + o_l]``. A weighted sum of squares ``Σ_e u[e] (K h)[e]²`` then has the
normal operator

    (Kᵀ U K h)[j] = Σ_k a_k u[j − o_k] Σ_l a_l h[j − o_k + o_l],

a stencil over offsets ``o_l − o_k`` with coefficients read off the shifted weights. The CG
operator ``σx² Dxᵀ Wp Dx + σy² Dyᵀ Wq Dy + λ Rᵀ U R`` (Eq 8 and 11 for ``D``) is four such terms.
Written so, the height is read once, through a halo that wraps around, and XLA fuses every term
into one loop: at 1024², 0.7 ms against 3.0 ms for the gradient, the regularizer and their
transposes applied one after another (each a pass over the grid, and each a grid to hold).

The taps of ``D`` come from the difference tables of `_stencil`, those of ``R`` from
`_regularization.SECOND_DIFFERENCE`: nothing here restates a difference.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from ._stencil import Stencil1D

Taps = tuple[tuple[int, float], ...]


def circulant_taps(st: Stencil1D) -> Taps | None:
    """The taps ``((o₊, c), (o₋, −c))`` of a table whose every row is
    ``c (h[e + o₊] − h[e + o₋])``, with the same offsets modulo ``n`` and the same coefficient: a
    wrap-around rule. `None` for any other table."""
    e = np.arange(st.n)
    plus, minus = (st.plus - e) % st.n, (st.minus - e) % st.n
    regular = (st.valid.all() and (plus == plus[0]).all() and (minus == minus[0]).all()
               and (st.coef == st.coef[0]).all())
    if not regular:
        return None

    def signed(offset) -> int:
        offset = int(offset)
        return offset if offset <= st.n // 2 else offset - st.n

    coef = float(st.coef[0])
    return (signed(plus[0]), coef), (signed(minus[0]), -coef)


@dataclasses.dataclass(frozen=True, eq=False)
class SquaresTerm:
    """``scale · Σ_e u[e] (K h)[e]²`` along one pixel axis, `K` periodic with `taps`.

    - `axis`: -1 (along rows, x) or -2 (along columns, y).
    - `counts`: which equations count, a boolean NumPy ``(H, W)`` array; `None`: all of them.
    - `weights`: a per-equation weight ``(H, W)`` (NumPy or JAX); `None`: 1. Read only where
      `counts` holds, so its values elsewhere (NaN included) never matter.
    """

    axis: int
    taps: Taps
    scale: float
    counts: np.ndarray | None = None
    weights: jax.Array | np.ndarray | None = None


def _shift(field, offset: int, axis: int):
    """``field[j − offset]`` along `axis`, periodic (NumPy on the host, JAX otherwise)."""
    if field is None or offset == 0:
        return field
    if isinstance(field, np.ndarray):
        return np.roll(field, offset, axis)
    return jnp.roll(field, offset, axis)


def normal_operator(terms: tuple[SquaresTerm, ...], shape: tuple[int, int]):
    """``h ↦ Σ_terms Kᵀ U K h`` on ``(..., H, W)`` grids, one fused pass (see the module docstring).

    The weights are shifted here, once, so that the returned function only reads them.
    """
    height, width = shape
    halo = max(abs(o_l - o_k) for term in terms for o_k, _ in term.taps for o_l, _ in term.taps)
    plan = []
    for term in terms:
        for o_k, a_k in term.taps:
            counts = _shift(term.counts, o_k, term.axis)
            weights = _shift(term.weights, o_k, term.axis)
            if weights is not None:
                weights = jnp.asarray(weights)
            plan.append((term, o_k, term.scale * a_k, counts, weights))

    def apply(h: jax.Array) -> jax.Array:
        # The barrier keeps the padded grid an array of its own, which the stencil loop reads by
        # plain windows. Left to itself, XLA splits the padding into pieces of different shapes
        # and fuses them into that loop (1.2 ms against 0.7 ms at 1024²).
        widths = [(0, 0)] * (h.ndim - 2) + [(halo, halo)] * 2
        padded = jax.lax.optimization_barrier(jnp.pad(h, widths, mode="wrap"))

        def shifted(offset: int, axis: int) -> jax.Array:
            # h[j + offset] along `axis`: a window of the padded grid.
            rows = slice(halo + offset, halo + offset + height) if axis == -2 else slice(halo, halo + height)
            cols = slice(halo + offset, halo + offset + width) if axis == -1 else slice(halo, halo + width)
            return padded[..., rows, cols]

        total = None
        for term, o_k, coef, counts, weights in plan:
            difference = sum(a_l * shifted(o_l - o_k, term.axis) for o_l, a_l in term.taps)
            if weights is not None:
                difference = weights.astype(h.dtype) * difference
            if counts is not None:
                difference = jnp.where(counts, difference, 0)
            total = coef * difference if total is None else total + coef * difference
        return total

    return apply
