"""The least-squares objective ``Σ w |D h − g|² + λ R(h)``: its curvature regularizer ``R``, the
default weight ``λ``, and the normal operator, applied in one pass over the grid.

**The regularizer** resolves the centred-difference degrees of freedom.

Centred differences cannot see the checkerboards ``(-1)^i``, ``(-1)^j``, ``(-1)^(i+j)`` (Section
3.2's four free constants) and barely see frequencies near them, where noise is amplified without
bound. The regularizer

    R(h) = Σ (h[i-1] - 2 h[i] + h[i+1])²  along rows  +  the same along columns

is the squared second difference: its symbol ``16 sin⁴(ω/2)`` per axis is largest at ``ω = π`` and
vanishes to fourth order at ``ω = 0``, so it fixes the checkerboards and damps their neighbourhood
while leaving smooth surfaces (whose slopes the data determine) almost untouched. It does not fix
the mean: that remains a gauge.

**Default weight.** Quantizing a normal to ``b`` bits perturbs each decoded slope by about
``δ/√12`` with ``δ = 2/(2^b − 1)`` the code width (`quantization_step`), a noise variance of
``δ²/12``. The default weight is

    λ = δ² / 12 · max(σx, σy)²

— the slope noise variance expressed per unit of height curvature at the map's scale. A float map
(``δ = 0``) gets ``λ = 0``: the least-squares solution, exact on noise-free data, and of those
the least curved (the limit ``λ → 0``, `least_curvature_completion` in CG), which under
wrap-around without a mask is the minimum-norm one.

**The normal operator.** A difference table (`_stencil`) is a run of rows that read the same
offsets, ``(K h)[e] = Σ_l a_l h[e + o_l]`` for ``lo <= e < hi``, and a few boundary rows outside it;
under wrap-around the run is every row, its offsets taken modulo the grid. The curvature
regularizer's second difference (`SECOND_DIFFERENCE`) is a run alone. A weighted sum of squares
``Σ_e u[e] (K h)[e]²`` then has the normal operator

    (Kᵀ U K h)[j] = Σ_k a_k u[j − o_k] Σ_l a_l h[j − o_k + o_l]   over the run,

a stencil over offsets ``o_l − o_k`` whose coefficients are the weights shifted by the taps, plus
for each boundary row its contribution to the few samples it reads. CG's operator
``σx² Dxᵀ Wp Dx + σy² Dyᵀ Wq Dy + λ Rᵀ U R`` is four such terms. Written so, the height is read
once, through a halo (wrapped around, or zeros), XLA fuses the runs of every term into one loop,
and the boundary rows are small updates in place: at 1024² with a disk mask under wrap-around,
0.7 ms against 3.0 ms for the gradient, the regularizer and their transposes applied one after
another (each a pass over the grid, and each a grid to hold).

The taps and boundary rows of ``D`` are read off the difference tables, those of ``R`` off
`SECOND_DIFFERENCE`: nothing here restates a difference.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, Literal, overload

import jax
import jax.numpy as jnp
import numpy as np

from ._discretization import SMOOTHING, Discretization
from ._gradient import image_stencils, valid_mask
from ._slabs import add_rows, row_at
from ._stencil import Stencil1D

#: The taps ``(offset, coefficient)`` of the second difference ``x[i-1] - 2 x[i] + x[i+1]``.
SECOND_DIFFERENCE = ((-1, 1.0), (0, -2.0), (1, 1.0))


def curvature_counts(disc: Discretization, mask: np.ndarray | None):
    """Which second differences count, along x and along y: those whose samples all lie inside
    `mask` and, unless the rule wraps around, inside the grid. `None` (no mask): every one that
    exists."""
    if mask is None:
        return None, None
    m = np.asarray(mask, dtype=bool)

    def along(axis: int) -> np.ndarray:
        counts = np.ones_like(m)
        for offset, _ in SECOND_DIFFERENCE:
            counts &= np.roll(m, -offset, axis)  # the sample e + offset is inside
            if not disc.periodic and offset:
                outside = [slice(None)] * 2
                outside[axis] = slice(-offset, None) if offset > 0 else slice(0, -offset)
                counts[tuple(outside)] = False
        return counts

    return along(-1), along(-2)


def default_weight(disc: Discretization, quantization_step: float) -> float:
    """``λ = δ²/12 · max(σx, σy)²`` for centred schemes and the smoothed operators other tools
    use (whose smoothing vanishes or nearly does at high frequencies: Sobel's at the Nyquist
    lines), 0 otherwise (see the module docstring)."""
    if disc.scheme not in ("centred", *SMOOTHING):
        return 0.0
    return quantization_step**2 / 12 * max(disc.scale) ** 2


Taps = tuple[tuple[int, float], ...]


def circulant_taps(st: Stencil1D) -> Taps | None:
    """The taps ``((o₊, c), (o₋, −c))`` of a table whose every row is
    ``c (h[e + o₊] − h[e + o₋])``, with the same offsets modulo ``n`` and the same coefficient: a
    wrap-around rule. `None` for any other table."""
    e = np.arange(st.n)
    plus, minus = (st.plus - e) % st.n, (st.minus - e) % st.n
    regular = st.valid.all() and (plus == plus[0]).all() and (minus == minus[0]).all() and (st.coef == st.coef[0]).all()
    if not regular:
        return None

    def signed(offset) -> int:
        offset = int(offset)
        return offset if offset <= st.n // 2 else offset - st.n

    coef = float(st.coef[0])
    return (signed(plus[0]), coef), (signed(minus[0]), -coef)


@dataclasses.dataclass(frozen=True, eq=False)
class SquaresTerm:
    """``scale · Σ_e u[e] (K h)[e]²`` along one pixel axis.

    Equation ``e`` of ``K`` is the run ``Σ_l a_l h[e + o_l]`` for ``run[0] <= e < run[1]``, and
    otherwise the boundary row listed for it in `rows`, if any.

    - `axis`: -1 (along rows, x) or -2 (along columns, y).
    - `taps`: the run's ``(o_l, a_l)``.
    - `run`: ``(lo, hi)``, the equations of the run.
    - `periodic`: the run's offsets wrap around the grid.
    - `rows`: the boundary rows, ``(e, ((sample, coefficient), ...))``.
    - `counts`: which equations count, a boolean NumPy ``(H, W)`` array; `None`: all of them.
    - `weights`: a per-equation weight ``(H, W)`` (NumPy or JAX); `None`: 1. Read only where an
      equation counts, so its values elsewhere (NaN included) never matter.
    """

    axis: int
    taps: Taps
    run: tuple[int, int]
    periodic: bool
    rows: tuple[tuple[int, Taps], ...]
    scale: float
    counts: np.ndarray | None = None
    weights: jax.Array | np.ndarray | None = None


def difference_term(st: Stencil1D, axis: int, scale: float, counts=None, weights=None) -> SquaresTerm:
    """The term ``scale · Σ u (D h)²`` of the table `st` along `axis` (in the image frame)."""
    taps = circulant_taps(st)
    if taps is not None:
        return SquaresTerm(axis, taps, (0, st.n), True, (), scale, counts, weights)
    lo, hi, plus, minus = st.interior()
    rows = tuple(
        (e, ((int(st.plus[e]), float(st.coef[e])), (int(st.minus[e]), -float(st.coef[e]))))
        for e in range(st.n)
        if st.valid[e] and not lo <= e < hi
    )
    return SquaresTerm(axis, ((plus, 1.0), (minus, -1.0)), (lo, hi), False, rows, scale, counts, weights)


def second_difference_term(n: int, axis: int, periodic: bool, scale: float, counts=None) -> SquaresTerm:
    """The curvature regularizer's term along `axis` on `n` samples: every row when `periodic`,
    else the rows whose samples all lie on the grid."""
    offsets = [o for o, _ in SECOND_DIFFERENCE]
    run = (0, n) if periodic else (-min(offsets), n - max(offsets))
    return SquaresTerm(axis, SECOND_DIFFERENCE, run, periodic, (), scale, counts)


@overload
def objective_operator(
    disc: Discretization,
    shape: tuple[int, int],
    *,
    mask=...,
    weights=...,
    weight: float = ...,
    split: Literal[False] = ...,
) -> Callable[[jax.Array], jax.Array]: ...


@overload
def objective_operator(
    disc: Discretization,
    shape: tuple[int, int],
    *,
    mask=...,
    weights=...,
    weight: float = ...,
    split: Literal[True],
) -> Callable[[jax.Array], tuple[jax.Array, jax.Array]]: ...


def objective_operator(
    disc: Discretization,
    shape: tuple[int, int],
    *,
    mask=None,
    weights=(None, None),
    weight: float = 0.0,
    split: bool = False,
) -> Callable[[jax.Array], Any]:
    """``h ↦ (σx² Dxᵀ Wp Dx + σy² Dyᵀ Wq Dy + λ Rᵀ U R) h`` of the least-squares objective: the
    equations that count under `mask` (`valid_mask`, `curvature_counts`), the per-equation
    `weights` ``(wp, wq)`` and the regularizer's weight ``λ``, in one fused pass.

    With `split`, the pass returns the data part ``Dᵀ W D h`` and the regularizer's part
    ``λ Rᵀ U R h`` apart (two outputs of the same loop)."""
    height, width = shape
    sx, sy = disc.scale
    terms = [
        difference_term(st, axis, s**2, None if v.all() else v, w)
        for st, axis, s, v, w in zip(
            image_stencils(disc, shape), (-1, -2), (sx, sy), valid_mask(disc, shape, mask), weights, strict=True
        )
    ]
    if weight:
        terms += [
            second_difference_term(n, axis, disc.periodic, weight, c)
            for n, axis, c in zip((width, height), (-1, -2), curvature_counts(disc, mask), strict=True)
        ]
    groups = (0, 0, 1, 1)[: len(terms)] if split else None
    return normal_operator(tuple(terms), shape, groups)


def neighbour_conductances(
    disc: Discretization, shape: tuple[int, int], *, mask=None, weights=(None, None), dtype=jnp.float32
) -> tuple[jax.Array, jax.Array] | None:
    """The data part ``σx² Dxᵀ Wp Dx + σy² Dyᵀ Wq Dy`` of the objective as a weighted graph
    Laplacian on the grid's four-neighbour edges, read off the difference tables: the
    conductances ``(east, south)`` ``(H, W)`` of the edge from each pixel to its neighbour to
    the east and to the south (0 off the grid), each the sum of ``σ² c² w`` over the equations
    ``c (h[plus] − h[minus])`` that count (`valid_mask`) between those two pixels. `None` where
    the operator is not one: an equation that spans more than one pixel or wraps around."""
    conductances = []
    for st, axis, s, counts, w in zip(
        image_stencils(disc, shape), (-1, -2), disc.scale, valid_mask(disc, shape, mask), weights, strict=True
    ):
        equations = np.nonzero(st.valid & (st.coef != 0))[0]
        plus, minus = st.plus[equations], st.minus[equations]
        if np.any(np.abs(plus - minus) != 1):
            return None
        edges = np.minimum(plus, minus)
        # The equations that count, weighted, with each table's σ² c² (along the axis).
        factor = np.zeros(st.n)
        factor[equations] = s**2 * st.coef[equations] ** 2
        along = factor if axis == -1 else factor[:, None]
        u = jnp.asarray(counts * along, dtype)
        if w is not None:
            u = jnp.where(counts, u * w, 0)
        if np.array_equal(edges, equations):  # each equation sits at its edge's index
            conductances.append(u)
            continue
        if axis == -2:
            u = u.T
        edge_sums = jnp.zeros_like(u).at[:, edges].add(u[:, equations])
        conductances.append(edge_sums if axis == -1 else edge_sums.T)
    east, south = conductances
    return east, south


def _shift(field, offset: int, axis: int, periodic: bool):
    """``field[j − offset]`` along `axis`: wrapped around, or filled with zeros (NumPy on the
    host, JAX otherwise)."""
    if field is None or offset == 0:
        return field
    if isinstance(field, np.ndarray):
        shifted = np.roll(field, offset, axis)
        if not periodic:
            ends = [slice(None)] * field.ndim
            ends[axis] = slice(0, offset) if offset > 0 else slice(offset, None)
            shifted[tuple(ends)] = 0
        return shifted
    # Traced weights wrap around: they are read only where an equation counts, and the counts
    # of a term that does not wrap are zero where the shift would wrap.
    return jnp.roll(field, offset, axis)


def _run_counts(term: SquaresTerm, shape) -> np.ndarray | None:
    """`counts` restricted to the run's equations (`None` where that is every equation)."""
    n = shape[term.axis]
    lo, hi = term.run
    in_run = np.zeros(n, bool)
    in_run[lo:hi] = True
    in_run = in_run[None, :] if term.axis == -1 else in_run[:, None]
    if term.counts is None:
        return None if in_run.all() and term.periodic else np.broadcast_to(in_run, shape).copy()
    return term.counts & in_run


