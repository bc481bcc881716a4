"""Heights whose slopes lie in given intervals, found as the difference constraints they are.

Under one-sided and centred differences, with every boundary rule of Section 2.4, each slope is a
multiple of a difference of two heights, ``c (h[a] − h[b])`` (`Stencil1D`; where a free boundary
leaves a pixel no equation, the forward model shows its neighbour's, the same pair). An interval
``L ≤ slope ≤ U`` is therefore a pair of difference constraints, and a set of them has a solution
exactly when the constraint graph (an edge ``b → a`` of length ``U / c`` for ``h[a] − h[b] ≤ U / c``)
has no negative cycle. From heights ``h₀`` the correction ``δ ≤ 0`` that makes ``h₀ + δ``
feasible and is greatest is the shortest-path distance from a source joined to every pixel at
length 0, with each edge shortened by the difference ``h₀`` already has (Bellman–Ford): edges
``h₀`` meets have non-negative length, so only pixels that some unmet constraint reaches move.
The greatest feasible ``δ ≥ 0`` is the same in the reversed graph, and since the feasible set is
convex, their mean is feasible too, and moves the heights half as far.

A sweep runs the edges along image lines first, each line in one pass from end to end (the
regular run of every rule), then each edge no line runs (the wrap-around and boundary edges) once:
a correction then crosses a run of tight constraints along a line in one sweep, not one sample a
sweep. On rounded 8-bit maps at 512² the relaxations converged in 2–50 such sweeps; plain sweeps
took 200–500.

A code's cell is not a box of slopes (`heightrecon._cells`): each slab is bent by the other slope,
and the third code cuts an annulus. Both are read at the current slopes: the bend as it is, the
annulus on the slope that carries the radius (the larger of the two), where that leaves its slab an
interval. The relaxation is then run again from the new slopes, whose bends have moved by a small
part of a cell.

Read at slopes far from a cell, the bend can move a slab off the slopes every re-encoding height
has, and the constraints then have no solution. Each cell's bounding box (`bounding_intervals`)
holds all of its slopes, so every such height meets the boxes: where the first reading fails, the
boxes are met first and the readings start again from there (on the vase's rounded 8-bit map,
centred differences under wrap-around at 512², this took the share that re-encodes from 97.65 %
to over 99.99 %).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from ._cells import Cells, bent_slab
from ._discretization import GRAPH_SCHEMES, Discretization
from ._gradient import gradient, image_stencils, valid_mask


@functools.lru_cache(maxsize=64)
def _difference_pairs(disc: Discretization, shape: tuple[int, int]) -> tuple[np.ndarray, ...]:
    """For each slope equation of every pixel, x equations then y: the flat pixel index whose cell
    holds it, the pair ``(a, b)`` of flat height indices and ``c``, with slope ``c (h[a] − h[b])``."""
    height, width = shape
    st_x, st_y = image_stencils(disc, shape)
    sx, sy = disc.scale
    rows, cols = np.meshgrid(np.arange(height), np.arange(width), indexing="ij")
    shown_x = np.where(st_x.valid, np.arange(width), st_x.fill)[cols]
    shown_y = np.where(st_y.valid, np.arange(height), st_y.fill)[rows]
    pixel = (rows * width + cols).ravel()
    a = np.concatenate([(rows * width + st_x.plus[shown_x]).ravel(), (st_y.plus[shown_y] * width + cols).ravel()])
    b = np.concatenate([(rows * width + st_x.minus[shown_x]).ravel(), (st_y.minus[shown_y] * width + cols).ravel()])
    c = np.concatenate([sx * st_x.coef[shown_x].ravel(), sy * st_y.coef[shown_y].ravel()])
    arrays = (np.concatenate([pixel, pixel]), a, b, c)
    for array in arrays:
        array.setflags(write=False)
    return arrays


def difference_constraints(disc: Discretization, shape: tuple[int, int], mask: np.ndarray | None):
    """The slope equations that constrain heights, as ``(equation, a, b, c)``: `equation` indexes
    the flat ``(p, q)`` pair of slopes (``p`` first), and ``c (h[a] − h[b])`` is that slope. A pair
    with ``a = b`` is a constant slope (a duplicated edge) and no constraint; under a mask only the
    equations of pixels whose both equations count (`counted_pixels`) are kept."""
    if disc.scheme not in GRAPH_SCHEMES:
        raise ValueError(f"difference constraints exist for one-sided and centred differences, not {disc.scheme!r}.")
    pixel, a, b, c = _difference_pairs(disc, tuple(shape))
    size = shape[0] * shape[1]
    equation = pixel + np.repeat([0, size], size)
    keep = a != b
    if mask is not None:
        valid_x, valid_y = valid_mask(disc, shape, mask)
        keep &= np.tile((valid_x & valid_y).ravel(), 2)
    return equation[keep], a[keep], b[keep], c[keep]


def slope_intervals(p: jax.Array, q: jax.Array, cells: Cells, sign: float) -> tuple[jax.Array, jax.Array]:
    """Each pixel's interval of ``p`` at its current ``q`` and of ``q`` at its current ``p``, as
    ``(low, high)`` over the flat ``(p, q)`` pair: the cell's slab bent at the other slope, and its
    annulus on the slope of the larger magnitude where the slab keeps an interval."""
    lows, highs = [], []
    for value, other, slab in ((p, q, cells.slab_x), (q, p, cells.slab_y)):
        t, u = sign * value, sign * other  # the cell's own frame (see `Cells`)
        low, high = bent_slab(slab, u)
        inner = jnp.sqrt(jnp.maximum(cells.radius_low**2 - u * u, 0))
        outer = jnp.sqrt(jnp.maximum(cells.radius_high**2 - u * u, 0))
        positive = jnp.where(low >= 0, True, jnp.where(high <= 0, False, t >= 0))
        ring_low = jnp.where(positive, jnp.maximum(low, inner), jnp.maximum(low, -outer))
        ring_high = jnp.where(positive, jnp.minimum(high, outer), jnp.minimum(high, -inner))
        carries = (jnp.abs(t) >= jnp.abs(u)) & (ring_low <= ring_high)
        low, high = jnp.where(carries, ring_low, low), jnp.where(carries, ring_high, high)
        if sign < 0:
            low, high = -high, -low
        lows.append(low.ravel())
        highs.append(high.ravel())
    return jnp.concatenate(lows), jnp.concatenate(highs)


def _line_families(source: np.ndarray, target: np.ndarray, shape: tuple[int, int]) -> list[tuple]:
    """The edges that run along image lines, by family ``(edges, axis, stride, first, last)``: from
    each pixel to the one `stride` samples on (negative: back) along `axis` (-1 rows, -2 columns),
    kept where every line has them from the same `first` to the same `last` position along it
    (counted in the family's own direction), as a rule's regular run has them. The wrap-around and
    boundary edges, and families a mask breaks up, are left to the sweeps."""
    height, width = shape
    families = []
    row_s, col_s = np.divmod(source, width)
    row_t, col_t = np.divmod(target, width)
    for stride in (1, -1, 2, -2):
        for axis, lines, along, along_t, length in (
            (-1, row_s, col_s, col_t, width),
            (-2, col_s, row_s, row_t, height),
        ):
            other_t = row_t if axis == -1 else col_t
            edges = np.flatnonzero((lines == other_t) & (along_t - along == stride))
            if not edges.size:
                continue
            positions = along[edges] if stride > 0 else length - 1 - along[edges]
            first, last = int(positions.min()), int(positions.max())
            count = height if axis == -1 else width
            # A free boundary shows a pair twice: once is enough.
            if np.unique(lines[edges] * length + positions).size == count * (last - first + 1):
                families.append((edges, axis, stride, first, last))
    return families


def _scan_lines(delta: jax.Array, lengths: jax.Array, axis: int, stride: int, first: int, last: int) -> jax.Array:
    """Every path along the lines of one family in one pass: on a line whose samples ``t``
    (`stride` apart) are joined by edges of lengths ``a[t]``, ``x[t] = min(delta[t], x[t − 1] +
    a[t − 1])`` from the first sample to the last, all lines at once. `lengths` ``(H, W)`` holds
    each pixel's edge, and the family's edges start at positions `first` to `last` along each
    line."""
    if axis == -2:
        return _scan_lines(delta.T, lengths.T, -1, stride, first, last).T
    if stride < 0:
        return _scan_lines(delta[:, ::-1], lengths[:, ::-1], -1, -stride, first, last)[:, ::-1]
    # Each line is read as `stride` interleaved lines (the residues), side by side: the array
    # reshaped so that a residue is its last axis, and the scan walks the positions along each.
    # Edges outside `first` to `last` are of infinite length, so the samples they would reach keep
    # their value. (Strided slices and updates of the residues one by one cost the CPU backend
    # ten times the scan itself.)
    height, width = delta.shape
    positions = np.arange(width)
    steps = jnp.where((positions >= first) & (positions <= last), lengths, jnp.inf)
    pad = -width % stride

    def by_position(x):  # (H, W) to (W / stride, H, stride): position, line, residue
        return jnp.moveaxis(jnp.pad(x, ((0, 0), (0, pad)), constant_values=jnp.inf).reshape(height, -1, stride), 1, 0)

    samples, edges = by_position(delta), by_position(steps)

    def walk(x, sample_and_step):
        sample, step = sample_and_step
        x = jnp.minimum(sample, x + step)
        return x, x

    _, rest = jax.lax.scan(walk, samples[0], (samples[1:], edges[:-1]))
    walked = jnp.concatenate([samples[:1], rest])
    delta = jnp.moveaxis(walked, 0, 1).reshape(height, width + pad)[:, :width]
    return delta


def _relax(delta: jax.Array, source: np.ndarray, target: np.ndarray, length: jax.Array, shape, max_sweeps: int):
    """Bellman–Ford from `delta`: ``delta[target] ← min(delta[target], delta[source] + length)``
    until nothing changes (converged) or `max_sweeps` sweeps. Each sweep runs the paths along
    image lines whole (`_scan_lines`), so a correction crosses a map in a sweep, not one sample a
    sweep, and then the edges no line runs."""
    lines = _line_families(source, target, shape)
    families = [
        (
            jnp.full(delta.shape, jnp.inf, length.dtype).at[source[edges]].min(length[edges]).reshape(shape),
            family,
        )
        for edges, *family in lines
    ]
    # The edges no family runs (the wrap-around and boundary edges, and those a mask breaks up)
    # are relaxed one by one; a sweep that changes nothing has then met every edge.
    scanned = np.zeros(source.size, bool)
    for edges, *_ in lines:
        scanned[edges] = True
    rest = np.flatnonzero(~scanned)
    sources, targets, rest_length = jnp.asarray(source[rest]), jnp.asarray(target[rest]), length[rest]

    def sweep(state):
        k, before, _ = state
        delta = before.reshape(shape)
        for lengths, family in families:
            delta = _scan_lines(delta, lengths, *family)
        delta = delta.ravel()
        if rest.size:
            delta = delta.at[targets].min(delta[sources] + rest_length)
        return k + 1, delta, jnp.any(delta < before)

    def going(state):
        k, _, changed = state
        return changed & (k < max_sweeps)

    k, delta, changed = jax.lax.while_loop(going, sweep, (jnp.asarray(0), delta, jnp.asarray(True)))
    return delta, ~changed, k


def within_intervals(
    h: jax.Array, low: jax.Array, high: jax.Array, disc: Discretization, mask: np.ndarray | None, *, max_sweeps: int
) -> tuple[jax.Array, jax.Array]:
    """Heights near `h` ``(H, W)`` whose slopes (`gradient` with the boundary's fill) lie in
    ``[low, high]``, given over the flat ``(p, q)`` pair: the mean of the greatest correction
    below 0 and the least above it, and whether both relaxations converged (a negative cycle, or
    more than `max_sweeps` sweeps, leaves it False and the heights unreliable)."""
    shape = (h.shape[-2], h.shape[-1])
    equation, a, b, c = difference_constraints(disc, shape, mask)
    flat = h.ravel()
    scale = c.astype(h.dtype)
    low, high = low[equation] / scale, high[equation] / scale
    low, high = jnp.minimum(low, high), jnp.maximum(low, high)  # c < 0 swaps the ends
    difference = flat[a] - flat[b]
    # h[a] − h[b] ≤ high: an edge b → a of length high − difference; h[b] − h[a] ≤ −low: a → b.
    source, target = np.concatenate([b, a]), np.concatenate([a, b])
    # The reversed graph, whose relaxation gives -δ, has the same edges with the two directions'
    # lengths exchanged: one relaxation, compiled once, runs for each in turn, the second only
    # where the first converged (the constraints have a solution at all).
    lengths = jnp.stack(
        [jnp.concatenate([high - difference, difference - low]), jnp.concatenate([difference - low, high - difference])]
    )

    def relaxed(state):
        k, corrections, _ = state
        delta, converged, _ = _relax(jnp.zeros_like(flat), source, target, lengths[k], shape, max_sweeps)
        return k + 1, corrections.at[k].set(delta), converged

    def going(state):
        k, _, converged = state
        return (k < 2) & converged

    start = (jnp.asarray(0), jnp.zeros((2, flat.size), flat.dtype), jnp.asarray(True))
    k, (down, up), converged = jax.lax.while_loop(going, relaxed, start)
    converged = converged & (k == 2)
    moved = jnp.where(converged, flat + (down - up) / 2, flat)
    return moved.reshape(shape), converged


def bounding_intervals(cells: Cells, sign: float) -> tuple[jax.Array, jax.Array]:
    """Each pixel's interval of ``p`` and of ``q`` over its whole cell (its bounding box), as
    ``(low, high)`` over the flat ``(p, q)`` pair.

    In the normal's components a cell is the rectangle ``N0 ∈ [a, b]``, ``N1 ∈ [c, d]`` cut by the
    annulus ``N0² + N1² = 1 − N2² ∈ [ρ_low², ρ_high²]``. Its slope ``t = N0 / N2`` grows with
    ``N0`` everywhere, so it is extreme on the region's boundary; along a side ``N0 = const`` its
    magnitude grows with ``N1²``, and along a side ``N1 = const`` or an arc it grows with ``N0``.
    So it is extreme at the ends of the sides and arcs (corners, crossings of sides with circles)
    or where a side or an arc crosses ``N1 = 0``: a finite set of candidates, whose extremes over
    those in the region bound the cell exactly (``q`` alike)."""
    ends_x = tuple(_component(t) for t in cells.slab_x)
    ends_y = tuple(_component(t) for t in cells.slab_y)
    radii = (_in_plane(cells.radius_low), _in_plane(cells.radius_high))
    t_range = _slope_range(ends_x, ends_y, radii)
    u_range = _slope_range(ends_y, ends_x, radii)
    lows, highs = [], []
    for low, high in (t_range, u_range):
        if sign < 0:  # the cell's own frame (see `Cells`) back to the slopes'
            low, high = -high, -low
        lows.append(low.ravel())
        highs.append(high.ravel())
    return jnp.concatenate(lows), jnp.concatenate(highs)


def _component(t: jax.Array) -> jax.Array:
    """The normal component whose slab end is `t` (`Cells.slab_x`): ``c = T / sqrt(1 + T²)``."""
    return t / jnp.sqrt(1 + t * t)


def _in_plane(radius: jax.Array) -> jax.Array:
    """``sqrt(N0² + N1²)`` at slope magnitude `radius`: ``r / sqrt(1 + r²)``."""
    return radius / jnp.sqrt(1 + radius * radius)


def _slope_range(own, other, radii) -> tuple[jax.Array, jax.Array]:
    """The least and greatest ``N_own / N2`` over the rectangle ``own × other`` of the two
    components, cut by the annulus of `radii` in their plane (see `bounding_intervals`)."""
    (a, b), (c, d), (inner, outer) = own, other, radii
    zero = jnp.zeros_like(a)

    def crossings(radius, side):  # where a circle crosses a side of the rectangle
        root = jnp.sqrt(jnp.maximum(radius**2 - side**2, 0))
        return root, -root

    xs, ys = [a, a, b, b, a, b], [c, d, c, d, zero, zero]  # the corners, the crossings of N1 = 0
    for radius in (inner, outer):
        xs += [radius, -radius]
        ys += [zero, zero]
        for side in (a, b):
            xs += [side, side]
            ys += list(crossings(radius, side))
        for side in (c, d):
            xs += list(crossings(radius, side))
            ys += [side, side]
    # One stack of candidates, reduced at once: a single expression, not one per candidate.
    x, y = jnp.stack(jnp.broadcast_arrays(*xs)), jnp.stack(jnp.broadcast_arrays(*ys))
    # A candidate on a circle is computed a few roundings off it: the tests allow for that (a
    # candidate let in by them moves a box's end by as little), so that none is lost.
    tolerance = 16 * jnp.finfo(x.dtype).eps
    slack = tolerance * (jnp.abs(a) + jnp.abs(b) + jnp.abs(c) + jnp.abs(d) + 1)
    squared = x * x + y * y
    inside = (x >= a - slack) & (x <= b + slack) & (y >= c - slack) & (y <= d + slack)
    inside &= (squared >= inner**2 * (1 - tolerance) - tolerance) & (squared <= outer**2 * (1 + tolerance) + tolerance)
    slope = x / jnp.sqrt(jnp.maximum(1 - squared, jnp.finfo(x.dtype).tiny))
    return jnp.min(jnp.where(inside, slope, jnp.inf), axis=0), jnp.max(jnp.where(inside, slope, -jnp.inf), axis=0)


def feasible_heights(
    h: jax.Array, cells: Cells, disc: Discretization, mask: np.ndarray | None, *, rounds: int = 2, max_sweeps: int
) -> tuple[jax.Array, jax.Array]:
    """Heights near `h` ``(H, W)`` whose slopes lie in the pixels' `cells`: `within_intervals` of
    `slope_intervals` read at the current slopes, up to `rounds` times, each from the last round
    that converged. Where the first has no solution, the cells' bounding boxes
    (`bounding_intervals`) are met first, and the `rounds` readings start from there. Also
    returns whether any round converged (without one the heights are `h`)."""

    def one_round(state):
        k, h, solved, _, failed_first, boxed = state
        use_box = failed_first & ~boxed
        # The boxes cost about 60 readings (190 ms at 512²): they are found only for their round.
        low, high = jax.lax.cond(
            use_box,
            lambda: bounding_intervals(cells, disc.normal_sign),
            lambda: slope_intervals(*gradient(h, disc, fill=True), cells, disc.normal_sign),
        )
        moved, converged = within_intervals(h, low, high, disc, mask, max_sweeps=max_sweeps)
        failed_first = failed_first | ((k == 0) & ~converged)
        return k + 1, jnp.where(converged, moved, h), solved | converged, converged, failed_first, boxed | use_box

    def going(state):
        k, _, _, last_converged, failed_first, boxed = state
        # The failed first reading and the boxes' round come before the `rounds` readings.
        limit = jnp.where(boxed, rounds + 2, rounds)
        return (k < limit) & (last_converged | (failed_first & ~boxed))

    false = jnp.asarray(False)
    start = (jnp.asarray(0), h, false, jnp.asarray(True), false, false)
    _, h, solved, *_ = jax.lax.while_loop(going, one_round, start)
    return h, solved
