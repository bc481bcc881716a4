"""The free constants: the null space of the gradient, and of the least-squares objective.

``D`` is the weighted incidence matrix of a graph on the pixels (see `_stencil`), so its null
space is spanned by the indicators of the graph's connected components (`null_space`): for
wrap-around centred differences on an even grid the seed's four constants ``h00, h10, h01, h11``
(Section 3.2). The normal equations of a masked or regularized objective have the components of a
larger graph (`objective_components`). Sums over components, their spread back to the pixels and
component means (the projection off the null space) serve the gauge, the coarse correction of CG
and the checkerboard measure.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import cast

import jax
import jax.numpy as jnp
import numpy as np
import scipy.sparse
import scipy.sparse.csgraph

from ._discretization import GRAPH_SCHEMES, Discretization
from ._gradient import axis_stencils, smoothed_reads, valid_mask, y_frame
from ._objective import SECOND_DIFFERENCE, curvature_counts
from ._product_null_space import ProductNullSpace, product_null_space
from ._stencil import components_1d


@dataclasses.dataclass(frozen=True, eq=False)
class NullSpace:
    """The free constants of a discretization on a shape: the null space of its gradient.

    The gradient is the weighted incidence matrix of a graph on the pixels (see `_stencil`), so its
    null space is spanned by the indicators of the graph's connected components. The graph is the
    product of a row's and a column's, so a component is a pair of 1-D ones: `row_labels` ``(H,)``
    and `column_labels` ``(W,)`` name them, `labels` ``(H, W)`` (made when first read) each
    pixel's, ``row · n + column``. `root_pixels` are the ``(row, column)`` where the telescoping
    inverse takes each component's constant. For wrap-around centred differences on an even grid
    these are the seed's ``h00, h10, h01, h11`` (Section 3.2).
    """

    row_labels: np.ndarray
    column_labels: np.ndarray
    root_pixels: tuple[tuple[int, int], ...]

    @property
    def dimension(self) -> int:
        return len(self.root_pixels)

    @functools.cached_property
    def labels(self) -> np.ndarray:
        # One byte a pixel where the count allows: the null space is cached for the process.
        dtype = label_dtype(self.dimension)
        columns = dtype(int(self.column_labels.max()) + 1)
        labels = self.row_labels.astype(dtype)[:, None] * columns + self.column_labels.astype(dtype)[None, :]
        labels.setflags(write=False)
        return labels

    def sizes(self) -> np.ndarray:
        """The number of pixels of each component, ``(dimension,)``."""
        return _separable_sizes((self.row_labels, self.column_labels))

    def sums(self, h: jax.Array) -> jax.Array:
        """``Uᵀ h``, `component_sums` from the two factors (no image of labels is made)."""
        if self.dimension == 1:
            return jnp.sum(h, axis=(-2, -1))[..., None]
        return _separable_sums(h, (self.row_labels, self.column_labels), self.dimension)

    @property
    def phase_periods(self) -> tuple[int, int] | None:
        """``(a, b)`` if each component is a phase class ``(i mod a, j mod b)`` (the centred
        parity classes, `a` and `b` in {1, 2}), else `None`."""
        periods = (_period(self.row_labels), _period(self.column_labels))
        return None if None in periods else cast("tuple[int, int]", periods)

    def sums_of_phases(self, phases: jax.Array) -> jax.Array:
        """`sums` from the sums of each phase ``(..., a · b)`` (`phase_periods`), put in label order."""
        periods = self.phase_periods
        assert periods is not None
        return _in_label_order(phases, (self.row_labels, self.column_labels), periods, self.dimension)

    def basis(self, dtype=np.float64) -> np.ndarray:
        """An orthonormal basis, shape ``(dimension, H, W)``."""
        onehot = (self.labels[None] == np.arange(self.dimension)[:, None, None]).astype(dtype)
        return onehot / np.sqrt(onehot.sum(axis=(1, 2), keepdims=True))

    def project_out(self, h: jax.Array) -> jax.Array:
        """`h` minus its orthogonal projection on the null space (each component's mean removed),
        on any leading batch axes."""
        return projected_out(self, h)

    def _minus_projection(self, h: jax.Array) -> jax.Array:
        return h - component_means(h, self.labels, self.dimension)


@functools.partial(jax.jit, static_argnums=0)
def projected_out(space: NullSpace | ProductNullSpace, h: jax.Array) -> jax.Array:
    """`project_out`, compiled once per null space (each is made once per rule and shape, and
    hashed by identity) and input shape: eagerly, each sum and spread would be compiled alone."""
    return space._minus_projection(h)  # pyright: ignore[reportPrivateUsage]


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
    # Checked a band of rows at a time: the labels of a large map are not copied whole.
    for start in range(0, labels.shape[0], _BAND):
        band = slice(start, start + _BAND)
        if not np.array_equal(labels[band], rows[band, None] * width_count + columns[None, :]):
            return None
    return rows, columns


#: Rows per band of `separable_labels`' check.
_BAND = 256


def _period(labels: np.ndarray) -> int | None:
    """``a`` if `labels` along an axis repeat with period ``a`` dividing its length, their first
    ``a`` a permutation of ``0 … a-1`` (the centred parity classes, in either order), else `None`."""
    period = int(labels.max()) + 1
    first = labels[:period]
    if labels.size % period or not np.array_equal(np.sort(first), np.arange(period)):
        return None
    return period if np.array_equal(labels, np.tile(first, labels.size // period)) else None


def phase_labels(labels: np.ndarray, count: int) -> tuple[int, int, np.ndarray] | None:
    """``(a, b, phase_of)`` if every pixel with a label (≥ 0) has the label of its phase
    ``(i mod a, j mod b)``, one label per phase, for ``a, b`` in {1, 2} dividing the grid's
    sides: the centred parity classes on a mask each of whose classes is one component.
    `phase_of` ``(count,)`` is each label's phase ``(i mod a) · b + j mod b``. Else `None`."""
    height, width = labels.shape
    for a, b in ((1, 1), (1, 2), (2, 1), (2, 2)):
        if a * b < count or height % a or width % b:
            continue
        phase_of = np.full(count, -1)
        for phase in range(a * b):
            inside = labels[phase // b :: a, phase % b :: b]
            label = int(inside.max())
            if label < 0:  # no labelled pixel in this phase
                continue
            if int(np.min(inside, where=inside >= 0, initial=label)) != label or phase_of[label] >= 0:
                break
            phase_of[label] = phase
        else:
            if (phase_of >= 0).all():
                return a, b, phase_of
    return None


def _in_label_order(phases: jax.Array, separable: tuple[np.ndarray, np.ndarray], periods, count: int) -> jax.Array:
    """Sums by phase ``(..., a · b)`` as the sums of the components ``(..., count)`` whose labels
    along each axis repeat with those periods."""
    a, b = periods
    phases = phases.reshape((*phases.shape[:-1], a, b))
    row_order, column_order = (np.argsort(axis[:period]) for axis, period in zip(separable, periods, strict=True))
    return phases[..., row_order, :][..., column_order].reshape((*phases.shape[:-2], count))


def _phase_sums(h: jax.Array, a: int, b: int) -> jax.Array:
    """The sums of `h` over each phase ``(i mod a, j mod b)``, shape ``(..., a · b)``: rows
    first, since a reduction over a leading axis of whole rows vectorizes, where one over the
    interleaved ``(H/a, a, W/b, b)`` blocks runs four times slower."""
    batch, (height, width) = h.shape[:-2], h.shape[-2:]
    rows = jnp.sum(h.reshape((*batch, height // a, a, width)), axis=-3)
    return jnp.sum(rows.reshape((*batch, a, width // b, b)), axis=-2).reshape((*batch, a * b))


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
        return _separable_sums(h, separable, count)
    phased = phase_labels(labels, count) if 1 < count <= FEW_COMPONENTS else None
    if phased is not None:  # one read of h, where masked sums read it once per component
        a, b, phase_of = phased
        return _phase_sums(jnp.where(labels >= 0, h, 0), a, b)[..., phase_of]
    if count <= FEW_COMPONENTS:
        return jnp.stack([jnp.sum(jnp.where(labels == c, h, 0), axis=pixels) for c in range(count)], axis=-1)
    # Pixels in no component are summed into an extra segment, which is dropped.
    ids = np.where(labels >= 0, labels, count).reshape(-1)
    flat = jnp.moveaxis(h.reshape((*h.shape[:-2], -1)), -1, 0)
    return jnp.moveaxis(jax.ops.segment_sum(flat, ids, count + 1)[:count], 0, -1)


def _separable_sizes(separable: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """The pixel count of each label ``rows[:, None] · n + columns``, given as ``(rows, columns)``,
    from the counts along each axis."""
    rows, columns = separable
    return np.outer(np.bincount(rows), np.bincount(columns)).reshape(-1)


def _separable_sums(h: jax.Array, separable: tuple[np.ndarray, np.ndarray], count: int) -> jax.Array:
    """`component_sums` of labels ``rows[:, None] · n + columns``, given as ``(rows, columns)``."""
    a, b = (_period(axis) for axis in separable)
    if a is not None and b is not None:  # periodic labels (the centred parity classes)
        # The sums come by phase (i mod a, j mod b) and are put in label order.
        return _in_label_order(_phase_sums(h, a, b), separable, (a, b), count)
    rows, columns = (_one_hot(axis, h.dtype) for axis in separable)
    sums = jnp.einsum("...hw,wb,ha->...ab", h, columns, rows)
    return sums.reshape((*h.shape[:-2], count))


def spread_components(values: jax.Array, labels: np.ndarray, count: int) -> jax.Array:
    """``U c``: each pixel gets its component's entry of `values` ``(..., count)``; 0 in none."""
    separable = separable_labels(labels) if count > 1 else None
    if separable is not None:
        rows, columns = separable
        table = values.reshape((*values.shape[:-1], int(rows.max()) + 1, int(columns.max()) + 1))
        return jnp.take(jnp.take(table, rows, axis=-2), columns, axis=-1)
    phased = phase_labels(labels, count) if 1 < count <= FEW_COMPONENTS else None
    if phased is not None:
        a, b, phase_of = phased
        height, width = labels.shape
        by_phase = jnp.zeros((*values.shape[:-1], a * b), values.dtype).at[..., phase_of].set(values)
        tile = by_phase.reshape((*values.shape[:-1], 1, a, 1, b))
        tiled = jnp.broadcast_to(tile, (*values.shape[:-1], height // a, a, width // b, b))
        return jnp.where(labels >= 0, tiled.reshape((*values.shape[:-1], height, width)), 0)
    if count <= FEW_COMPONENTS:
        return sum(
            (jnp.where(labels == c, values[..., c, None, None], 0) for c in range(1, count)),
            jnp.where(labels == 0, values[..., 0, None, None], 0),
        )
    padded = jnp.concatenate([values, jnp.zeros_like(values[..., :1])], axis=-1)
    return padded[..., np.where(labels >= 0, labels, count)]


def component_regions(null_labels: np.ndarray, null_count: int, region_labels: np.ndarray, region_count: int):
    """The size of each null-space component of a masked grid, the region it lies in and each
    region's size."""
    counted = null_labels >= 0
    sizes = np.bincount(null_labels[counted], minlength=null_count)
    # Each null-space component lies in one region: any of its pixels names it.
    region_of = np.zeros(null_count, int)
    region_of[null_labels[counted]] = region_labels[counted]
    return sizes, region_of, np.bincount(region_of, weights=sizes, minlength=region_count)


def component_means(h: jax.Array, labels: np.ndarray, count: int) -> jax.Array:
    """Each pixel's mean of `h` over its component: `labels` ``(H, W)`` names components
    ``0 … count-1``, or -1 for a pixel in none, which gets 0. `h` may have leading batch axes."""
    if count == 1 and labels.min() == 0:  # every pixel in the one component (no image of booleans)
        return jnp.broadcast_to(jnp.mean(h, axis=(-2, -1), keepdims=True), h.shape)
    separable = separable_labels(labels)
    # Each component a product of the axes' components: its size from theirs, without a copy of
    # the labels (every label present, as in a null space; otherwise counted pixel by pixel).
    sizes = None if separable is None else _separable_sizes(separable)
    if sizes is None or sizes.size != count:
        sizes = np.bincount(labels[labels >= 0], minlength=count)
    sizes = np.maximum(sizes, 1)
    means = component_sums(h, labels, count) / jnp.asarray(sizes, h.dtype)
    return spread_components(means, labels, count)


@functools.lru_cache(maxsize=128)
def null_space(disc: Discretization, shape: tuple[int, int]) -> NullSpace | ProductNullSpace:
    """The free constants of `disc` on `shape` ``(H, W)``: how many, where, and a basis.

    For the difference schemes, the components of the gradient's graph (`graph_null_space`); for
    the smoothed and spectral operators, the product form of `product_null_space`.
    """
    height, width = disc.check_shape(tuple(shape))
    if disc.scheme not in GRAPH_SCHEMES:
        return product_null_space(disc, (height, width))
    return graph_null_space(disc, (height, width))


@functools.lru_cache(maxsize=128)
def graph_null_space(disc: Discretization, shape: tuple[int, int]) -> NullSpace:
    """`null_space` of the difference schemes, whose gradient is the incidence of a graph.

    The 2-D graph is the product of the x graph along each row and the y graph along each column,
    so its components are the pairs of 1-D components: the dimension is the product of the 1-D
    counts.
    """
    height, width = shape
    lab_x = components_1d(disc.scheme, disc.boundary, width)
    lab_y = components_1d(disc.scheme, disc.boundary, height)
    n_x = int(lab_x.max()) + 1
    roots_x = [int(np.nonzero(lab_x == c)[0][0]) for c in range(n_x)]
    roots_y = [int(np.nonzero(lab_y == c)[0][0]) for c in range(int(lab_y.max()) + 1)]
    if disc.y_up:
        lab_y = lab_y[::-1]
        roots_y = [height - 1 - r for r in roots_y]
    roots = tuple((ry, rx) for ry in roots_y for rx in roots_x)
    return NullSpace(lab_y, lab_x, roots)


def label_dtype(count: int) -> type[np.signedinteger]:
    """The smallest signed integer type for labels ``-1 … count-1``."""
    for dtype in (np.int8, np.int16, np.int32):
        if count <= np.iinfo(dtype).max:
            return dtype
    return np.int64


def single_component(shape: tuple[int, int]) -> np.ndarray:
    """Label 0 on every pixel: a read-only broadcast of one byte, not an image of labels."""
    return np.broadcast_to(np.int8(0), shape)


def objective_components(disc: Discretization, shape, mask: np.ndarray | None, weight: float):
    """Label each pixel inside `mask` by the connected component of the objective's graph.

    The graph joins the two samples of every counted slope equation and, when ``λ > 0``, the three
    samples of every counted second difference. Its components span the null space of the normal
    equations; the gauge gives each one mean height 0. Pixels outside the mask get label -1.
    Unmasked wrap-around rules take the gradient's own components (see below). Computed once per
    (discretization, shape, mask, ``λ > 0``); the labels are read-only.
    """
    return _objective_components(disc, tuple(shape), packed_mask(mask), weight > 0)


def packed_mask(mask: np.ndarray | None) -> bytes | None:
    """`mask` as a key of a cache: its bits packed (`unpacked_mask` reverses it)."""
    return None if mask is None else np.packbits(np.asarray(mask, bool)).tobytes()


def unpacked_mask(packed: bytes | None, shape: tuple[int, int]) -> np.ndarray | None:
    if packed is None:
        return None
    height, width = shape
    return np.unpackbits(np.frombuffer(packed, np.uint8), count=height * width).reshape(shape).astype(bool)


@functools.lru_cache(maxsize=64)
def _objective_components(disc: Discretization, shape, packed: bytes | None, regularized: bool):
    height, width = shape
    mask = unpacked_mask(packed, shape)
    weight = 1.0 if regularized else 0.0
    if disc.scheme not in GRAPH_SCHEMES:
        # No graph: with the regularizer only the constant is free (the curvature's null space,
        # the affine functions, meets the gradient's in the constants alone); without it, the
        # gradient's whole null space, which has no labels (see `ProductNullSpace`). Under a
        # mask each region that the counted equations and second differences join keeps its
        # constant.
        if weight == 0:
            raise ValueError(f"the null space of scheme={disc.scheme!r} is not a set of components.")
        if mask is None:
            return single_component(shape), 1
    if mask is None and (weight == 0 or disc.periodic):
        # Under wrap-around the regularizer is circulant: it maps the complement of the
        # gradient's null space to itself, so the exact solution has no component in that null
        # space (the centred checkerboards), and the gauge sets each one to 0 exactly.
        ns = graph_null_space(disc, shape)
        return np.asarray(ns.labels), ns.dimension
    if mask is None:
        return single_component(shape), 1
    m = np.asarray(mask, bool)
    index = np.arange(height * width).reshape(shape)
    a, b = _equation_edges(disc, shape, m, index)
    if weight > 0:
        for axis, counts in zip((1, 0), curvature_counts(disc, m), strict=True):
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


def _equation_edges(disc: Discretization, shape, mask: np.ndarray, index: np.ndarray) -> tuple[list, list]:
    """The pairs of pixels (flat `index`) that a counted slope equation joins: its two samples,
    or for a smoothed operator each sample it reads and its first (`smoothed_reads`)."""
    mx, my = valid_mask(disc, shape, mask)
    if disc.scheme not in GRAPH_SCHEMES:
        a, b = [], []
        for valid, (_, reads) in zip((mx, my), smoothed_reads(disc, shape), strict=True):
            first = np.broadcast_to(index[reads[0]], shape)[valid]
            for rows, cols in reads[1:]:
                a.append(first)
                b.append(np.broadcast_to(index[rows, cols], shape)[valid])
        return a, b
    st_x, st_y = axis_stencils(disc, shape)
    rows_y = y_frame(disc, index)
    my_frame = y_frame(disc, my)
    return [index[:, st_x.plus][mx], rows_y[st_y.plus, :][my_frame]], [
        index[:, st_x.minus][mx],
        rows_y[st_y.minus, :][my_frame],
    ]
