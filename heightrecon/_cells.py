"""The quantization cells of a stored map in slope space, and the heights whose map re-encodes to
its codes.

A code ``c`` of ``b`` bits stands for an interval of each normal component (see `_encoding`):
``[2c/(2^b-1) - 1, 2(c+1)/(2^b-1) - 1)`` when truncated, ``[(2c-1)/(2^b-1) - 1, (2c+1)/(2^b-1) - 1]``
when rounded. Through Eq 1 (``N = (s p, s q, 1) / r``, ``r = sqrt(1 + p² + q²)``) a pixel's three
intervals are a cell of slopes ``(p, q)``:

- ``N0 ∈ [a, b]``: for fixed ``q``, ``s p ∈ [T(a, q), T(b, q)]`` with ``T(c, q) = c sqrt((1 + q²) /
  (1 - c²))``, the inverse of ``t ↦ t / sqrt(1 + t² + q²)``; ``N1`` alike with ``p`` and ``q``
  exchanged;
- ``N2 ∈ [a, b]``: ``sqrt(p² + q²) ∈ [sqrt(1/b² - 1), sqrt(1/a² - 1)]``, an annulus.

The truncating rule's top code of ``N2`` stands for ``N2 = 1`` alone: only exactly level slopes
re-encode to it, and its cell is the point ``p = q = 0``. Heights meet it exactly by being equal
across the equations of such pixels (`flat_groups`, `equalize`).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import scipy.sparse
import scipy.sparse.csgraph

from ._discretization import SMOOTHING, Discretization, Rounding
from ._encoding import encode_codes
from ._forward import channel, unit_normals
from ._gradient import gradient, image_stencils, smoothings, valid_mask


class Cells(eqx.Module):
    """Each pixel's quantization cell in slope space, all ``(..., H, W)``: the annulus
    ``radius_low <= |(p, q)| <= radius_high`` its third code allows, and the slabs of its first
    two. `slab_x` holds ``T(c) = c / sqrt(1 - c²)`` at both ends of the first code's interval
    ``[c_low, c_high]``, so that its slab is ``s p ∈ T sqrt(1 + q²)`` (`slab_y` alike). Every end
    is already narrowed by the margin that keeps a projected slope re-encoding to its code in the
    working precision. `level_x` (`level_y`) marks the codes whose interval, before narrowing,
    holds ``N0 = 0`` (``N1 = 0``)."""

    radius_low: jax.Array
    radius_high: jax.Array
    slab_x: tuple[jax.Array, jax.Array]
    slab_y: tuple[jax.Array, jax.Array]
    level_x: jax.Array
    level_y: jax.Array


def _numerators(codes: jax.Array, bits: int, rounding: Rounding, dtype) -> tuple[jax.Array, jax.Array]:
    """The ends of each code's interval times ``2^b - 1``: integers, exact in floating point."""
    top = 2**bits - 1
    c = codes.astype(dtype)
    if rounding == "truncate":
        return 2 * c - top, 2 * c + 2 - top
    return 2 * c - 1 - top, 2 * c + 1 - top


def code_intervals(codes: jax.Array, bits: int, rounding: Rounding, dtype) -> tuple[jax.Array, jax.Array]:
    """The interval ``[low, high]`` of normal values that each code stands for, clipped to ``[-1, 1]``:
    ``[2c - (2^b - 1), 2c + 2 - (2^b - 1)] / (2^b - 1)`` truncated, ``[2c ∓ 1 - (2^b - 1)] / (2^b - 1)``
    rounded."""
    top = 2**bits - 1
    low, high = _numerators(codes, bits, rounding, dtype)
    return jnp.clip(low / top, -1, 1), jnp.clip(high / top, -1, 1)


