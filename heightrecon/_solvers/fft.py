"""Least squares under wrap-around, solved exactly with one real FFT pair."""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from .._regularization import default_weight
from .._solution import AbstractMethod, Problem, Reconstruction
from .._spectral import SeparableInverse, fourier_solve, fourier_symbols
from ._common import finish


def check_weight(weight) -> None:
    if weight is not None and not (np.isfinite(weight) and weight >= 0):
        raise ValueError(f"regularization must be a non-negative number or None; got {weight!r}.")


def require_plain(problem: Problem, name: str) -> None:
    """Transform solvers need the whole grid with equal weights."""
    if problem.mask is not None or problem.weights_p is not None:
        raise ValueError(f"method {name!r} takes no mask or weights; use method='cg' (or 'auto').")


def inverse_symbol(problem: Problem, weight: float) -> SeparableInverse:
    """``1 / (|Ŝ|² + λ R̂)`` on the rfft2 grid, zero on the null frequencies of ``D`` (the gauge),
    whatever the regularizer adds there."""
    x_part, y_part = fourier_symbols(problem.disc, problem.shape, float(weight))
    data_parts = fourier_symbols(problem.disc, problem.shape, 0.0)
    return SeparableInverse.pseudo_inverse(x_part, y_part, data_parts=data_parts)


class FFT(AbstractMethod):
    """Least squares ``min ‖D h − g‖² + λ R(h)`` for wrap-around rules (Eq 8, 11), solved exactly.

    ``DᵀD`` and the regularizer ``R`` (see `heightrecon._regularization`) are circulant, so the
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
        if self.regularization is not None:
            return float(self.regularization)
        return default_weight(problem.disc, problem.quantization_step)

    def solve(self, problem: Problem) -> Reconstruction:
        weight = self.weight(problem)
        rhs = problem.slope_divergence()
        h = fourier_solve(rhs, inverse_symbol(problem, weight), problem.shape).astype(problem.p.dtype)
        return finish(h, problem, method=self.name, gauge=describe_gauge(problem, weight))


def describe_gauge(problem: Problem, weight: float) -> str:
    if problem.disc.scheme == "centred" and weight > 0:
        return (f"mean height 0; the centred checkerboard modes fixed by the curvature regularizer "
                f"(lambda = {weight:.3g})")
    if problem.disc.scheme == "centred":
        return "minimum norm: mean 0 on each null-space component (parity class)"
    return "mean height 0"
