"""Least squares for one-sided differences on a free boundary, solved exactly with the DCT-II."""

from __future__ import annotations

from typing import ClassVar

from .._problem import Problem
from .._solution import AbstractMethod, Reconstruction
from .._spectral import SeparableInverse, cosine_solve, dct_eigenvalues
from ._common import (
    PRIOR_GAUGE,
    finish,
    prior_inverse_symbols,
    refuse_boundary_heights,
    require_plain,
    require_uniform_prior,
)


class DCT(AbstractMethod):
    """Least squares ``min ‖D h − g‖²`` over the differences that exist (free boundary), one-sided.

    ``DᵀD`` is then the Neumann Laplacian, diagonal in the orthonormal DCT-II basis:
    ``h = IDCT(DCT(Dᵀ g) / e)``, with the eigenvalues ``e`` read off the operator. The one zero
    eigenvalue (the constant) gets coefficient 0: mean height 0. With a depth prior of one
    weight ``w``, ``(DᵀD + w) h = Dᵀ g + w d`` has eigenvalues ``e + w``: no free constant.
    """

    name: ClassVar[str] = "dct"
    spreads_every_slope: ClassVar[bool] = True

    @property
    def solves_from_divergence(self) -> bool:
        return True

    def check(self, problem: Problem) -> None:
        disc = problem.disc
        if disc.scheme != "one-sided" or disc.boundary != "free":
            fits = "'fft'" if disc.boundary == "wrap" else "'cg'"
            raise ValueError(
                f"method 'dct' solves one-sided differences on a free boundary, not {disc.scheme} "
                f"differences with boundary {disc.boundary!r}; use method={fits} (or 'auto')."
            )
        require_plain(problem, self.name)
        refuse_boundary_heights(problem, self.name)
        require_uniform_prior(problem, self.name)

    def solve(self, problem: Problem) -> Reconstruction:
        ex, ey = dct_eigenvalues(problem.disc, problem.shape)
        dtype = problem.p.dtype
        if problem.prior_uniform is not None:  # screened Poisson: DᵀD + w, no null eigenvalue
            slopes, depth = prior_inverse_symbols(ex, ey, (ex, ey), problem.prior_uniform)
            h = cosine_solve(problem.slope_divergence(), slopes) + cosine_solve(problem.prior_right_hand_side(), depth)
            h = h.astype(dtype)
            return finish(h, problem, method=self.name, gauge=PRIOR_GAUGE)
        # The constant's eigenvalue is zero up to rounding: the only one the inverse sets to 0.
        inverse = SeparableInverse.pseudo_inverse(ex, ey)
        rhs = problem.slope_divergence()
        h = cosine_solve(rhs, inverse).astype(dtype)
        return finish(h, problem, method=self.name, gauge="mean height 0")
