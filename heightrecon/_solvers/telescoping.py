"""The exact telescoping inverse as a reconstruction method."""

from __future__ import annotations

from typing import ClassVar

import jax.numpy as jnp

from .._operators import null_space
from .._solution import AbstractMethod, Problem, Reconstruction, checkerboard_offsets, gradient_rms
from .._telescoping import telescope


class Telescoping(AbstractMethod):
    """The exact inverse of Section 3: telescoping sums along rows and columns.

    Exact on noise-free maps for every scheme and boundary rule; on quantized maps the noise
    accumulates along each sum as a random walk. The free constants are the heights at the root
    pixels: given, or chosen as the seed does (``h00``, default 0, then the one-sided rule of
    Section 3.2). Needs every pixel, so no mask and no weights.
    """

    h00: float = 0.0
    name: ClassVar[str] = "telescoping"

    def check(self, problem: Problem) -> None:
        if problem.mask is not None or problem.weights_p is not None:
            raise ValueError(
                "Telescoping integrates every row and column, so it takes no mask or weights. "
                "Use method='cg' for masked or weighted maps."
            )

    def solve(self, problem: Problem) -> Reconstruction:
        disc = problem.disc
        h, constants, row_res, col_res = telescope(
            problem.p, problem.q, disc, problem.free_constants, self.h00
        )
        gauge = "user-given heights at the root pixels" if problem.free_constants is not None else (
            f"h00 = {self.h00:g}; other constants by the seed's one-sided rule (Section 3.2)"
        )
        zero = jnp.zeros(h.shape[:-2], h.dtype)
        checkerboard, checkerboard_limit = checkerboard_offsets(h, problem)
        return Reconstruction(
            height=h,
            free_constants=constants,
            gradient_residual=gradient_rms(h, problem),
            row_residuals=row_res,
            column_residuals=col_res,
            converged=jnp.ones(h.shape[:-2], bool),
            iterations=jnp.zeros(h.shape[:-2], jnp.int32),
            solver_residual=zero,
            checkerboard=checkerboard,
            checkerboard_limit=checkerboard_limit,
            method=self.name,
            gauge=gauge,
            root_pixels=null_space(disc, problem.shape).root_pixels,
        )
