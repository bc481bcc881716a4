"""The centred checkerboards the slopes leave free, chosen by the least curvature.

Centred differences cannot see their four parity classes (Section 3.2), nor, under a mask or a
boundary that does not wrap around, the classes' offsets within each region. The curvature
regularizer ``R`` (`heightrecon._objective`) does see them: restricted to the span of the
classes' indicators ``U``, it is the small matrix ``Uᵀ RᵀUR U``, which depends on the rule,
shape and mask only. Its pseudo-inverse serves three purposes:

- CG's coarse correction solves the regularized system exactly on that span;
- an unregularized solve (a float map) takes, of its least-squares heights, the least curved
  (`least_curvature_completion`): the limit ``λ → 0`` of the regularized solution;
- `Reconstruction.checkerboard` measures how far a result's offsets lie from that choice
  (`least_curvature_shift`), which is what the slopes and smoothness cannot account for.

Under wrap-around without a mask the classes are Fourier modes of ``R``, and the least-curvature
offsets are the minimum-norm ones (all classes of one mean): nothing here is needed there.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from ._discretization import Discretization
from ._null_space import (
    component_means,
    component_regions,
    component_sums,
    objective_components,
    packed_mask,
    separable_labels,
    spread_components,
    unpacked_mask,
)
from ._objective import objective_operator

#: The most gradient null modes solved for densely (``count × count``).
MAX_COARSE_MODES = 256


def completes_by_curvature(disc: Discretization, shape, mask: np.ndarray | None) -> bool:
    """Whether the curvature chooses among null-space modes of the gradient: centred differences
    on a rule or mask under which their checkerboards are not Fourier modes (there the
    minimum-norm heights are already the least curved), at most `MAX_COARSE_MODES` of them."""
    if disc.scheme != "centred" or (mask is None and disc.periodic):
        return False
    _, count = objective_components(disc, shape, mask, 0.0)
    _, regions = objective_components(disc, shape, mask, 1.0)
    return regions < count <= MAX_COARSE_MODES


def least_curvature_shift(h: jax.Array, disc: Discretization, shape, mask: np.ndarray | None) -> jax.Array:
    """The shift ``(..., count)`` of each null-space component of the gradient that takes heights
    `h` to the least curvature ``‖U R h‖²``, with each region's mean kept (the components of the
    regularized objective): ``c = −(Uᵀ RᵀUR U)⁺ Uᵀ RᵀUR h``, read off one application of the
    regularizer, less its mean over each region weighted by the components' sizes."""
    labels, count = objective_components(disc, shape, mask, 0.0)
    regions, region_count = objective_components(disc, shape, mask, 1.0)
    inverse = jnp.asarray(coarse_inverse(disc, shape, mask, 1.0), h.dtype)
    shift = -(_curvature_sums(h, disc, shape, mask, labels, count) @ inverse)  # the inverse is symmetric
    sizes, region_of, region_sizes = component_regions(labels, count, regions, region_count)
    weights = jnp.asarray(sizes / region_sizes[region_of], h.dtype)
    region_means = jnp.zeros((*shift.shape[:-1], region_count), h.dtype).at[..., region_of].add(weights * shift)
    return shift - region_means[..., region_of]


def _curvature_sums(h: jax.Array, disc: Discretization, shape, mask, labels: np.ndarray, count: int) -> jax.Array:
    """``Uᵀ RᵀUR h``, the sums over the components of the regularizer applied to `h`.

    On an unmasked grid the components are products of the axes' (`separable_labels`) and the
    regularizer a sum over the axes, so the sums are ``U_yᵀ h (K_xᵀK_x U_x) + (K_yᵀK_y U_y)ᵀ h U_x``
    with ``K`` an axis' second difference: two products of the grid with thin constants. The
    regularizer's pass followed by the sums in one program ran 14 ms at 1024², XLA fusing the
    reduction into the stencil's boundary updates, against 1.5 ms for the two apart."""
    separable = separable_labels(labels) if mask is None else None
    if separable is None:
        curvature = objective_operator(disc, shape, mask=mask, weight=1.0, split=True)(h)[1]
        return component_sums(curvature, labels, count)
    one_hot_rows, one_hot_columns = _one_hot_axes(*separable)
    along_x = jnp.asarray(curvature_of_columns(one_hot_columns, disc.periodic), h.dtype)
    along_y = jnp.asarray(curvature_of_columns(one_hot_rows, disc.periodic), h.dtype)
    sums = jnp.asarray(one_hot_rows.T, h.dtype) @ (h @ along_x) + (along_y.T @ h) @ jnp.asarray(
        one_hot_columns, h.dtype
    )
    return sums.reshape((*h.shape[:-2], count))


