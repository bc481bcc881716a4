"""Black-box multigrid: one V-cycle as the preconditioner of a weighted normal equation whose
weights vary by orders of magnitude (the reweighted methods' cuts), where the transform inverse
of the unweighted problem does not see the slow modes.

Operator-dependent multigrid (Alcouffe, Brandt, Dendy & Painter, "The multi-grid method for the
diffusion equation with strongly discontinuous coefficients", 1981) for a weighted graph
Laplacian on the grid's four-neighbour edges plus a diagonal (one-sided differences without
wrap-around: the weighted normal operator, masks and priors included):

- its conductances and ground terms are given (`VCycle.of_laplacian`: the one-sided tables
  give them, `heightrecon._objective.neighbour_conductances`), or read off the operator's
  stencil, probed by nine applications to the indicators of the pixels of each residue class
  modulo 3 (`probed_stencil`, `laplacian_parts`);
- coarse points are those of even row and column; a point between two of them is interpolated
  from them, a point between four from its four neighbours, each by its conductances to them
  (`Level.prolong`), so that a cut stays a cut;
- a coarse edge is the two fine edges it spans in series, in parallel with half of each of the
  two such paths beside it (`Level.coarse`): a few elementwise passes where Galerkin products
  ``Pᵀ A P`` would take nine probes per level, for one or two more conjugate-gradient steps;
  down to at most `COARSEST_POINTS` points, solved there densely with the gauge the caller's
  operator adds (mean height 0 on each component it names);
- smoothing is damped line relaxation, by rows then columns before the coarse correction and by
  columns then rows after it, so that the cycle is symmetric, as conjugate gradients need; each
  line is solved exactly for its own couplings (`Lines`). Point relaxation leaves unsmoothed
  what a reweighting makes between two nearby cuts: a strip joined strongly along itself and
  weakly across.
"""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

#: The coarsest level holds at most this many points; it is solved densely.
COARSEST_POINTS = 256
#: The damping of the smoother's line relaxation.
DAMPING = 0.8
#: The least pivot of a line solve, relative to its diagonal (`Lines`).
PIVOT_FLOOR = 1e-6

_OFFSETS = tuple((dy, dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1))
_EDGES = ((0, -1), (0, 1), (-1, 0), (1, 0))  # west, east, north, south


def probed_stencil(
    operator: Callable[[jax.Array], jax.Array], shape: tuple[int, int], dtype, offsets=_OFFSETS
) -> jax.Array:
    """The entries of a linear `operator`'s 3 × 3 stencil at `offsets` (default all nine),
    ``(len(offsets), H, W)``, on ``(..., H, W)`` grids whose rows couple each pixel to its eight
    neighbours at most (no wrap-around): entry ``k`` at a pixel is its coupling to the neighbour
    at ``offsets[k]``, 0 beyond the grid.

    One application to the nine indicators of the pixels of each residue class modulo 3: each
    member of a class is the only one in any 3 × 3 window, so the pixel ``(i, j)`` reads its
    coupling to ``(i + dy, j + dx)`` in the probe of class ``((i + dy) mod 3, (j + dx) mod 3)``."""
    height, width = shape
    i = jax.lax.broadcasted_iota(jnp.int32, (height, 1), 0)
    j = jax.lax.broadcasted_iota(jnp.int32, (1, width), 1)
    classes = jnp.stack([((i % 3 == a) & (j % 3 == b)).astype(dtype) for a in range(3) for b in range(3)])
    probes = operator(classes)

    def pick(by_class, index, size, d):
        """The entry of the class ``(index + d) mod 3`` at each index, 0 where it is off the grid."""
        residue = (index + d) % 3
        picked = jnp.where(residue == 0, by_class[0], jnp.where(residue == 1, by_class[1], by_class[2]))
        return jnp.where((index + d >= 0) & (index + d < size), picked, 0)

    entries = []
    for dy, dx in offsets:
        by_column = [pick([probes[3 * a + b] for a in range(3)], i, height, dy) for b in range(3)]
        entries.append(pick(by_column, j, width, dx))
    return jnp.stack(entries)


