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

import jax
import jax.numpy as jnp
import numpy as np
import scipy.sparse
import scipy.sparse.csgraph

from ._discretization import Discretization
from ._gradient import axis_stencils, valid_mask, y_frame
from ._objective import SECOND_DIFFERENCE, curvature_counts
from ._stencil import components_1d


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
        return sums.reshape((*h.shape[:-2], count))
    if count <= FEW_COMPONENTS:
        return jnp.stack([jnp.sum(jnp.where(labels == c, h, 0), axis=pixels) for c in range(count)], axis=-1)
    # Pixels in no component are summed into an extra segment, which is dropped.
    ids = np.where(labels >= 0, labels, count).reshape(-1)
    flat = jnp.moveaxis(h.reshape((*h.shape[:-2], -1)), -1, 0)
    return jnp.moveaxis(jax.ops.segment_sum(flat, ids, count + 1)[:count], 0, -1)


def spread_components(values: jax.Array, labels: np.ndarray, count: int) -> jax.Array:
    """``U c``: each pixel gets its component's entry of `values` ``(..., count)``; 0 in none."""
    separable = separable_labels(labels) if count > 1 else None
    if separable is not None:
        rows, columns = separable
        table = values.reshape((*values.shape[:-1], int(rows.max()) + 1, int(columns.max()) + 1))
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
    if disc.y_up:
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
    mask = (
        None
        if packed_mask is None
        else np.unpackbits(np.frombuffer(packed_mask, np.uint8), count=height * width).reshape(shape).astype(bool)
    )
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
    rows_y = y_frame(disc, index)
    my_frame = y_frame(disc, my)
    a = [index[:, st_x.plus][mx], rows_y[st_y.plus, :][my_frame]]
    b = [index[:, st_x.minus][mx], rows_y[st_y.minus, :][my_frame]]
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