def _one_hot_axes(rows: np.ndarray, columns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The one-hot matrices ``U_y`` ``(H, a)`` and ``U_x`` ``(W, b)`` of the axes' labels, float64."""

    def one_hot(axis: np.ndarray) -> np.ndarray:
        return (axis[:, None] == np.arange(int(axis.max()) + 1)).astype(np.float64)

    return one_hot(rows), one_hot(columns)


def curvature_of_columns(v: np.ndarray, periodic: bool) -> np.ndarray:
    """``KᵀK v`` for the columns of `v` ``(n, m)`` by slices, ``K`` the second difference on ``n``
    samples: every row when `periodic`, else the rows whose samples lie on the grid."""
    if periodic:
        kv = np.roll(v, 1, axis=0) - 2 * v + np.roll(v, -1, axis=0)
        return np.roll(kv, 1, axis=0) - 2 * kv + np.roll(kv, -1, axis=0)  # K is symmetric
    kv = v[:-2] - 2 * v[1:-1] + v[2:]  # rows 1 … n-2
    out = np.zeros_like(v)
    out[:-2] += kv
    out[1:-1] -= 2 * kv
    out[2:] += kv
    return out


def least_curvature_completion(h: jax.Array, disc: Discretization, shape, mask: np.ndarray | None) -> jax.Array:
    """Heights `h` of an unregularized least-squares solve, shifted within the gradient's null space
    (the centred parity classes) to the least curvature, and to mean 0 on each region the second
    differences join: the limit ``λ → 0`` of the regularized solution.

    The minimum-norm gauge gives every parity class mean 0, and a map whose surface is not
    periodic (a plane, under a free or duplicate rule or a mask) came back as a checkerboard of
    half a pixel's rise. The slopes do not change."""
    labels, count = objective_components(disc, shape, mask, 0.0)
    regions, region_count = objective_components(disc, shape, mask, 1.0)
    h = h + spread_components(least_curvature_shift(h, disc, shape, mask), labels, count)
    return h - component_means(h, regions, region_count)


def coarse_inverse(disc: Discretization, shape, mask: np.ndarray | None, weight: float) -> np.ndarray:
    """``(Uᵀ λR U)⁺``, formed in the default float dtype (float64 when it is enabled): that of
    ``λ = 1`` divided by ``λ``, so that CG's coarse correction and the least-curvature choice
    share one."""
    dtype = np.dtype(jnp.result_type(float)).name
    return _unit_coarse_inverse(disc, tuple(shape), packed_mask(mask), dtype) / weight


@functools.lru_cache(maxsize=32)
def _unit_coarse_inverse(disc: Discretization, shape, packed: bytes | None, dtype: str) -> np.ndarray:
    mask = unpacked_mask(packed, shape)
    labels, _ = objective_components(disc, shape, mask, 0.0)
    separable = separable_labels(labels) if mask is None else None
    if separable is not None:
        coarse = _separable_gram(*separable, disc.periodic)
    else:
        # Compiled and run as it stands, also while a solve is traced, whose constant it is
        # (under `jax.ensure_compile_time_eval` each of its operations would compile alone).
        coarse = np.asarray(_regularizer_gram.lower(disc, shape, packed, dtype).compile()(), np.float64)
    rcond = 10 * coarse.shape[0] * np.finfo(dtype).eps
    inverse = np.linalg.pinv((coarse + coarse.T) / 2, rcond=rcond, hermitian=True)
    inverse.setflags(write=False)
    return inverse


def _separable_gram(rows: np.ndarray, columns: np.ndarray, periodic: bool) -> np.ndarray:
    """``Uᵀ RᵀR U`` of components ``rows[:, None] · n + columns`` on an unmasked grid, from the
    axes' factors: ``U_yᵀU_y ⊗ U_xᵀ K_xᵀK_x U_x + U_yᵀ K_yᵀK_y U_y ⊗ U_xᵀU_x``, no basis on the
    grid (which held ``count`` grids)."""
    one_hot_rows, one_hot_columns = _one_hot_axes(rows, columns)
    along_x = one_hot_columns.T @ curvature_of_columns(one_hot_columns, periodic)
    along_y = one_hot_rows.T @ curvature_of_columns(one_hot_rows, periodic)
    return np.kron(one_hot_rows.T @ one_hot_rows, along_x) + np.kron(along_y, one_hot_columns.T @ one_hot_columns)


@functools.partial(jax.jit, static_argnums=(0, 1, 2, 3))
def _regularizer_gram(disc: Discretization, shape, packed: bytes | None, dtype: str) -> jax.Array:
    """``Uᵀ RᵀUR U``, row ``k`` the sums of ``RᵀUR u_k`` over the components."""
    mask = unpacked_mask(packed, shape)
    labels, count = objective_components(disc, shape, mask, 0.0)
    split = objective_operator(disc, shape, mask=mask, weight=1.0, split=True)
    basis = spread_components(jnp.eye(count, dtype=dtype), labels, count)  # u_k, (count, H, W)
    return component_sums(split(basis)[1], labels, count)