def _shifted(x: jax.Array, dy: int, dx: int) -> jax.Array:
    """``x[..., i + dy, j + dx]`` at each pixel, 0 where that lies off the grid."""
    height, width = x.shape[-2:]
    padded = jnp.pad(x, [(0, 0)] * (x.ndim - 2) + [(1, 1), (1, 1)])
    return padded[..., 1 + dy : 1 + dy + height, 1 + dx : 1 + dx + width]


def _weighted_reads(weights, x: jax.Array, offsets) -> jax.Array:
    """``Σ_k w_k ⊙ S_k x``, ``S_k`` the shift to the neighbour at ``offsets[k]``."""
    terms = [w * _shifted(x, dy, dx) for w, (dy, dx) in zip(weights, offsets, strict=True)]
    return sum(terms[1:], terms[0])


def _placed(x: jax.Array, dy: int, dx: int, shape: tuple[int, ...]) -> jax.Array:
    """``y`` of `shape` (last two axes) with ``y[..., i + dy, j + dx] = x[..., i, j]``, cropped
    where that lies beyond `shape` and 0 where nothing lands."""
    lead = [(0, 0, 0)] * (x.ndim - 2)
    rows = (dy, shape[0] - x.shape[-2] - dy, 0)
    columns = (dx, shape[1] - x.shape[-1] - dx, 0)
    return jax.lax.pad(x, jnp.zeros((), x.dtype), [*lead, rows, columns])


def _interleaved(even_even, even_odd, odd_even, odd_odd, shape: tuple[int, int]) -> jax.Array:
    """The grid of `shape` whose points of each parity (row, column) are the four grids given,
    ``(..., ⌈H/2⌉ or ⌊H/2⌋, ⌈W/2⌉ or ⌊W/2⌋)``: one pass that writes each point once."""
    full = even_even.shape[-2:]
    parts = [_placed(part, 0, 0, full) for part in (even_odd, odd_even, odd_odd)]
    even = jnp.stack([even_even, parts[0]], axis=-1)
    odd = jnp.stack([parts[1], parts[2]], axis=-1)
    both = jnp.stack([even, odd], axis=-3)  # (..., H', 2, W', 2)
    grid = both.reshape(*both.shape[:-4], 2 * full[0], 2 * full[1])
    return grid[..., : shape[0], : shape[1]]


def _stored(x):
    """`x`, computed once and stored before it is read at shifts.

    Left to itself the compiler fuses each step into every shifted read of the next (the steps
    are cheap elementwise passes) and recomputes it there: nine times over for each stencil,
    compounded step by step, hundreds of times through a V-cycle. A conditional whose branch it
    cannot know is a boundary no fusion crosses (an optimization barrier only orders the
    schedule). The other branch, taken where the first entry is already NaN, gives NaN
    everywhere, as the cycle would soon after."""
    leaf = jax.tree.leaves(x)[0]
    unknown = jnp.isnan(leaf[(0,) * leaf.ndim])
    return jax.lax.cond(unknown, lambda y: jax.tree.map(lambda a: jnp.full_like(a, jnp.nan), y), lambda y: y, x)


def _transposed_grids(x):
    """The transpose of each grid of `x` (a tree of ``(H, W)`` arrays), as a pass of its own.

    Fused into the elementwise steps around it, a transpose reads or writes across the rows at
    every element: eight times the cost of the transpose alone and the steps alone (1024²)."""
    return _stored(jax.tree.map(lambda a: a.T, _stored(x)))


def _normalized(parts: list[jax.Array]) -> list[jax.Array]:
    """Non-negative parts scaled to sum to 1 (all 0 where they sum to 0)."""
    parts = [jnp.maximum(p, 0) for p in parts]
    total = sum(parts[1:], parts[0])
    safe = jnp.where(total > 0, total, 1)
    return [jnp.where(total > 0, p / safe, 0) for p in parts]


