"""Least squares for one-sided differences with the heights on the boundary given (Dirichlet),
solved exactly with the DST-I."""

from __future__ import annotations

from typing import ClassVar

from .._objective import objective_operator
from .._problem import Problem
from .._solution import AbstractMethod, Reconstruction
from .._spectral import SeparableInverse, sine_eigenvalues, sine_solve
from ._common import boundary_field, finish, refuse_prior, require_plain


class DST(AbstractMethod):
    """Least squares ``min ‖D h − g‖²`` over the differences that exist (free boundary, one-sided,
    Eq 3), with ``h`` given on the first and last rows and columns (`boundary_heights`).

    Write ``h = b + u``, with ``b`` the given heights on that ring (0 inside) and ``u`` the inner
    heights. The normal equations of ``u`` are ``(DᵀD u)_inner = (Dᵀ g − DᵀD b)_inner``, and on the
    inner pixels ``DᵀD`` is ``σx² Lx + σy² Ly``, with ``L`` the path Laplacian ``tridiag(-1, 2, -1)``
    of each axis' inner samples (their end neighbours are given): diagonal in the DST-I basis,
    eigenvalues `sine_eigenvalues`, all positive. So ``u = S⁻¹(S r / e)``: exact, with no free
    constant (the survey of normal integration's DST solve).
    """

    name: ClassVar[str] = "dst"
    spreads_every_slope: ClassVar[bool] = True

    def check(self, problem: Problem) -> None:
        disc = problem.disc
        if problem.boundary_heights is None:
            raise ValueError(
                "method 'dst' solves for heights given on the boundary: pass boundary_heights "
                "(0, or an array), or use method='dct' for a free boundary."
            )
        if disc.scheme != "one-sided" or disc.boundary != "free":
            raise ValueError(
                f"method 'dst' solves one-sided differences on a free boundary with heights given on "
                f"it, not {disc.scheme} differences with boundary {disc.boundary!r}; use method='cg' "
                "(or 'auto')."
            )
        require_plain(problem, self.name)
        refuse_prior(problem, self.name)

    def solve(self, problem: Problem) -> Reconstruction:
        disc, (height, width) = problem.disc, problem.shape
        sx, sy = disc.scale
        given = boundary_field(problem)
        rhs = problem.slope_divergence() - objective_operator(disc, problem.shape)(given)
        inverse = SeparableInverse(sx**2 * sine_eigenvalues(width), sy**2 * sine_eigenvalues(height))
        inner = sine_solve(rhs[..., 1:-1, 1:-1], inverse)
        h = given.at[..., 1:-1, 1:-1].set(inner.astype(given.dtype))
        return finish(h, problem, method=self.name, gauge="heights given on the boundary (Dirichlet)")
