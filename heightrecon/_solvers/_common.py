"""Pieces the least-squares methods share: the gauge, tolerances and the result."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .._operators import null_space
from .._solution import Problem, Reconstruction, checkerboard_offsets, gradient_rms


def default_rtol(dtype, size: int = 1, *, near_singular: bool = False) -> float:
    """Relative tolerance of iterative solves (on the preconditioned residual) on `size` pixels.

    Tight in float64. In float32 as tight as rounding allows: 1e-5, or 1e-4 for `near_singular`
    problems (centred differences without regularization, whose near-checkerboard modes put the
    floor at about 5e-5), and never below ``3e-8 √size``, as the floor grows with the grid
    (measured: 1e-5 is met at 2048², not at 4096²).
    """
    if jnp.dtype(dtype) == jnp.float64:
        return 1e-12
    return max(1e-4 if near_singular else 1e-5, 3e-8 * float(np.sqrt(size)))


def match_free_constants(h: jax.Array, problem: Problem) -> jax.Array:
    """Shift each null-space component of ``D`` so the heights at the root pixels equal the
    user's `free_constants`; exact reconstruction on noise-free maps."""
    ns = null_space(problem.disc, problem.shape)
    rows, cols = np.asarray(ns.root_pixels).T
    shift = problem.free_constants - h[..., rows, cols]
    return h + shift[..., ns.labels]


def finish(h: jax.Array, problem: Problem, *, method: str, gauge: str, converged=None,
           iterations=None, solver_residual=None) -> Reconstruction:
    """Apply user-given free constants and package the result."""
    if problem.free_constants is not None:
        h = match_free_constants(h, problem)
        gauge = "user-given heights at the root pixels"
    ns = null_space(problem.disc, problem.shape)
    rows, cols = np.asarray(ns.root_pixels).T
    batch = h.shape[:-2]
    checkerboard, checkerboard_limit = checkerboard_offsets(h, problem)
    return Reconstruction(
        height=h,
        free_constants=h[..., rows, cols],
        gradient_residual=gradient_rms(h, problem),
        row_residuals=None,
        column_residuals=None,
        converged=jnp.ones(batch, bool) if converged is None else converged,
        iterations=jnp.zeros(batch, jnp.int32) if iterations is None else iterations,
        solver_residual=jnp.zeros(batch, h.dtype) if solver_residual is None else solver_residual,
        checkerboard=checkerboard,
        checkerboard_limit=checkerboard_limit,
        method=method,
        gauge=gauge,
        root_pixels=ns.root_pixels,
    )
