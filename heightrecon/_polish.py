"""Heights moved one at a time to where they give back more of a map's codes.

Under every operator but the spectral derivative a slope reads a few heights: two under one-sided
and centred differences (`heightrecon._feasible`), six under the smoothed operators (Sobel's,
Scharr's, Prewitt's). So a height moves the codes of a few pixels only: those whose slope
equations read it. Heights that share no such pixel can be moved at once, each for its own pixels
alone, and the heights are split into classes of such heights (`height_classes`).

A sweep visits the classes in turn. For each height of a class it tries a few moves, all at once
over the class: the nearest and the middle point of the moves that keep each of its equations in
its cell read at the current slopes (`heightrecon._feasible.slope_intervals`), and the same for
all its equations together. A move is taken where it gives back more of the height's pixels'
codes than it loses, counted by re-encoding them, so a sweep never re-encodes fewer pixels: the
reading of the cells only proposes, and the codes decide. Where the difference constraints of
every pixel together have no solution at the slopes they are read at, this still moves the heights
whose own pixels have one; and it moves the heights of the smoothed operators, whose slopes are no
differences of two heights and have no such constraints.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from ._cells import Cells, counted_pixels, reencodes
from ._discretization import GRAPH_SCHEMES, SMOOTHING, Discretization, Rounding
from ._feasible import difference_constraints, slope_intervals
from ._gradient import gradient, image_stencils, smoothings


@dataclasses.dataclass(frozen=True)
class HeightClasses:
    """How the heights of a grid move its slopes and codes, over flat indices, each table a row
    per height.

    - `equations`, `coefficients` ``(H·W, slots)``: a height's slope equations (flat ``(p, q)``
      indices) and the change of each per unit of the height, 0 where a row has fewer.
    - `readers` ``(H·W, most)``: the pixels whose codes read a height, ``H·W`` where a row has fewer.
    - `member` ``(H·W, classes)``: the height of each class that a pixel's codes read, ``H·W``
      where they read none.
    - `colour`: each height's class; no pixel reads two heights of a class.

    Indices are int32; the tables hold 16–26 entries a height under one-sided and centred
    differences, 48–73 under the smoothed operators (the most at a free boundary).
    """

    equations: np.ndarray
    coefficients: np.ndarray
    readers: np.ndarray
    member: np.ndarray
    colour: np.ndarray

    @property
    def classes(self) -> int:
        return self.member.shape[1]


@functools.lru_cache(maxsize=8)
def height_classes(disc: Discretization, shape: tuple[int, int]) -> HeightClasses:
    """The incidence of heights, equations and pixels of `disc` on `shape` (without a mask: under
    one, its pixels are a subset, and the classes still hold), and classes of heights that share
    no pixel (`_colouring`). Every scheme but the spectral derivative, whose slopes read whole
    lines."""
    if disc.scheme in GRAPH_SCHEMES:
        equation, a, b, c = difference_constraints(disc, shape, None)
        equation, height, coefficient = np.tile(equation, 2), np.concatenate([a, b]), np.concatenate([c, -c])
    elif disc.scheme in SMOOTHING:
        equation, height, coefficient = _smoothed_dependence(disc, shape)
    else:
        raise ValueError(f"single-height moves need a local operator, not {disc.scheme!r}.")
    size = shape[0] * shape[1]
    order = np.argsort(height, kind="stable")
    height, equation, coefficient = height[order], equation[order], coefficient[order]
    pairs = np.sort((equation % size).astype(np.int64) * size + height)
    pairs = pairs[np.concatenate([[True], pairs[1:] != pairs[:-1]])]  # unique, without hashing
    pixel, reader_of = np.divmod(pairs, size)
    by_height = np.argsort(reader_of, kind="stable")
    readers = _table(reader_of[by_height], pixel[by_height], size, size)
    colour = _colouring(_table(pixel, reader_of, size, -1), readers, shape).astype(np.int32)
    member = np.full((size, int(colour.max()) + 1), size, np.int32)
    member[pixel, colour[reader_of]] = reader_of
    classes = HeightClasses(
        equations=_table(height, equation, size, 0),
        coefficients=_table(height, coefficient, size, 0.0),
        readers=readers,
        member=member,
        colour=colour,
    )
    for array in dataclasses.astuple(classes):
        array.setflags(write=False)
    return classes


def _smoothed_dependence(disc: Discretization, shape: tuple[int, int]):
    """``(equation, height, coefficient)`` of a smoothed operator (`SMOOTHING`): ``p = σx S_y h
    D_xᵀ`` and ``q = σy D_y h S_xᵀ``, its one-axis difference and smoothing matrices taken from
    the forward model's tables with its boundary rule and fill, each entry once (repeated pairs
    summed, zeros dropped)."""
    height_, width = shape
    st_x, st_y = image_stencils(disc, shape)
    sm_x, sm_y = smoothings(disc, shape)
    sx, sy = disc.scale
    parts = []
    for scale, smoothing, difference, along_rows in ((sx, sm_y, st_x, True), (sy, sm_x, st_y, False)):
        s_rows, s_cols, s_vals = smoothing.entries(filled=True)
        d_rows, d_cols, d_vals = difference.entries(filled=True)
        if along_rows:  # p[i, j] = Σ S_y[i, i'] D_x[j, j'] h[i', j']
            pixel = s_rows[:, None] * width + d_rows[None, :]
            height = s_cols[:, None] * width + d_cols[None, :]
            offset = 0
        else:  # q[i, j] = Σ D_y[i, i'] S_x[j, j'] h[i', j']
            pixel = d_rows[:, None] * width + s_rows[None, :]
            height = d_cols[:, None] * width + s_cols[None, :]
            offset = height_ * width
        value = scale * (s_vals[:, None] * d_vals[None, :] if along_rows else d_vals[:, None] * s_vals[None, :])
        parts.append(((pixel + offset).ravel(), height.ravel(), value.ravel()))
    equation, height, value = (np.concatenate(x) for x in zip(*parts, strict=True))
    key = equation.astype(np.int64) * (height_ * width) + height
    order = np.argsort(key, kind="stable")
    key, value = key[order], value[order]
    first = np.concatenate([[True], key[1:] != key[:-1]])
    summed = np.add.reduceat(value, np.flatnonzero(first))
    key = key[first]
    keep = summed != 0
    equation, height = np.divmod(key[keep], height_ * width)
    return equation, height, summed[keep]


def _table(rows: np.ndarray, values: np.ndarray, size: int, fill) -> np.ndarray:
    """`values` laid out by their `rows` (sorted) as a table ``(size, most)``, padded with `fill`."""
    start = np.searchsorted(rows, np.arange(size + 1))
    dtype = np.int32 if np.asarray(values).dtype.kind in "iu" else np.asarray(values).dtype
    table = np.full((size, max(int(np.diff(start).max()), 1)), fill, dtype)
    table[rows, np.arange(rows.size) - start[rows]] = values
    return table


def _clashing(pixel_heights: np.ndarray, colour: np.ndarray) -> np.ndarray:
    """The heights that share a pixel (a row of `pixel_heights`, padded with -1) with another
    height of their class."""
    colours = np.where(pixel_heights >= 0, colour[pixel_heights], -1 - np.arange(pixel_heights.shape[1]))
    clash = np.zeros(colour.size, bool)
    for i in range(pixel_heights.shape[1]):
        for j in range(i + 1, pixel_heights.shape[1]):
            same = colours[:, i] == colours[:, j]
            clash[pixel_heights[same, i]] = True
            clash[pixel_heights[same, j]] = True
    return clash


def _colouring(pixel_heights: np.ndarray, height_pixels: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Classes of heights no pixel reads two of: of the colourings ``(α row + column) mod m``
    without a clash inside the map, the one that needs the fewest classes once its clashes near
    the edges (the wrap-around seams and boundary rules) are each given the first class they do
    not clash in. Inside the map every pixel reads its heights alike and a colouring repeats
    every ``m`` samples, so a window of ``m + 4`` samples a side there tells a clash anywhere
    inside; only the edges' pixels are then read."""
    size = shape[0] * shape[1]
    rows, columns = np.divmod(np.arange(size), shape[1])
    edge = np.minimum(np.minimum(rows, shape[0] - 1 - rows), np.minimum(columns, shape[1] - 1 - columns)) < EDGE_REACH
    best = None
    for classes in range(2, MOST_CLASSES + 1):
        if best is not None and classes >= int(best.max()) + 1:
            break
        end = EDGE_REACH + classes + 4
        window = ~edge & (rows < end) & (columns < end)
        if (rows[~edge].max(initial=-1) < end - 1) or (columns[~edge].max(initial=-1) < end - 1):
            window = ~edge  # a small map: all of its inside
        for alpha in range(classes):
            colour = (alpha * rows + columns) % classes
            if _clashing(pixel_heights[window], colour).any():
                continue
            clash = np.flatnonzero(_clashing(pixel_heights[edge], colour))
            colour = _repaired(colour, clash, pixel_heights, height_pixels)
            if best is None or colour.max() < best.max():
                best = colour
    if best is None:  # no colouring without clashes inside: every height from scratch
        best = _repaired(np.zeros(size, np.int64), np.arange(size), pixel_heights, height_pixels)
    return best