class Level(eqx.Module):
    """One level of the hierarchy: a weighted graph Laplacian on the grid's four-neighbour edges
    plus a diagonal, and the interpolation ``P`` from the next (coarser) level, whose points
    are this level's points of even row and column.

    The operator is ``(A x)_p = Σ_q c_pq (x_p − x_q) + g_p x_p`` over the neighbours ``q`` of
    ``p``: the conductances ``c`` of the edges to the east and south of each pixel (`east`,
    `south`, 0 off the grid) and the ground term ``g`` (a prior's weight; 1 at a pixel the
    operator leaves alone, outside a mask; `None` where it is 0 everywhere, so that no level
    restricts a grid of zeros).

    ``P = C E Z``: ``Z`` spaces the coarse values out onto the even points (0 between), ``E``
    fills each point between two of them (even row and odd column, or odd row and even column)
    from the two by its conductances to them, and ``C`` each point between four (odd row and
    column) from its four neighbours by its conductances to them. The weights are kept at the
    points they fill only, as grids of one parity: `edge_weights` are (west, east) at the even
    rows' odd columns, ``(⌈H/2⌉, ⌊W/2⌋)``, and (north, south) at the odd rows' even columns,
    ``(⌊H/2⌋, ⌈W/2⌉)``; `centre_weights` (west, east, north, south) at the odd rows' odd columns,
    ``(⌊H/2⌋, ⌊W/2⌋)``. So `prolong` and `restrict` read a quarter or half of the grid for each
    weight, where weights over the whole grid, 0 at the other points, cost a pass over all of it
    (at 1024² a restriction took 1.5 ms that way and 0.4 ms this).
    """

    east: jax.Array  # (H, W)
    south: jax.Array
    west: jax.Array  # the same conductances, read from the other end (stored, not shifted each time)
    north: jax.Array
    diagonal: jax.Array
    ground: jax.Array | None
    edge_weights: tuple[jax.Array, ...]
    centre_weights: tuple[jax.Array, ...]
    row_lines: Lines  # the smoother's line solves, factored (rows as the transpose's columns)
    column_lines: Lines

    @property
    def shape(self) -> tuple[int, int]:
        height, width = self.east.shape
        return height, width

    @property
    def coarse_shape(self) -> tuple[int, int]:
        height, width = self.shape
        return (height + 1) // 2, (width + 1) // 2

    @classmethod
    def of(cls, east: jax.Array, south: jax.Array, ground: jax.Array | None) -> Level:
        east, south, ground = _stored((east, south, ground))
        west, north = _shifted(east, 0, -1), _shifted(south, -1, 0)
        diagonal = east + west + south + north
        if ground is not None:
            diagonal = ground + diagonal
        between_columns = (west[0::2, 1::2], east[0::2, 1::2])  # (⌈H/2⌉, ⌊W/2⌋)
        between_rows = (north[1::2, 0::2], south[1::2, 0::2])  # (⌊H/2⌋, ⌈W/2⌉)
        edges = (*_normalized(list(between_columns)), *_normalized(list(between_rows)))
        centres = tuple(_normalized([side[1::2, 1::2] for side in (west, east, north, south)]))
        west, north, diagonal, edges, centres = _stored((west, north, diagonal, edges, centres))
        return cls(
            east,
            south,
            west,
            north,
            diagonal,
            ground,
            edges,
            centres,
            Lines.factor(*_transposed_grids((diagonal, east))),
            Lines.factor(diagonal, south),
        )

    def apply(self, x: jax.Array) -> jax.Array:
        """``A x`` for ``x`` ``(..., H, W)``."""
        x = _stored(x)
        return self.diagonal * x - _weighted_reads((self.west, self.east, self.north, self.south), x, _EDGES)

    def prolong(self, coarse: jax.Array) -> jax.Array:
        """``P c`` for coarse values ``(..., H', W')``, by the points of each parity."""
        height, width = self.shape
        half_height, half_width = height // 2, width // 2
        west, east, north, south = self.edge_weights
        c = coarse
        between_columns, between_rows = (c.shape[-2], half_width), (half_height, c.shape[-1])
        even_odd = west * _placed(c, 0, 0, between_columns) + east * _placed(c, 0, -1, between_columns)
        odd_even = north * _placed(c, 0, 0, between_rows) + south * _placed(c, -1, 0, between_rows)
        even_odd, odd_even = _stored((even_odd, odd_even))
        to_west, to_east, to_north, to_south = self.centre_weights
        quarter = (half_height, half_width)
        odd_odd = (
            to_west * _placed(odd_even, 0, 0, quarter)
            + to_east * _placed(odd_even, 0, -1, quarter)
            + to_north * _placed(even_odd, 0, 0, quarter)
            + to_south * _placed(even_odd, -1, 0, quarter)
        )
        return _interleaved(c, even_odd, odd_even, odd_odd, (height, width))

    def restrict(self, fine: jax.Array) -> jax.Array:
        """``Pᵀ r = Zᵀ Eᵀ Cᵀ r`` for fine values ``(..., H, W)``: `prolong`'s steps transposed."""
        fine = _stored(fine)
        even_even, even_odd = fine[..., 0::2, 0::2], fine[..., 0::2, 1::2]
        odd_even, odd_odd = fine[..., 1::2, 0::2], fine[..., 1::2, 1::2]
        to_west, to_east, to_north, to_south = self.centre_weights
        odd_even = odd_even + _placed(to_west * odd_odd, 0, 0, odd_even.shape[-2:])
        odd_even = odd_even + _placed(to_east * odd_odd, 0, 1, odd_even.shape[-2:])
        even_odd = even_odd + _placed(to_north * odd_odd, 0, 0, even_odd.shape[-2:])
        even_odd = even_odd + _placed(to_south * odd_odd, 1, 0, even_odd.shape[-2:])
        even_odd, odd_even = _stored((even_odd, odd_even))
        west, east, north, south = self.edge_weights
        coarse = even_even.shape[-2:]
        return (
            even_even
            + _placed(west * even_odd, 0, 0, coarse)
            + _placed(east * even_odd, 0, 1, coarse)
            + _placed(north * odd_even, 0, 0, coarse)
            + _placed(south * odd_even, 1, 0, coarse)
        )

    def smooth(self, x: jax.Array, rhs: jax.Array, axis: int) -> jax.Array:
        """One damped sweep of line relaxation along `axis` (−1: rows, −2: columns): each line
        solved exactly for its own couplings, the rest from `x`. (Point relaxation leaves a
        strip between two cuts, strongly joined along itself and weakly across, unsmoothed.)"""
        return x + DAMPING * self.line_solve(rhs - self.apply(x), axis)

    def line_solve(self, r: jax.Array, axis: int) -> jax.Array:
        """``T⁻¹ r``, ``T`` the operator's couplings along `axis` and its diagonal."""
        if axis == -1:  # the lines are rows: solved as the columns of the transpose
            return _transposed_grids(self.row_lines.solve(_transposed_grids(r)))
        return self.column_lines.solve(r)

    def coarse(self) -> Level:
        """The next level: each coarse edge the two fine edges it spans in series, in parallel
        with half of each of the two such paths one row (column) either side, which it shares
        with the next coarse edge; the ground terms restricted (``Pᵀ g``)."""

        def along_rows(conductance):
            """Coarse conductances to the east from fine ones, ``(H, W) → (H', W')``."""
            height, width = conductance.shape
            coarse_height, coarse_width = (height + 1) // 2, (width + 1) // 2
            pairs = (width - 1) // 2
            spans = _series(conductance[:, 0 : 2 * pairs : 2], conductance[:, 1 : 2 * pairs : 2])
            spans = jnp.pad(spans, ((0, 2 * coarse_height - spans.shape[0]), (0, coarse_width - pairs)))
            on_row, between = spans[0::2], spans[1::2]
            return on_row + 0.5 * (between + _shifted(between, -1, 0))

        east = along_rows(self.east)
        south = _transposed_grids(along_rows(_transposed_grids(self.south)))
        return Level.of(east, south, None if self.ground is None else self.restrict(self.ground))


