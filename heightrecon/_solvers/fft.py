"""Least squares under wrap-around, solved exactly with one real FFT pair."""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp

from .._discretization import GRAPH_SCHEMES, smoothing_vanishes_at_nyquist
from .._gradient import image_stencils
from .._null_space import graph_null_space
from .._problem import Problem
from .._solution import AbstractMethod, Reconstruction
from .._spectral import (
    SeparableInverse,
    fourier_solve,
    fourier_solve_split,
    fourier_solve_with_phase_sums,
    fourier_symbols,
)
from ._common import (
    PRIOR_GAUGE,
    check_weight,
    default_rtol,
    finish,
    inverse_symbol,
    prior_inverse_symbols,
    refuse_boundary_heights,
    regularization_weight,
    require_plain,
    require_uniform_prior,
    smoothing_needs_regularizer,
)


class FFT(AbstractMethod):
    """Least squares ``min ‖D h − g‖² + λ R(h)`` for wrap-around rules (Eq 8, 11), solved exactly.

    ``DᵀD`` and the regularizer ``R`` (see `heightrecon._objective`) are circulant, so the
    normal equations are diagonal in Fourier space: ``ĥ = FFT(Dᵀ g) / (|Ŝ|² + λ R̂)``, with ``Dᵀ g``
    computed by the stencil and one rfft2/irfft2 pair. Frequencies where the symbol vanishes get
    ``ĥ = 0``: the mean height is 0, and with ``λ = 0`` each of the centred scheme's four parity
    classes has mean 0 (the minimum-norm solution). With a depth prior of one weight ``w``
    (screened Poisson), ``ĥ = FFT(Dᵀ g + w d) / (|Ŝ|² + λ R̂ + w)``: no frequency is left free.

    - `regularization`: the weight ``λ``; `None` takes `default_weight` from the map's quantization
      step (0 for one-sided schemes and float maps), raised for the smoothed operators, float
      maps in float32 included, to what the working precision resolves (`weight`).
    - `split_rows`: split one map's FFT pair over every local device by rows
      (`fourier_solve_split`), for a map too large for one device; the stencil passes around it
      are partitioned by XLA after the input's placement (`shard_rows`). One map ``(H, W)``, ``H``
      a multiple of the device count, one-sided or centred differences.
    """

    regularization: float | None = None
    split_rows: bool = eqx.field(default=False, static=True)
    name: ClassVar[str] = "fft"
    spreads_every_slope: ClassVar[bool] = True

    @property
    def solves_from_divergence(self) -> bool:
        return not self.split_rows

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
        refuse_boundary_heights(problem, self.name)
        require_uniform_prior(problem, self.name)
        if self.split_rows and problem.prior_depth is not None:
            raise ValueError("FFT(split_rows=True) takes no depth prior; drop split_rows.")
        if self.split_rows:
            count = len(jax.local_devices())
            if problem.p.ndim != 2 or problem.shape[0] % count:
                raise ValueError(
                    f"FFT(split_rows=True) splits one map (H, W) by rows over {count} devices; got slopes "
                    f"of shape {problem.p.shape}. Pass one map whose height is a multiple of {count}, or a "
                    "stack through shard_batch without split_rows."
                )
            if problem.disc.scheme not in GRAPH_SCHEMES:
                raise ValueError(
                    f"FFT(split_rows=True) takes one-sided or centred differences, not {problem.disc.scheme!r}."
                )

    def weight(self, problem: Problem) -> float:
        weight = regularization_weight(self.regularization, problem)
        sobel = smoothing_vanishes_at_nyquist(problem.disc.scheme)
        if self.regularization is None and sobel and (weight > 0 or smoothing_needs_regularizer(problem)):
            # Sobel's symbol vanishes to third order near (π, π): the default weight alone leaves
            # the rounding of the right-hand side there amplified (16-bit Sobel in float32: 1e-3
            # against 1.4e-5), and a float map's weight of 0 leaves its float32 rounding amplified
            # (Gaussian bumps at 256², 7.3e-2 from the surface, 130 times the 8-bit map's error;
            # 6.9e-5 with this weight, of which 6.8e-5 is the surface's part in the null space).
            # Raised, as CG's is, to what the working precision resolves. Not for Prewitt and
            # Scharr, whose symbols vanish to first order at most: there the raised weight
            # biased the author's bricks (256 × 224) 8–10 times over at 16 bits and as a float map.
            sx, sy = problem.disc.scale
            weight = max(weight, default_rtol(problem.p.dtype) * (sx**2 + sy**2))
        return weight

    def solve(self, problem: Problem) -> Reconstruction:
        weight = self.weight(problem)
        if problem.prior_uniform is not None:
            # Screened Poisson: (DᵀD + λRᵀR + w) h = Dᵀg + w d, diagonal with no null frequency.
            parts = fourier_symbols(problem.disc, problem.shape, weight)
            data = fourier_symbols(problem.disc, problem.shape, 0.0)
            slopes, depth = prior_inverse_symbols(*parts, data, problem.prior_uniform)
            h = fourier_solve(problem.slope_divergence(), slopes, problem.shape)
            h = (h + fourier_solve(problem.prior_right_hand_side(), depth, problem.shape)).astype(problem.p.dtype)
            return finish(h, problem, method=self.name, gauge=PRIOR_GAUGE)
        inverse = inverse_symbol(problem, weight)
        if self.split_rows and isinstance(inverse, SeparableInverse):
            rhs = circulant_divergence(problem.p, problem.q, problem.disc)
            h, phases = fourier_solve_split(rhs, inverse, problem.shape, jax.local_devices()), None
        else:
            h, phases = self._fourier_solve(problem, inverse)
        h = h.astype(problem.p.dtype)
        return finish(h, problem, method=self.name, gauge=describe_gauge(problem, weight), phase_sums=phases)

    def _fourier_solve(self, problem: Problem, inverse) -> tuple[jax.Array, jax.Array | None]:
        """The heights, and their sums over the parity classes of a null space that has them,
        read off the spectrum (`fourier_solve_with_phase_sums`)."""
        rhs = problem.slope_divergence()
        periods = None
        if problem.disc.scheme in GRAPH_SCHEMES:
            ns = graph_null_space(problem.disc, problem.shape)
            periods = ns.phase_periods if ns.dimension > 1 else None
        if periods is None:
            return fourier_solve(rhs, inverse, problem.shape), None
        h, phases = fourier_solve_with_phase_sums(rhs, inverse, problem.shape, periods)
        return h, phases.astype(problem.p.dtype)