def code_cells(
    codes: jax.Array, bits: int, rounding: Rounding, dtype, margin: float, *, zero_ends: bool = False
) -> Cells:
    """The `Cells` of colour codes ``(..., H, W, 3)`` stored at `bits` with `rounding`, each
    normal interval narrowed by `margin` code steps at both ends; with `zero_ends`, an end at
    ``N0 = 0`` (``N1 = 0``) keeps no margin wherever it is, not only where the third code allows
    level slopes: a slope of exactly 0 gives that component 0 in any precision.

    Which ends lie at 0 or at 1 is decided on the integer numerators (`_numerators`): a compiler
    may divide by ``2^b - 1`` through its reciprocal, which leaves ``255/255`` a rounding away from 1.
    """
    top = 2**bits - 1
    inset = margin * 2 / top
    z_low_end, z_high_end = _numerators(channel(codes, 2), bits, rounding, dtype)
    level_low, level_high = z_low_end >= top, z_high_end >= top  # N2 = 1 is an end of the interval

    def narrowed(k):
        # Level slopes give N0 = N1 = 0 exactly in any precision, and rounding sends that tie,
        # (2^b - 1)/2, to the even code 2^(b-1), whose interval starts at 0 (the code below it
        # excludes 0). Where the third code allows level slopes too, that end keeps no margin, so
        # a level region stays in its cells; elsewhere it keeps one, as every other end does.
        low_end, high_end = _numerators(channel(codes, k), bits, rounding, dtype)
        low, high = code_intervals(channel(codes, k), bits, rounding, dtype)
        level_end = (low_end == 0) & (level_high | zero_ends) & (rounding == "round")
        low = jnp.where(level_end, 0, low + inset)
        return low, high - inset, (low_end <= 0) & (high_end > 0)

    x_low, x_high, level_x = narrowed(0)
    y_low, y_high, level_y = narrowed(1)
    z_low, z_high = code_intervals(channel(codes, 2), bits, rounding, dtype)
    z_low, z_high = z_low + inset, z_high - inset
    radius_high = jnp.sqrt(1 / jnp.maximum(z_low, jnp.finfo(dtype).tiny) ** 2 - 1)
    radius_low = jnp.sqrt(jnp.maximum(1 / jnp.minimum(z_high, 1) ** 2 - 1, 0))
    # N2 = 1 is level: no margin below it measures in slopes. Rounded, an interval that reaches it
    # holds it and level slopes are allowed. Truncated, it is open at its top: the slopes stay far
    # enough from level that N2 computes below 1 in this precision, where that is a small part of
    # the cell (float32 resolves N2 < 1 only from slopes of 1e-3, a third of a 16-bit cell: there
    # the floor would bias every near-level slope, and such pixels are left to re-encode as level),
    # and the top code itself (N2 = 1 exactly) allows level slopes only.
    if rounding == "truncate":
        below_level = jnp.sqrt(8 * jnp.finfo(dtype).eps)
        floor = jnp.where(below_level < 0.1 * radius_high, below_level, 0)
        radius_low = jnp.where(level_high, jnp.where(level_low, 0, floor), radius_low)
        radius_high = jnp.where(level_low, 0, radius_high)
    else:
        radius_low = jnp.where(level_high, 0, radius_low)
    slab_x = (_level_bound(x_low), _level_bound(x_high))
    slab_y = (_level_bound(y_low), _level_bound(y_high))
    return Cells(radius_low, radius_high, slab_x, slab_y, level_x, level_y)


def _level_bound(c: jax.Array) -> jax.Array:
    """``T(c) = c / sqrt(1 - c²)``: with ``t / sqrt(1 + t² + u²) = c``, ``t = T(c) sqrt(1 + u²)``."""
    c = jnp.clip(c, -1 + 1e-7, 1 - 1e-7)
    return c / jnp.sqrt(1 - c**2)


def project(p: jax.Array, q: jax.Array, cells: Cells, sign: float, rounds: int = 2) -> tuple[jax.Array, jax.Array]:
    """The slopes in each pixel's cell nearest ``(p, q)``.

    A cell is a box of slopes, its sides bent by ``sqrt(1 + other²)`` (`Cells.slab_x`), cut by
    the annulus of its third code. With the bends taken at the current point the box is a
    rectangle, and the nearest point of rectangle ∩ annulus is found in closed form: the point
    clamped into the rectangle, where the annulus holds it; else the nearest, on the circle it
    crosses, of the radial point and the circle's crossings of the rectangle's sides that lie on
    the rectangle. `rounds` passes update the bends (the cells are a fraction of a code wide, so
    two place the slopes within rounding of the cell); they are a loop, so that the projection,
    the largest part of a `Consistent` program, is compiled once."""
    radius_low, radius_high = cells.radius_low, cells.radius_high
    x, y = sign * p, sign * q  # the cell's own frame: N0 = t_p / r, N1 = t_q / r

    def one_round(_, point):
        t_p, t_q = point
        (low_p, high_p), (low_q, high_q) = bent_slab(cells.slab_x, t_q), bent_slab(cells.slab_y, t_p)
        return _onto_rectangle_and_annulus(x, y, (low_p, high_p, low_q, high_q), radius_low, radius_high)

    t_p, t_q = jax.lax.fori_loop(0, rounds, one_round, (x, y))
    return sign * t_p, sign * t_q


