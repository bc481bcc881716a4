"""The discrete gradient of a `Discretization`: one definition, every derived form.

``D h = (p, q)`` with ``p = σx · dx(h)`` and ``q = σy · dy(h)``, the raw differences ``dx``, ``dy``
given by the tables of `_stencil`. From that one table come the matrix-free application (slices for
the interior, a few boundary rows), its exact transpose (the same table read backwards), the dense
matrix for tests, the lineax operator and the null space.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import scipy.sparse
import scipy.sparse.csgraph

from ._discretization import Discretization
from ._regularization import SECOND_DIFFERENCE, curvature_counts
from ._stencil import Stencil1D, components_1d, stencil_1d


def row_at(x: jax.Array, index: int, axis: int) -> jax.Array:
    """Row `index` of `x` along `axis`, keeping that axis (length 1)."""
    return jax.lax.slice_in_dim(x, index, index + 1, axis=axis)


def pad_along(x: jax.Array, before: int, after: int, axis: int) -> jax.Array:
    """`x` with `before` and `after` zero rows added along `axis`."""
    config = [(0, 0, 0)] * x.ndim
    config[axis] = (before, after, 0)
    return jax.lax.pad(x, jnp.zeros((), x.dtype), config)


def add_rows(x: jax.Array, rows: dict[int, list[jax.Array]], axis: int) -> jax.Array:
    """`x` plus, at each index along `axis`, the sum of its list of rows (each of length 1 there).

    Nearby indices are updated together, one slab in place per cluster: a boundary touches only
    rows near the ends, so this is one or two small updates however many rows change.
    """
    indices = sorted(rows)
    clusters = []
    for index in indices:
        if clusters and index - clusters[-1][-1] <= 2:
            clusters[-1].append(index)
        else:
            clusters.append([index])
    for cluster in clusters:
        first, last = cluster[0], cluster[-1]
        slab = jax.lax.slice_in_dim(x, first, last + 1, axis=axis)
        zero = jnp.zeros_like(row_at(x, 0, axis))
        change = jnp.concatenate([sum(rows.get(i, []), zero) for i in range(first, last + 1)], axis=axis)
        x = jax.lax.dynamic_update_slice_in_dim(x, slab + change, first, axis)
    return x


def padded_rows(rows: dict[int, list[jax.Array]], n: int, axis: int):
    """The rows of `add_rows` as a sum of arrays of length `n` along `axis` (0 if none): one
    fusable expression instead of updates in place."""
    return sum((pad_along(row, index, n - 1 - index, axis) for index, values in rows.items() for row in values), 0)


def _boundary_rows(st: Stencil1D, lo: int, hi: int) -> list[int]:
    return [*range(lo), *range(hi, st.n)]


# The run of regular rows is one padded difference of two slices and the boundary rows a small
# update in place at each end: XLA fuses these into a few vectorized loops, where concatenated or
# reversed pieces of the whole array are not.
def apply_1d(st: Stencil1D, x: jax.Array, axis: int, *, fill: bool = False) -> jax.Array:
    """Raw differences of `x` along `axis` by the table `st`.

    Rows without an equation (free boundary) are zero, or with `fill` copy their `fill` row: the
    forward model's duplication of the neighbouring derivative.
    """
    axis = axis % x.ndim
    lo, hi, plus, minus = st.interior()
    run = jax.lax.slice_in_dim(x, lo + plus, hi + plus, axis=axis) - jax.lax.slice_in_dim(
        x, lo + minus, hi + minus, axis=axis
    )
    rows = {}
    for e in _boundary_rows(st, lo, hi):
        source = e if st.valid[e] or not fill else int(st.fill[e])
        if st.valid[source]:
            d = row_at(x, int(st.plus[source]), axis) - row_at(x, int(st.minus[source]), axis)
            # A Python float is weakly typed: the coefficient keeps the dtype of `x`.
            rows[e] = [d if st.coef[source] == 1 else float(st.coef[source]) * d]
    return add_rows(pad_along(run, lo, st.n - hi, axis), rows, axis)


def _transpose_parts(st: Stencil1D, d: jax.Array, axis: int) -> tuple[jax.Array, dict]:
    """The exact transpose of `apply_1d` (without `fill`) along `axis`, in two parts: the run's
    contribution (a whole array) and the boundary rows' (for `add_rows`). Row ``e`` of `d` adds
    ``coef[e] d[e]`` to sample ``plus[e]`` and subtracts it from sample ``minus[e]``."""
    lo, hi, plus, minus = st.interior()
    run = jax.lax.slice_in_dim(d, lo, hi, axis=axis)
    run = pad_along(run, lo + plus, st.n - hi - plus, axis) - pad_along(run, lo + minus, st.n - hi - minus, axis)
    rows = {}
    for e in _boundary_rows(st, lo, hi):
        if st.valid[e]:
            value = row_at(d, e, axis)
            value = value if st.coef[e] == 1 else float(st.coef[e]) * value
            rows.setdefault(int(st.plus[e]), []).append(value)
            rows.setdefault(int(st.minus[e]), []).append(-value)
    return run, rows


def axis_stencils(disc: Discretization, shape: tuple[int, int]) -> tuple[Stencil1D, Stencil1D]:
    """The x table (along a row, length W) and the y table (along a column, length H).

    The y table is written for y increasing with the row index; for ``y_axis="up"`` it applies to
    the rows in reverse order.
    """
    height, width = disc.check_shape(shape)
    return (
        stencil_1d(disc.scheme, disc.boundary, width),
        stencil_1d(disc.scheme, disc.boundary, height),
    )


def _y_frame(disc: Discretization, x: jax.Array) -> jax.Array:
    """Map rows between the image frame and the frame where y grows with the row index."""
    return x[..., ::-1, :] if disc.y_axis == "up" else x


def image_stencils(disc: Discretization, shape: tuple[int, int]) -> tuple[Stencil1D, Stencil1D]:
    """`axis_stencils` with the y table in the image frame (reflected when y grows upwards)."""
    st_x, st_y = axis_stencils(disc, shape)
    return st_x, (st_y.reflected if disc.y_axis == "up" else st_y)


def gradient(h: jax.Array, disc: Discretization, *, fill: bool = False) -> tuple[jax.Array, jax.Array]:
    """``(p, q) = (σx dx(h), σy dy(h))`` on the image grid: Eq 3 (one-sided) or Eq 5 (centred).

    Works on any leading batch dimensions: `h` has shape ``(..., H, W)``. With `fill`, derivatives
    the free boundary leaves undefined copy their neighbour, as the forward model needs.
    """
    st_x, st_y = image_stencils(disc, h.shape[-2:])
    sx, sy = disc.scale
    return sx * apply_1d(st_x, h, axis=-1, fill=fill), sy * apply_1d(st_y, h, axis=-2, fill=fill)


def valid_mask(disc: Discretization, shape: tuple[int, int], mask=None) -> tuple[np.ndarray, np.ndarray]:
    """Which slope equations count: the rule defines them (not so on a free boundary) and, given
    a pixel `mask`, all their samples lie inside it. Boolean ``(H, W)`` arrays for `p` and `q`."""
    st_x, st_y = axis_stencils(disc, shape)
    m = np.ones(shape, bool) if mask is None else np.asarray(mask, bool)
    mx = st_x.valid[None, :] & m[:, st_x.plus] & m[:, st_x.minus]
    m_frame = m[::-1] if disc.y_axis == "up" else m
    my = st_y.valid[:, None] & m_frame[st_y.plus, :] & m_frame[st_y.minus, :]
    return mx, (my[::-1] if disc.y_axis == "up" else my)


def pixels_read(disc: Discretization, shape: tuple[int, int], mask) -> np.ndarray:
    """The pixels whose measured slopes enter an equation that counts under `mask` (see
    `valid_mask`). A centred difference at a pixel reads its neighbours' heights, so a pixel
    outside the mask is read while its neighbours are inside."""
    valid_p, valid_q = valid_mask(disc, shape, mask)
    return valid_p | valid_q


def transpose_core(st: Stencil1D) -> tuple[int, int]:
    """The output samples ``a <= k < b`` where the transpose is the plain run
    ``d[k - plus] - d[k - minus]``: both run rows exist and no boundary row adds to ``k``.

    Empty (``a >= b``) on grids too small to have such samples.
    """
    lo, hi, plus, minus = st.interior()
    a, b = lo + max(plus, minus), hi + min(plus, minus)
    for e in _boundary_rows(st, lo, hi):
        if not st.valid[e]:
            continue
        for k in (int(st.plus[e]), int(st.minus[e])):
            if a <= k < b:
                a, b = (k + 1, b) if k - a < b - k else (a, k)
    return a, b


def _transpose_at(st: Stencil1D, row_of, indices: range, axis: int) -> jax.Array:
    """Samples `indices` of the transpose along `axis`, each the sum of the rows of the input
    (``row_of(e)``, length 1 along `axis`) that the table sends there: a frame sample outside
    `transpose_core`."""
    pieces = []
    for k in indices:
        total = jnp.zeros_like(row_of(0))
        for e in np.nonzero(st.valid & ((st.plus == k) | (st.minus == k)))[0]:
            sign = float(st.plus[e] == k) - float(st.minus[e] == k)
            if sign:
                total = total + sign * float(st.coef[e]) * row_of(int(e))
        pieces.append(total)
    return jnp.concatenate(pieces, axis=axis)


def _transpose_1d(st: Stencil1D, d: jax.Array, axis: int) -> jax.Array:
    """The whole transpose along `axis` as one fusable expression of padded slices: for thin
    strips and tiny grids, where its per-sample selects cost nothing."""
    run, rows = _transpose_parts(st, d, axis)
    return run + padded_rows(rows, st.n, axis)


def divergence(p: jax.Array, q: jax.Array, disc: Discretization, weights=(None, None)) -> jax.Array:
    """The exact transpose ``Dᵀ(p, q)`` of `gradient` (a negative divergence), row by row of the
    same tables (see `_transpose_parts`). `p` and `q` have shape ``(..., H, W)``.

    With `weights` ``(wp, wq)`` (either may be `None`), ``Dᵀ(wp p, wq q)``: the products are formed
    where the divergence reads its windows. Formed first, they would be a grid that the core's run
    of pixels reads through a reshape, which XLA does not vectorize (3–4× slower at 1024²).
    """
    present = tuple(w is not None for w in weights)
    fields = (p, q) + tuple(w for w in weights if w is not None)
    return _divergence(fields, disc, present)


def _weighted_slopes(present: tuple[bool, bool]):
    """``(p, q, *weights) -> (wp p, wq q)`` for the weights `present`."""

    def slopes(p, q, *weights):
        weights = iter(weights)
        return tuple(next(weights) * x if on else x for x, on in zip((p, q), present))

    return slopes


@functools.partial(jax.custom_jvp, nondiff_argnums=(1, 2))
def _divergence(fields: tuple[jax.Array, ...], disc: Discretization, present) -> jax.Array:
    return divergence_of(_weighted_slopes(present), fields, fields[0].shape, disc)


def padded_divergence(p: jax.Array, q: jax.Array, disc: Discretization) -> jax.Array:
    """`divergence` as one expression of padded slices: slower than `divergence_of` forwards,
    but its automatic transpose is a few slices (a gradient), where that of `divergence_of` pads
    every window it reads to the whole grid. The tangent rule of the divergences."""
    st_x, st_y = image_stencils(disc, p.shape[-2:])
    sx, sy = disc.scale
    return _transpose_1d(st_x, sx * p, p.ndim - 1) + _transpose_1d(st_y, sy * q, p.ndim - 2)


@_divergence.defjvp
def _divergence_jvp(disc, present, primals, tangents):
    (fields,), (dfields,) = primals, tangents
    _, (dp, dq) = jax.jvp(_weighted_slopes(present), fields, dfields)
    return _divergence(fields, disc, present), padded_divergence(dp, dq, disc)


def _window(field: jax.Array, ndim: int, rows: slice, cols: slice) -> jax.Array:
    """The pixels ``rows × cols`` of `field`, whose pixel axes are ``ndim - 2`` and ``ndim - 1``."""
    return field[(Ellipsis, rows, cols) + (slice(None),) * (field.ndim - ndim)]


def _run(field: jax.Array, ndim: int, start: int, stop: int) -> jax.Array:
    """The pixels ``start <= k < stop`` of `field` in row-major order, as one axis (a view)."""
    height, width = field.shape[ndim - 2:ndim]
    flat = field.reshape(field.shape[:ndim - 2] + (height * width,) + field.shape[ndim:])
    return jax.lax.slice_in_dim(flat, start, stop, axis=ndim - 2)


# The rows of the core are one loop over whole rows, computed as a run of pixels in row-major
# order: the x differences become shifts of that run by a pixel, so no sample needs a bounds
# test, and the loop vectorizes and splits over threads. Its samples outside the core's columns
# are overwritten in place by the frame's columns; the frame's rows are concatenated around it.
def divergence_of(slopes_of, fields: tuple[jax.Array, ...], shape: tuple[int, ...],
                  disc: Discretization) -> jax.Array:
    """`divergence` of the slopes that per-pixel `fields` encode, read window by window:
    ``slopes_of(*windows)`` returns ``(p, q)`` on windows of `fields`, whose leading axes are
    `shape` ``(..., H, W)`` and whose trailing ones (channels) are kept.

    Each window is read once where it is needed, so slopes computed on the fly (from normals)
    fuse into the loop that reads them instead of being stored whole first: XLA stores a
    division that several loops read.
    """
    height, width = shape[-2:]
    ndim = len(shape)
    st_x, st_y = image_stencils(disc, (height, width))
    sx, sy = disc.scale
    x_axis, y_axis = ndim - 1, ndim - 2
    whole = slice(None)

    def scaled(p, q):
        return (p if sx == 1 else sx * p), (q if sy == 1 else sy * q)

    def slopes_at(rows, cols):
        return scaled(*slopes_of(*(_window(f, ndim, rows, cols) for f in fields)))

    def slopes_along(start, stop):
        return scaled(*slopes_of(*(_run(f, ndim, start, stop) for f in fields)))

    (x0, x1), (y0, y1) = transpose_core(st_x), transpose_core(st_y)
    if x0 >= x1 or y0 >= y1 or min(height, width) < 3:  # no core to fuse (a strip)
        return padded_divergence(*slopes_of(*fields), disc)
    _, _, px, mx = st_x.interior()
    _, _, py, my = st_y.interior()
    core_rows = slice(y0, y1)
    start, stop = y0 * width, y1 * width
    # The core's run of pixels, shifted by -px and -mx, stays on the grid: the x differences reach
    # one pixel, and the core's rows never include the first or the last row.
    assert start - max(px, mx) >= 0 and stop - min(px, mx) <= height * width

    def run_y(cols):
        return (slopes_at(slice(y0 - py, y1 - py), cols)[1]
                - slopes_at(slice(y0 - my, y1 - my), cols)[1])

    def rows_of_core():
        plus, minus = slopes_along(start - px, stop - px)[0], slopes_along(start - mx, stop - mx)[0]
        run_x = (plus - minus).reshape(plus.shape[:-1] + (y1 - y0, width))
        return run_x + run_y(whole)

    def frame_rows(first, last):
        rows = slice(first, last)
        return _transpose_1d(st_x, slopes_at(rows, whole)[0], x_axis) + _transpose_at(
            st_y, lambda e: slopes_at(slice(e, e + 1), whole)[1], range(first, last), y_axis)

    parts = [frame_rows(0, y0)] if y0 > 0 else []
    parts.append(rows_of_core())
    if y1 < height:
        parts.append(frame_rows(y1, height))
    out = jnp.concatenate(parts, axis=y_axis) if len(parts) > 1 else parts[0]
    corner = (0,) * (ndim - 2)
    for first, last in ((0, x0), (x1, width)):
        if first < last:
            strip = _transpose_at(st_x, lambda e: slopes_at(core_rows, slice(e, e + 1))[0],
                                  range(first, last), x_axis) + run_y(slice(first, last))
            out = jax.lax.dynamic_update_slice(out, strip, corner + (y0, first))
    return out


def gradient_operator(
    disc: Discretization, shape: tuple[int, int], dtype=None
) -> lx.FunctionLinearOperator:
    """``D`` as a matrix-free `lineax` operator from ``(H, W)`` heights to ``(p, q)``."""
    disc.check_shape(shape)
    dtype = jnp.result_type(float) if dtype is None else dtype
    structure = jax.ShapeDtypeStruct(tuple(shape), dtype)
    return lx.FunctionLinearOperator(functools.partial(gradient, disc=disc), structure)


def _reversal(n: int) -> np.ndarray:
    return np.eye(n)[::-1]


def gradient_matrix(disc: Discretization, shape: tuple[int, int]) -> np.ndarray:
    """The dense ``(2 H W) × (H W)`` matrix of `gradient`, rows ``[p.ravel(), q.ravel()]``.

    Assembled from the tables with Kronecker products, independently of the matrix-free code;
    meant for tests and small problems.
    """
    st_x, st_y = axis_stencils(disc, shape)
    height, width = shape
    mx = st_x.matrix()
    my = st_y.matrix()
    if disc.y_axis == "up":
        j = _reversal(height)
        my = j @ my @ j
    sx, sy = disc.scale
    return np.vstack([sx * np.kron(np.eye(height), mx), sy * np.kron(my, np.eye(width))])


@dataclasses.dataclass(frozen=True, eq=False)
class NullSpace:
    """The free constants of a discretization on a shape: the null space of its gradient.

    The gradient is the weighted incidence matrix of a graph on the pixels (see `_stencil`), so its
    null space is spanned by the indicators of the graph's connected components: `labels` gives
    each pixel's component, `root_pixels` the ``(row, column)`` where the telescoping inverse
    takes each component's constant. For wrap-around centred differences on an even grid these
    are the seed's ``h00, h10, h01, h11`` (Section 3.2).
    """

    labels: np.ndarray
    root_pixels: tuple[tuple[int, int], ...]

    @property
    def dimension(self) -> int:
        return len(self.root_pixels)

    def basis(self, dtype=np.float64) -> np.ndarray:
        """An orthonormal basis, shape ``(dimension, H, W)``."""
        onehot = (self.labels[None] == np.arange(self.dimension)[:, None, None]).astype(dtype)
        return onehot / np.sqrt(onehot.sum(axis=(1, 2), keepdims=True))

    def project_out(self, h: jax.Array) -> jax.Array:
        """`h` minus its orthogonal projection on the null space (each component's mean removed),
        on any leading batch axes."""
        return h - component_means(h, self.labels, self.dimension)


#: Up to this many components, masked sums replace a scatter and a gather (slow on CPU).
FEW_COMPONENTS = 4


def separable_labels(labels: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """``(row_labels, column_labels)`` with ``labels = row_labels[:, None] · n + column_labels``,
    ``n = column_labels.max() + 1``, if `labels` has that form (the null space of an unmasked
    grid is the product of its axes' components); else `None`."""
    if labels.min() < 0:
        return None
    width_count = int(labels[0].max() - labels[0].min()) + 1
    columns, rows = labels[0] % width_count, labels[:, 0] // width_count
    if not np.array_equal(labels, rows[:, None] * width_count + columns[None, :]):
        return None
    return rows, columns


def _one_hot(labels: np.ndarray, dtype) -> jax.Array:
    return jnp.asarray(labels[:, None] == np.arange(int(labels.max()) + 1)[None, :], dtype)


def component_sums(h: jax.Array, labels: np.ndarray, count: int) -> jax.Array:
    """``Uᵀ h``: the sum of `h` over each component, shape ``(..., count)``. `labels` ``(H, W)``
    names components ``0 … count-1``, or -1 for a pixel in none. `h` may have leading batch axes.

    Separable labels (`separable_labels`) are summed along each axis by its one-hot matrix: one
    read of `h`, where masked sums read it once per component."""
    pixels = (-2, -1)
    separable = separable_labels(labels) if count > 1 else None
    if separable is not None:
        rows, columns = (_one_hot(axis, h.dtype) for axis in separable)
        sums = jnp.einsum("...hw,wb,ha->...ab", h, columns, rows)
        return sums.reshape(h.shape[:-2] + (count,))
    if count <= FEW_COMPONENTS:
        return jnp.stack([jnp.sum(jnp.where(labels == c, h, 0), axis=pixels) for c in range(count)], axis=-1)
    # Pixels in no component are summed into an extra segment, which is dropped.
    ids = np.where(labels >= 0, labels, count).reshape(-1)
    flat = jnp.moveaxis(h.reshape(h.shape[:-2] + (-1,)), -1, 0)
    return jnp.moveaxis(jax.ops.segment_sum(flat, ids, count + 1)[:count], 0, -1)


def spread_components(values: jax.Array, labels: np.ndarray, count: int) -> jax.Array:
    """``U c``: each pixel gets its component's entry of `values` ``(..., count)``; 0 in none."""
    separable = separable_labels(labels) if count > 1 else None
    if separable is not None:
        rows, columns = separable
        table = values.reshape(values.shape[:-1] + (int(rows.max()) + 1, int(columns.max()) + 1))
        return jnp.take(jnp.take(table, rows, axis=-2), columns, axis=-1)
    if count <= FEW_COMPONENTS:
        out = None
        for c in range(count):
            term = jnp.where(labels == c, values[..., c, None, None], 0)
            out = term if out is None else out + term
        return out
    padded = jnp.concatenate([values, jnp.zeros_like(values[..., :1])], axis=-1)
    return padded[..., np.where(labels >= 0, labels, count)]


def component_means(h: jax.Array, labels: np.ndarray, count: int) -> jax.Array:
    """Each pixel's mean of `h` over its component: `labels` ``(H, W)`` names components
    ``0 … count-1``, or -1 for a pixel in none, which gets 0. `h` may have leading batch axes."""
    if count == 1 and (labels == 0).all():
        return jnp.broadcast_to(jnp.mean(h, axis=(-2, -1), keepdims=True), h.shape)
    sizes = np.maximum(np.bincount(labels[labels >= 0], minlength=count), 1)
    means = component_sums(h, labels, count) / jnp.asarray(sizes, h.dtype)
    return spread_components(means, labels, count)


@functools.lru_cache(maxsize=128)
def null_space(disc: Discretization, shape: tuple[int, int]) -> NullSpace:
    """The free constants of `disc` on `shape` ``(H, W)``: how many, where, and a basis.

    The 2-D graph is the product of the x graph along each row and the y graph along each column,
    so its components are the pairs of 1-D components: the dimension is the product of the 1-D
    counts.
    """
    height, width = disc.check_shape(tuple(shape))
    lab_x = components_1d(disc.scheme, disc.boundary, width)
    lab_y = components_1d(disc.scheme, disc.boundary, height)
    n_x = int(lab_x.max()) + 1
    roots_x = [int(np.nonzero(lab_x == c)[0][0]) for c in range(n_x)]
    roots_y = [int(np.nonzero(lab_y == c)[0][0]) for c in range(int(lab_y.max()) + 1)]
    if disc.y_axis == "up":
        lab_y = lab_y[::-1]
        roots_y = [height - 1 - r for r in roots_y]
    labels = lab_y[:, None] * n_x + lab_x[None, :]
    labels.setflags(write=False)
    roots = tuple((ry, rx) for ry in roots_y for rx in roots_x)
    return NullSpace(labels, roots)


def objective_components(disc: Discretization, shape, mask: np.ndarray | None, weight: float):
    """Label each pixel inside `mask` by the connected component of the objective's graph.

    The graph joins the two samples of every counted slope equation and, when ``λ > 0``, the three
    samples of every counted second difference. Its components span the null space of the normal
    equations; the gauge gives each one mean height 0. Pixels outside the mask get label -1.
    Unmasked wrap-around rules take the gradient's own components (see below). Computed once per
    (discretization, shape, mask, ``λ > 0``); the labels are read-only.
    """
    key = None if mask is None else np.packbits(np.asarray(mask, bool)).tobytes()
    return _objective_components(disc, tuple(shape), key, weight > 0)


@functools.lru_cache(maxsize=64)
def _objective_components(disc: Discretization, shape, packed_mask: bytes | None, regularized: bool):
    height, width = shape
    mask = None if packed_mask is None else np.unpackbits(
        np.frombuffer(packed_mask, np.uint8), count=height * width).reshape(shape).astype(bool)
    weight = 1.0 if regularized else 0.0
    if mask is None and (weight == 0 or disc.periodic):
        # Under wrap-around the regularizer is circulant: it maps the complement of the
        # gradient's null space to itself, so the exact solution has no component in that null
        # space (the centred checkerboards), and the gauge sets each one to 0 exactly.
        ns = null_space(disc, shape)
        return np.asarray(ns.labels), ns.dimension
    if mask is None:
        one = np.zeros(shape, int)
        one.setflags(write=False)
        return one, 1
    m = np.asarray(mask, bool)
    index = np.arange(height * width).reshape(shape)
    st_x, st_y = axis_stencils(disc, shape)
    mx, my = valid_mask(disc, shape, m)
    rows_y = index[::-1] if disc.y_axis == "up" else index
    my_frame = my[::-1] if disc.y_axis == "up" else my
    a = [index[:, st_x.plus][mx], rows_y[st_y.plus, :][my_frame]]
    b = [index[:, st_x.minus][mx], rows_y[st_y.minus, :][my_frame]]
    if weight > 0:
        for axis, counts in zip((1, 0), curvature_counts(disc, m)):
            for offset, _ in SECOND_DIFFERENCE:
                if offset:  # joins sample e to sample e + offset
                    a.append(index[counts])
                    b.append(np.roll(index, -offset, axis)[counts])
    a, b = np.concatenate(a), np.concatenate(b)
    graph = scipy.sparse.coo_matrix((np.ones(a.size), (a, b)), shape=(height * width,) * 2)
    _, labels = scipy.sparse.csgraph.connected_components(graph, directed=False)
    labels = labels.reshape(shape)
    inside = np.unique(labels[m])
    relabel = np.full(labels.max() + 1, -1)
    relabel[inside] = np.arange(inside.size)
    labels = np.where(m, relabel[labels], -1)
    labels.setflags(write=False)
    return labels, inside.size
