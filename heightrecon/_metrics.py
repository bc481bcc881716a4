"""Reconstruction error measured modulo the free constants."""

from __future__ import annotations

import jax.numpy as jnp

from ._arrays import Height, HeightLike, Scalar
from ._discretization import Discretization
from ._null_space import null_space
from ._validate import as_float_array


def error_modulo_null_space(estimate: HeightLike, truth: HeightLike, disc: Discretization) -> Height:
    """``estimate - truth`` with its component in the null space of the gradient removed.

    No normal map can tell heights that differ by a null-space vector apart (the seed's free
    constants), so errors are compared after projecting it out: each component's mean error is
    subtracted.
    """
    estimate = as_float_array(estimate, "estimate")
    truth = as_float_array(truth, "truth")
    if estimate.shape[-2:] != truth.shape[-2:]:
        raise ValueError(f"estimate {estimate.shape} and truth {truth.shape} must have one shape.")
    return null_space(disc, tuple(truth.shape[-2:])).project_out(estimate - truth)


def rmse_modulo_null_space(estimate: HeightLike, truth: HeightLike, disc: Discretization) -> Scalar:
    """Root-mean-square of `error_modulo_null_space`."""
    error = error_modulo_null_space(estimate, truth, disc)
    return jnp.sqrt(jnp.mean(error**2, axis=(-2, -1)))