def bent_slab(slab: tuple[jax.Array, jax.Array], other: jax.Array) -> tuple[jax.Array, jax.Array]:
    """A slab's ends in the cell's own frame where the other slope (in that frame) is `other`:
    ``T sqrt(1 + other²)`` at both ends (`Cells.slab_x`)."""
    bend = jnp.sqrt(1 + other * other)
    return slab[0] * bend, slab[1] * bend


def _onto_rectangle_and_annulus(x, y, rectangle, radius_low, radius_high):
    """The point of ``[a, b] × [c, d]`` ∩ ``{radius_low <= |·| <= radius_high}`` nearest ``(x, y)``,
    or the rectangle's nearest point where that intersection is empty.

    The point clamped into the rectangle is the answer wherever the annulus holds it, which is
    nearly every pixel of an iterate near its cells (99.9 % on a rounded 8-bit map at 512²): the
    search on the circle runs only at the others (`at_pixels`)."""
    a, b, c, d = (jnp.broadcast_to(side, x.shape) for side in rectangle)
    clamped_x, clamped_y = jnp.clip(x, a, b), jnp.clip(y, c, d)
    r = jnp.sqrt(clamped_x**2 + clamped_y**2)
    held = (r >= radius_low) & (r <= radius_high)
    low, high = jnp.broadcast_to(radius_low, x.shape), jnp.broadcast_to(radius_high, x.shape)
    fields = (x, y, a, b, c, d, clamped_x, clamped_y, r, low, high)
    return at_pixels(~held, _onto_the_circle, fields, (clamped_x, clamped_y))


def _onto_the_circle(x, y, a, b, c, d, clamped_x, clamped_y, r, radius_low, radius_high):
    """Where the annulus does not hold the clamped point: the nearest, on the circle it crosses,
    of the radial point and the circle's crossings of the rectangle's sides that lie on the
    rectangle; the clamped point where none does."""
    circle = jnp.where(r > radius_high, radius_high, radius_low)
    slack = 1e-12 + 1e-9 * (jnp.abs(b - a) + jnp.abs(d - c))

    def on_rectangle(u, v):
        return (u >= a - slack) & (u <= b + slack) & (v >= c - slack) & (v <= d + slack)

    length = jnp.sqrt(x * x + y * y)
    safe = jnp.where(length > 0, length, 1)
    candidates = [(circle * x / safe, circle * y / safe, length > 0)]
    for side in (a, b):  # the circle's crossings of the vertical sides
        reach = circle**2 - side**2
        root = jnp.sqrt(jnp.maximum(reach, 0))
        candidates += [(side, root, reach >= 0), (side, -root, reach >= 0)]
    for side in (c, d):
        reach = circle**2 - side**2
        root = jnp.sqrt(jnp.maximum(reach, 0))
        candidates += [(root, side, reach >= 0), (-root, side, reach >= 0)]
    best_x, best_y = clamped_x, clamped_y
    best = jnp.full_like(x, jnp.inf)
    for u, v, real in candidates:
        u, v = jnp.broadcast_to(u, x.shape), jnp.broadcast_to(v, x.shape)
        distance = (u - x) ** 2 + (v - y) ** 2
        better = real & on_rectangle(u, v) & (distance < best)
        best_x, best_y, best = (
            jnp.where(better, u, best_x),
            jnp.where(better, v, best_y),
            jnp.where(better, distance, best),
        )
    return best_x, best_y


#: `at_pixels` works on runs of this many pixels, and evaluates a sixteenth of a map's runs (at
#: least 32) at once; below `_SPARSE_PIXELS` pixels it evaluates the whole map, which costs less
#: there than finding the runs.
_RUN = 256
_RUNS_AT_ONCE = 16
_SPARSE_PIXELS = 1 << 16