def circulant_divergence(p: jax.Array, q: jax.Array, disc) -> jax.Array:
    """``Dᵀ(p, q)`` of a wrap-around difference scheme as shifts of whole arrays: each row of its
    circulant table is ``h[e + P] − h[e + M]``, so ``(Dᵀ r)[i] = r[i − P] − r[i − M]``. Shifts of an
    array split by rows are partitioned as exchanges of the neighbouring rows, where the stencil's
    row-by-row form (`divergence`) would gather the map."""
    parts = []
    for st, slope, axis in zip(image_stencils(disc, p.shape[-2:]), (p, q), (-1, -2), strict=True):
        _, _, plus, minus = st.interior()
        parts.append(jnp.roll(slope, plus, axis) - jnp.roll(slope, minus, axis))
    sx, sy = disc.scale
    return sx * parts[0] + sy * parts[1]


def describe_gauge(problem: Problem, weight: float) -> str:
    if problem.disc.scheme not in GRAPH_SCHEMES:
        return "minimum norm: no component in the gradient's null space (its frequencies get 0)"
    if problem.disc.scheme == "centred" and weight > 0:
        return (
            f"mean height 0; the centred checkerboard modes fixed by the curvature regularizer (lambda = {weight:.3g})"
        )
    if problem.disc.scheme == "centred":
        return "minimum norm: mean 0 on each null-space component (parity class)"
    return "mean height 0"