class Lines(eqx.Module):
    """The columns of a grid as independent tridiagonal systems, symmetric and diagonally
    dominant, factored for the Thomas algorithm: ``T x = r`` with diagonal ``d`` and couplings
    ``−c`` between each row and the next, solved for all columns at once, row by row.

    A pivot is kept at least `PIVOT_FLOOR` times its diagonal: a column no other joins (a strip
    of a mask one pixel wide) is singular on its own, and the floor solves ``T + δ`` instead,
    still symmetric."""

    lower: jax.Array  # (H, W): the coupling of each row to the one before (0 on the first)
    ratio: jax.Array  # the eliminated coupling to the next row, over the pivot
    inverse_pivot: jax.Array

    @classmethod
    def factor(cls, diagonal: jax.Array, coupling: jax.Array) -> Lines:
        """`coupling` ``c`` ``(H, W)``: to the next row (0 on the last)."""
        diagonal = jnp.where(diagonal > 0, diagonal, 1)  # a pixel no equation reads
        upper = -coupling
        lower = -_shifted(coupling, -1, 0)

        def eliminate(ratio_before, row):
            d, below, above = row
            pivot = jnp.maximum(d - below * ratio_before, PIVOT_FLOOR * d)
            inverse = 1 / pivot
            return above * inverse, (above * inverse, inverse)

        _, (ratio, inverse_pivot) = jax.lax.scan(eliminate, jnp.zeros_like(diagonal[0]), (diagonal, lower, upper))
        return cls(lower, ratio, inverse_pivot)

    def solve(self, r: jax.Array) -> jax.Array:
        def forward(before, row):
            ri, below, inverse = row
            y = (ri - below * before) * inverse
            return y, y

        def backward(after, row):
            yi, ratio = row
            x = yi - ratio * after
            return x, x

        zero = jnp.zeros_like(r[0])
        _, y = jax.lax.scan(forward, zero, (r, self.lower, self.inverse_pivot))
        _, x = jax.lax.scan(backward, zero, (y, self.ratio), reverse=True)
        return x


