"""Reconstruction error measured modulo what no slope can tell: the free constants."""

from __future__ import annotations

import functools
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np

from ._arrays import Height, HeightLike, MaskLike, Scalar
from ._discretization import GRAPH_SCHEMES, Discretization
from ._null_space import component_means, label_dtype, null_space, objective_components
from ._problem import StaticArray
from ._validate import as_float_array

#: What `rmse` removes from the error before measuring it.
Remove = Literal["mean", "null space"]


def error_modulo_null_space(estimate: HeightLike, truth: HeightLike, disc: Discretization) -> Height:
    """``estimate - truth`` with its component in the null space of the gradient removed.

    No normal map can tell heights that differ by a null-space vector apart (the seed's free
    constants), so errors are compared after projecting it out: each component's mean error is
    subtracted.
    """
    estimate, truth = _checked_pair(estimate, truth)
    return _error_modulo_null_space(estimate, truth, disc)


def rmse_modulo_null_space(estimate: HeightLike, truth: HeightLike, disc: Discretization) -> Scalar:
    """Root-mean-square of `error_modulo_null_space`."""
    estimate, truth = _checked_pair(estimate, truth)
    return _rmse_modulo_null_space(estimate, truth, disc)


def _checked_pair(estimate: HeightLike, truth: HeightLike):
    estimate = as_float_array(estimate, "estimate")
    truth = as_float_array(truth, "truth")
    if estimate.shape[-2:] != truth.shape[-2:]:
        raise ValueError(f"estimate {estimate.shape} and truth {truth.shape} must have one shape.")
    return estimate, truth


# Each compiled once per shape and rule: eagerly, every sum and spread of the projection would be.
@functools.partial(jax.jit, static_argnums=2)
def _error_modulo_null_space(estimate: jax.Array, truth: jax.Array, disc: Discretization) -> jax.Array:
    return null_space(disc, tuple(truth.shape[-2:])).project_out(estimate - truth)


@functools.partial(jax.jit, static_argnums=2)
def _rmse_modulo_null_space(estimate: jax.Array, truth: jax.Array, disc: Discretization) -> jax.Array:
    error = _error_modulo_null_space(estimate, truth, disc)
    return jnp.sqrt(jnp.mean(error**2, axis=(-2, -1)))


def rmse(
    estimate: HeightLike,
    truth: HeightLike,
    *,
    mask: MaskLike | None = None,
    remove: Remove = "mean",
    disc: Discretization | None = None,
) -> Scalar:
    """Root-mean-square of ``estimate - truth`` over `mask` after removing what the slopes leave
    free.

    - ``remove="mean"``: the best constant fit, as the normal-integration survey measures it (one
      constant, whatever the rule).
    - ``remove="null space"``: every free constant of `disc` (Section 3): the mean of each
      connected component of its masked gradient (four for centred differences on a full grid).

    Pixels outside `mask` are not read: they may hold NaN, as a masked `reconstruct` leaves them.
    """
    estimate = as_float_array(estimate, "estimate")
    truth = as_float_array(truth, "truth")
    shape = tuple(truth.shape[-2:])
    if tuple(estimate.shape[-2:]) != shape:
        raise ValueError(f"estimate {estimate.shape} and truth {truth.shape} must have one shape.")
    inside = np.ones(shape, bool) if mask is None else np.asarray(mask)
    if inside.dtype != bool or inside.shape != shape:
        raise ValueError(f"mask must be a boolean array of shape {shape}; got {inside.dtype} {inside.shape}.")
    if not inside.any():
        raise ValueError("mask selects no pixel; pass a mask with some True values.")
    if remove == "mean":
        labels, count = np.where(inside, 0, -1), 1
    elif remove == "null space":
        if disc is None:
            raise ValueError('remove="null space" needs the disc whose free constants to remove; pass disc=.')
        if disc.scheme not in GRAPH_SCHEMES:  # a product null space: no components to average
            if mask is not None:
                raise ValueError(f'remove="null space" under a mask needs a difference scheme, not {disc.scheme!r}.')
            return rmse_modulo_null_space(estimate, truth, disc)
        labels, count = objective_components(disc, shape, None if mask is None else inside, 0.0)
    else:
        raise ValueError(f'remove must be "mean" or "null space"; got {remove!r}.')
    labels = np.where(inside, labels, -1).astype(label_dtype(count))
    return _rmse_by_components(estimate, truth, StaticArray(labels), count)


@functools.partial(jax.jit, static_argnums=(2, 3))
def _rmse_by_components(estimate: jax.Array, truth: jax.Array, labels: StaticArray, count: int) -> jax.Array:
    """`rmse` once each pixel's component is known (-1 outside the mask): one compiled function
    per labelling, where eagerly each sum and spread of the component means would be one."""
    inside = labels.array >= 0
    error = jnp.where(inside, estimate, 0) - jnp.where(inside, truth, 0)
    error = jnp.where(inside, error - component_means(error, labels.array, count), 0)
    return jnp.sqrt(jnp.sum(error**2, axis=(-2, -1)) / int(inside.sum()))