def at_pixels(needed: jax.Array, function, fields: tuple[jax.Array, ...], otherwise: tuple[jax.Array, ...]):
    """``where(needed, function(*fields), otherwise)``, with the elementwise `function` evaluated
    only on the runs of `_RUN` consecutive pixels that hold one `needed` marks, gathered a chunk of
    runs at a time, so that its cost follows their count, not the map's. (The runs are found by
    a reduction over each: a prefix sum over the pixels themselves costs, on XLA's CPU backend,
    more than the function it would save.)"""
    shape, size = needed.shape, needed.size
    if size < _SPARSE_PIXELS:
        return tuple(jnp.where(needed, value, out) for value, out in zip(function(*fields), otherwise, strict=True))
    runs = -(-size // _RUN)
    chunk = min(runs, max(32, runs // _RUNS_AT_ONCE))

    def as_runs(x):
        flat = x.ravel()
        return jnp.pad(flat, (0, runs * _RUN - size)).reshape(runs, _RUN)

    run_needed = jnp.any(as_runs(needed), axis=1)
    count = jnp.sum(run_needed, dtype=jnp.int32)
    # The runs that hold a needed pixel first, then `runs` (out of range) as padding a chunk may read.
    (order,) = jnp.nonzero(run_needed, size=runs, fill_value=runs)
    order = jnp.concatenate([order.astype(jnp.int32), jnp.full((chunk,), runs, jnp.int32)])
    run_fields = [as_runs(field) for field in fields]
    marks = as_runs(needed)

    def one_chunk(state):
        start, results = state
        index = jax.lax.dynamic_slice(order, (start,), (chunk,))
        safe = jnp.minimum(index, runs - 1)
        values = function(*(field[safe] for field in run_fields))
        results = tuple(
            out.at[index].set(jnp.where(marks[safe], value, out[safe]), mode="drop")
            for out, value in zip(results, values, strict=True)
        )
        return start + chunk, results

    start = (jnp.asarray(0, jnp.int32), tuple(as_runs(out) for out in otherwise))
    _, results = jax.lax.while_loop(lambda state: state[0] < count, one_chunk, start)
    return tuple(out.ravel()[:size].reshape(shape) for out in results)


def couple_copies(p: jax.Array, q: jax.Array, cells: Cells, sign: float, disc: Discretization):
    """Slopes in the cells of the pixels whose derivative the forward model copies as well.

    On a free boundary, a pixel with no equation along an axis shows its neighbour's derivative
    (the `fill` row of that axis' table; for a smoothed operator also the `fill` row of the
    smoothing across it), so the neighbour's slope must lie in both pixels' slabs: it is clipped
    to their intersection (each slab bent by its own pixel's other slope), where that is not
    empty, and copied to the pixel that shows it."""
    for component, axis, shown, source in _copies(disc, (p.shape[-2], p.shape[-1])):
        slab = cells.slab_x if component == 0 else cells.slab_y
        value, other = (p, q) if component == 0 else (q, p)
        bend_source = jnp.sqrt(1 + _line(other, source, axis) ** 2)
        bend_shown = jnp.sqrt(1 + _line(other, shown, axis) ** 2)
        low = jnp.maximum(_line(slab[0], source, axis) * bend_source, _line(slab[0], shown, axis) * bend_shown)
        high = jnp.minimum(_line(slab[1], source, axis) * bend_source, _line(slab[1], shown, axis) * bend_shown)
        slope = sign * _line(value, source, axis)
        both = sign * jnp.where(low <= high, jnp.clip(slope, low, high), slope)
        value = _set_line(_set_line(value, source, axis, both), shown, axis, both)
        p, q = (value, q) if component == 0 else (p, value)
    return p, q


def _copies(disc: Discretization, shape: tuple[int, int]) -> list[tuple[int, int, int, int]]:
    """``(component, axis, shown, source)`` for each line of a slope (0: ``p``, 1: ``q``) that the
    forward model copies from another along an image axis (-1: columns, -2: rows)."""
    if disc.scheme == "spectral":  # wrap-around only: nothing is copied
        return []
    st_x, st_y = image_stencils(disc, shape)
    copies = [(0, -1, int(e), int(st_x.fill[e])) for e in np.flatnonzero(~st_x.valid)]
    copies += [(1, -2, int(e), int(st_y.fill[e])) for e in np.flatnonzero(~st_y.valid)]
    if disc.scheme in SMOOTHING:  # the smoothing across the difference copies rows of its own
        sm_x, sm_y = smoothings(disc, shape)
        copies += [(0, -2, int(e), int(sm_y.fill[e])) for e in np.flatnonzero(~sm_y.valid)]
        copies += [(1, -1, int(e), int(sm_x.fill[e])) for e in np.flatnonzero(~sm_x.valid)]
    return copies


def _line(x: jax.Array, index: int, axis: int) -> jax.Array:
    return x[..., :, index] if axis == -1 else x[..., index, :]


def _set_line(x: jax.Array, index: int, axis: int, value: jax.Array) -> jax.Array:
    return x.at[..., :, index].set(value) if axis == -1 else x.at[..., index, :].set(value)


def level_pixels(codes: jax.Array, bits: int, rounding: Rounding) -> jax.Array:
    """The pixels whose code stands for level slopes only: the truncating rule's top ``N2`` code."""
    if rounding != "truncate":
        return jnp.zeros(codes.shape[:-1], bool)
    return channel(codes, 2) == 2**bits - 1


def level_allowed(cells: Cells) -> tuple[jax.Array, jax.Array]:
    """Where a pixel's code holds slopes level along each axis: ``p = 0`` (``q = 0``) is in its
    first (second) interval (the third code may still ask for a slope along the other axis)."""
    return cells.level_x, cells.level_y


def flat_groups(link_x: jax.Array, link_y: jax.Array, disc: Discretization, mask=None) -> jax.Array:
    """Each pixel's group, labelled ``0 … count-1``: the connected components of the graph whose
    edges are the equations `link_x` and `link_y` mark, ``(..., H, W)`` each (their differences
    must vanish), so heights equal over a group make those differences exactly 0.

    Found on the host (`scipy.sparse.csgraph.connected_components`, linear in the pixels) through
    `jax.pure_callback`: label propagation inside compiled code needs as many passes as the
    longest chain of links, 0.6 s at 512² where a snap joins long bands. The labels are integers,
    outside differentiation."""
    height, width = link_x.shape[-2:]
    shape = (height, width)
    st_x, st_y = image_stencils(disc, shape)
    valid_x, valid_y = valid_mask(disc, shape, mask)
    link_x = link_x & valid_x
    link_y = link_y & valid_y
    index = np.arange(height * width).reshape(shape)
    ends = (
        (index[:, st_x.plus], index[:, st_x.minus]),  # equation (i, e) of x joins (i, plus[e]), (i, minus[e])
        (index[st_y.plus, :], index[st_y.minus, :]),
    )

    def components(links_x: np.ndarray, links_y: np.ndarray) -> np.ndarray:
        links_x, links_y = np.asarray(links_x), np.asarray(links_y)
        labels = np.empty(links_x.shape, np.int32)
        for k in np.ndindex(links_x.shape[:-2]):
            joined = [
                (plus[links[k]], minus[links[k]]) for (plus, minus), links in zip(ends, (links_x, links_y), strict=True)
            ]
            rows = np.concatenate([pair[0] for pair in joined])
            cols = np.concatenate([pair[1] for pair in joined])
            graph = scipy.sparse.coo_matrix((np.ones(rows.size, bool), (rows, cols)), shape=(index.size, index.size))
            labels[k] = scipy.sparse.csgraph.connected_components(graph, directed=False)[1].reshape(shape)
        return labels

    result = jax.ShapeDtypeStruct(link_x.shape, jnp.int32)
    return jax.pure_callback(components, result, link_x, link_y, vmap_method="expand_dims")


def equalize(h: jax.Array, groups: jax.Array | None) -> jax.Array:
    """`h` with each group of `flat_groups` set to its mean height (`h` itself for `None`)."""
    if groups is None:
        return h
    shape = h.shape[-2:]
    size = shape[0] * shape[1]
    flat_h = h.reshape(-1, size)
    flat_groups_ = groups.reshape(-1, size)

    def one(values, labels):
        sums = jnp.zeros(size, values.dtype).at[labels].add(values)
        counts = jnp.zeros(size, values.dtype).at[labels].add(1)
        return sums[labels] / counts[labels]

    return jax.vmap(one)(flat_h, flat_groups_).reshape(h.shape)


def reencodes(h: jax.Array, codes: jax.Array, disc: Discretization, bits: int, rounding: Rounding) -> jax.Array:
    """Whether each pixel of the normal map of `h` (Eq 3–6 with the boundary rule's fill), stored at
    `bits` with `rounding`, equals `codes`: boolean ``(..., H, W)``."""
    p, q = gradient(h, disc, fill=True)
    again = encode_codes(unit_normals(p, q, disc), bits, rounding)
    return jnp.all(again == codes, axis=-1)


def counted_pixels(disc: Discretization, shape: tuple[int, int], mask) -> np.ndarray | None:
    """The pixels whose codes a solve answers for: all of them (`None`), or under a mask those whose
    two slope equations both count (the others' codes depend on heights outside the mask)."""
    if mask is None:
        return None
    valid_x, valid_y = valid_mask(disc, shape, mask)
    return valid_x & valid_y