#: Pixels nearer an edge than this read their heights by the boundary rule (its ghosts and
#: copies reach two samples in, and a free boundary's copy one more).
EDGE_REACH = 4

#: The most classes a colouring ``(α row + column) mod m`` is tried with: 9 separate the heights a
#: 3×3 smoothed operator's pixels read.
MOST_CLASSES = 12


def _repaired(colour, clashing, pixel_heights, height_pixels) -> np.ndarray:
    """`colour` with each of the `clashing` heights, one at a time, moved to the first class in
    which no height shares a pixel with it."""
    colour = colour.copy()
    colour[clashing] = -1
    for node in clashing:
        pixels = height_pixels[node]
        neighbours = pixel_heights[pixels[pixels < colour.size]].ravel()
        taken = set(colour[neighbours[(neighbours >= 0) & (neighbours != node)]].tolist())
        colour[node] = next(k for k in range(len(taken) + 1) if k not in taken)
    return colour


def polish(
    h: jax.Array,
    codes: jax.Array,
    cells: Cells,
    disc: Discretization,
    mask: np.ndarray | None,
    bits: int,
    rounding: Rounding,
    *,
    max_sweeps: int,
) -> jax.Array:
    """Heights `h` ``(H, W)`` with single heights moved where that re-encodes more of `codes`
    ``(H, W, 3)``, sweep by sweep until a sweep moves none or after `max_sweeps`; never fewer
    pixels re-encode than from `h` (under a `mask`, of the pixels it counts). The moves proposed
    are read from `cells` (see the module)."""
    shape = (h.shape[-2], h.shape[-1])
    size = shape[0] * shape[1]
    classes = height_classes(disc, shape)
    counted = counted_pixels(disc, shape, mask)
    dtype = h.dtype
    equations, present = classes.equations, classes.coefficients != 0
    coefficients = jnp.asarray(np.where(present, classes.coefficients, 1), dtype)
    colour, member, slots = jnp.asarray(classes.colour), jnp.asarray(classes.member), classes.equations.shape[1]

    def given_back(x):
        exact = reencodes(x, codes, disc, bits, rounding)
        if counted is not None:
            exact &= counted
        return exact.ravel().astype(jnp.int32)

    def moves(x):
        """Each height's moves that keep each of its equations in its cell, ``(low, high)`` of
        shape ``(H·W, slots)``: empty where ``low > high``, unbounded where a row has no equation."""
        p, q = gradient(x, disc, fill=True)
        slopes = jnp.concatenate([p.ravel(), q.ravel()])[equations]
        low, high = slope_intervals(p, q, cells, disc.normal_sign)
        low, high = (low[equations] - slopes) / coefficients, (high[equations] - slopes) / coefficients
        low, high = jnp.where(coefficients > 0, low, high), jnp.where(coefficients > 0, high, low)
        return jnp.where(present, low, -jnp.inf), jnp.where(present, high, jnp.inf)

    def visit(k, state):
        """Class `k`'s heights, each moved by its best trial move where that gains codes."""
        x, exact, moved = state
        low, high = moves(x)
        common_low, common_high = jnp.max(low, axis=1), jnp.min(high, axis=1)
        members = colour == k

        def trial(j):
            """Move `j`: the nearest and middle of all equations' common moves, then of each one's."""
            low_j, high_j = low[:, (j - 2) // 2], high[:, (j - 2) // 2]
            alone = jnp.where(j % 2 == 0, jnp.clip(0, low_j, high_j), (low_j + high_j) / 2)
            common = jnp.where(j == 0, jnp.clip(0, common_low, common_high), (common_low + common_high) / 2)
            step = jnp.where(j < 2, jnp.where(common_low <= common_high, common, jnp.nan), alone)
            step = jnp.where((j >= 2) & (low_j > high_j), jnp.nan, step)
            return jnp.where(members & jnp.isfinite(step), step, 0)

        def best(carry, j):
            gain_so_far, step_so_far, exact_so_far = carry
            step = trial(j)
            again = given_back(x + step.reshape(shape))
            change = jnp.append(again - exact, 0)
            # A member's own pixels only: the others' pixels also see the members' moves.
            gain = jnp.where(members, jnp.sum(change[classes.readers], axis=1, dtype=jnp.int32), 0)
            better = gain > gain_so_far
            # A pixel's codes read one member of the class at most, and move with its move alone.
            taken = jnp.append(better, False)[member[:, k]]
            carry = jnp.where(better, gain, gain_so_far), jnp.where(better, step, step_so_far)
            return (*carry, jnp.where(taken, again, exact_so_far)), None

        start = (jnp.zeros(size, jnp.int32), jnp.zeros(size, dtype), exact)
        (gain, step, exact), _ = jax.lax.scan(best, start, jnp.arange(2 + 2 * slots))
        return x + step.reshape(shape), exact, moved | jnp.any(gain > 0)

    def sweep(state):
        k, x, exact, _ = state
        x, exact, moved = jax.lax.fori_loop(0, classes.classes, visit, (x, exact, jnp.asarray(False)))
        return k + 1, x, exact, moved

    def going(state):
        k, _, _, moved = state
        return moved & (k < max_sweeps)

    start = (jnp.asarray(0), h, given_back(h), jnp.asarray(True))
    _, h, _, _ = jax.lax.while_loop(going, sweep, start)
    return h