def _row_of(field, e: int, axis: int):
    if field is None:
        return None
    return field[:, e : e + 1] if axis == -1 else field[e : e + 1, :]


def normal_operator(
    terms: tuple[SquaresTerm, ...], shape: tuple[int, int], groups: tuple[int, ...] | None = None
) -> Callable[[jax.Array], Any]:
    """``h ↦ Σ_terms Kᵀ U K h`` on ``(..., H, W)`` grids, the runs in one fused pass and the
    boundary rows as updates in place (see the module docstring).

    `groups`, one integer per term: the sums over the terms of each group, returned as a tuple
    in group order, instead of one sum.

    The counts and weights are shifted here, once, so that the returned function only reads them.
    """
    height, width = shape
    group_of = {id(term): 0 if groups is None else group for term, group in zip(terms, groups or terms, strict=True)}
    halo = max(abs(o_l - o_k) for term in terms for o_k, _ in term.taps for o_l, _ in term.taps)
    runs, boundary = [], []
    for term in terms:
        counts = _run_counts(term, shape)
        for o_k, a_k in term.taps:
            weights = _shift(term.weights, o_k, term.axis, term.periodic)
            runs.append(
                (
                    term,
                    o_k,
                    term.scale * a_k,
                    _shift(counts, o_k, term.axis, term.periodic),
                    None if weights is None else jnp.asarray(weights),
                )
            )
        for e, samples in term.rows:
            weights = _row_of(term.weights, e, term.axis)
            boundary.append(
                (term, samples, _row_of(term.counts, e, term.axis), None if weights is None else jnp.asarray(weights))
            )

    def weigh(difference, counts, weights, dtype):
        if weights is not None:
            difference = weights.astype(dtype) * difference
        return difference if counts is None else jnp.where(counts, difference, 0)

    def apply(h: jax.Array) -> jax.Array | tuple[jax.Array, ...]:
        widths = [(0, 0)] * (h.ndim - 2) + [(halo, halo)] * 2
        padded = {}

        def shifted(offset: int, axis: int, periodic: bool) -> jax.Array:
            # h[j + offset] along `axis`: a window of the padded grid. The barrier keeps that grid
            # an array of its own, which the stencil loop reads by plain windows. Left to itself,
            # XLA splits the padding into pieces of different shapes and fuses them into that loop
            # (1.2 ms against 0.7 ms at 1024²).
            if periodic not in padded:
                mode = "wrap" if periodic else "constant"
                padded[periodic] = jax.lax.optimization_barrier(jnp.pad(h, widths, mode=mode))
            rows = slice(halo + offset, halo + offset + height) if axis == -2 else slice(halo, halo + height)
            cols = slice(halo + offset, halo + offset + width) if axis == -1 else slice(halo, halo + width)
            return padded[periodic][..., rows, cols]

        totals = {}
        for term, o_k, coef, counts, weights in runs:
            difference = sum(a_l * shifted(o_l - o_k, term.axis, term.periodic) for o_l, a_l in term.taps)
            difference = coef * weigh(difference, counts, weights, h.dtype)
            group = group_of[id(term)]
            totals[group] = difference if group not in totals else totals[group] + difference
        updates = {}
        for term, samples, counts, weights in boundary:
            axis = term.axis % h.ndim
            value = weigh(sum(a * row_at(h, s, axis) for s, a in samples), counts, weights, h.dtype)
            rows = updates.setdefault((group_of[id(term)], term.axis), {})
            for s, a in samples:
                rows.setdefault(s, []).append(term.scale * a * value)
        for (group, axis), rows in updates.items():
            totals[group] = add_rows(totals[group], rows, axis % h.ndim)
        if groups is None:
            return totals[0]
        return tuple(totals[group] for group in sorted(totals))

    return apply
