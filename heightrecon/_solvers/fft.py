"""Least squares under wrap-around, solved exactly with one real FFT pair."""

from __future__ import annotations

from typing import ClassVar

from .._problem import Problem
from .._solution import AbstractMethod, Reconstruction
from .._spectral import fourier_solve
from ._common import (
    check_weight,
    finish,
    inverse_symbol,
    regularization_weight,
    require_plain,
)


class FFT(AbstractMethod):
    """Least squares ``min ‖D h − g‖² + λ R(h)`` for wrap-around rules (Eq 8, 11), solved exactly.

    ``DᵀD`` and the regularizer ``R`` (see `heightrecon._objective`) are circulant, so the
    normal equations are diagonal in Fourier space: ``ĥ = FFT(Dᵀ g) / (|Ŝ|² + λ R̂)``, with ``Dᵀ g``
    computed by the stencil and one rfft2/irfft2 pair. Frequencies where the symbol vanishes get
    ``ĥ = 0``: the mean height is 0, and with ``λ = 0`` each of the centred scheme's four parity
    classes has mean 0 (the minimum-norm solution).

    - `regularization`: the weight ``λ``; `None` takes `default_weight` from the map's quantization
      step (0 for one-sided schemes and float maps).
    """

    regularization: float | None = None
    name: ClassVar[str] = "fft"

    def __check_init__(self):
        check_weight(self.regularization)

    def check(self, problem: Problem) -> None:
        if problem.disc.boundary != "wrap":
            fits = "'dct'" if problem.disc.scheme == "one-sided" and problem.disc.boundary == "free" else "'cg'"
            raise ValueError(
                f"method 'fft' needs a wrap-around boundary, not {problem.disc.boundary!r}; use "
                f"method={fits} (or 'auto')."
            )
        require_plain(problem, self.name)

    def weight(self, problem: Problem) -> float:
        return regularization_weight(self.regularization, problem)

    def solve(self, problem: Problem) -> Reconstruction:
        weight = self.weight(problem)
        rhs = problem.slope_divergence()
        h = fourier_solve(rhs, inverse_symbol(problem, weight), problem.shape).astype(problem.p.dtype)
        return finish(h, problem, method=self.name, gauge=describe_gauge(problem, weight))


def describe_gauge(problem: Problem, weight: float) -> str:
    if problem.disc.scheme == "centred" and weight > 0:
        return (
            f"mean height 0; the centred checkerboard modes fixed by the curvature regularizer (lambda = {weight:.3g})"
        )
    if problem.disc.scheme == "centred":
        return "minimum norm: mean 0 on each null-space component (parity class)"
    return "mean height 0"