def _series(a: jax.Array, b: jax.Array) -> jax.Array:
    """The conductance of two edges in series, ``a b / (a + b)`` (0 if either is 0)."""
    total = a + b
    return jnp.where(total > 0, a * b / jnp.where(total > 0, total, 1), 0)


#: The stencil entries of a 5-point operator, in the order `laplacian_parts` reads them.
FIVE_POINTS = ((0, 0), (-1, 0), (0, -1), (0, 1), (1, 0))


def laplacian_parts(stencil: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """The conductances to the east and south and the ground term of a symmetric 5-point
    stencil ``(5, H, W)`` at `FIVE_POINTS` (`probed_stencil`), whose off-diagonal entries are
    ``−c``."""
    centre, north, west, east, south = stencil
    return -east, -south, centre + north + west + east + south


class VCycle(eqx.Module):
    """One symmetric V-cycle of black-box multigrid: a symmetric positive definite approximation
    of the inverse of ``A + G``, ``A`` the operator of the finest level and ``G`` the gauge,
    which only the coarsest level's exact solve carries."""

    levels: tuple[Level, ...]
    coarsest_inverse: jax.Array  # (points, points)

    @classmethod
    def build(
        cls,
        operator: Callable[[jax.Array], jax.Array],
        shape: tuple[int, int],
        dtype,
        gauge: tuple[jax.Array, jax.Array] | None = None,
    ) -> VCycle:
        """The hierarchy of `operator`, a weighted graph Laplacian on the four-neighbour edges
        plus a non-negative diagonal (one-sided differences without wrap-around: the weighted
        normal operator, masks and priors included), applied to ``(..., H, W)`` grids of
        `shape`. `gauge` is ``(U, s)``: component indicators ``(count, H, W)`` and strengths
        ``(count,)``, the caller's operator being ``A + Σ_c s_c u_c u_cᵀ``. Nothing here is
        differentiated: the cycle only decides how fast conjugate gradients converge."""
        stencil = probed_stencil(operator, shape, dtype, FIVE_POINTS)
        return cls.of_laplacian(*laplacian_parts(stencil), gauge=gauge)

    @classmethod
    def of_laplacian(
        cls,
        east: jax.Array,
        south: jax.Array,
        ground: jax.Array | None,
        gauge: tuple[jax.Array, jax.Array] | None = None,
    ) -> VCycle:
        """The hierarchy of the weighted graph Laplacian whose conductances to the east and south
        and ground terms are `east`, `south` and `ground` ``(H, W)`` (`Level`; `None` for none),
        with `gauge` as in `build`: what `build` probes, given."""
        east, south, ground = jax.lax.stop_gradient((east, south, ground))
        levels = [Level.of(east, south, ground)]
        while levels[-1].shape[0] * levels[-1].shape[1] > COARSEST_POINTS:
            levels.append(levels[-1].coarse())
        coarsest = levels.pop()
        matrix = _dense(coarsest)
        if gauge is not None:
            restricted, strengths = jax.lax.stop_gradient(gauge)
            for level in levels:
                restricted = level.restrict(restricted)
            vectors = restricted.reshape(restricted.shape[0], -1)
            matrix = matrix + (vectors.T * strengths) @ vectors
        return cls(tuple(levels), _dense_inverse(matrix))

    def __call__(self, r: jax.Array) -> jax.Array:
        """``M r``, one cycle from 0 for the residual `r` ``(H, W)``."""
        return self._cycle(0, r)

    def _cycle(self, depth: int, rhs: jax.Array) -> jax.Array:
        if depth == len(self.levels):
            return (self.coarsest_inverse @ rhs.reshape(-1)).reshape(rhs.shape)
        level = self.levels[depth]
        x = DAMPING * level.line_solve(rhs, -1)  # the first sweep, from 0
        x = level.smooth(x, rhs, -2)
        residual = rhs - level.apply(x)
        x = x + level.prolong(self._cycle(depth + 1, level.restrict(residual)))
        x = level.smooth(x, rhs, -2)
        return level.smooth(x, rhs, -1)


def _dense(level: Level) -> jax.Array:
    """The matrix of a level's operator (a small grid)."""
    height, width = level.shape
    points = height * width
    index = np.arange(points).reshape(height, width)
    matrix = jnp.zeros((points, points), level.east.dtype).at[index.ravel(), index.ravel()].set(level.diagonal.ravel())
    for conductance, neighbour in ((level.east[:, :-1], index[:, 1:]), (level.south[:-1, :], index[1:, :])):
        here = index[: neighbour.shape[0], : neighbour.shape[1]].ravel()
        matrix = matrix.at[here, neighbour.ravel()].add(-conductance.ravel())
        matrix = matrix.at[neighbour.ravel(), here].add(-conductance.ravel())
    return matrix


def _dense_inverse(matrix: jax.Array) -> jax.Array:
    """The pseudo-inverse of a symmetric matrix (its symmetric part), by its eigenvectors,
    leaving out eigenvalues within rounding of 0 only: a cut's modes lie a weight floor (5e-5)
    below the largest, and must be kept."""
    symmetric = (matrix + matrix.T) / 2
    values, vectors = jnp.linalg.eigh(symmetric)
    cutoff = 10 * jnp.finfo(matrix.dtype).eps * jnp.max(jnp.abs(values))
    inverse_values = jnp.where(values > cutoff, 1 / jnp.where(values > cutoff, values, 1), 0)
    inverse = (vectors * inverse_values) @ vectors.T
    return (inverse + inverse.T) / 2
