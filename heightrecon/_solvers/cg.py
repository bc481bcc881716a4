"""Least squares for every other case, by preconditioned matrix-free conjugate gradients."""

from __future__ import annotations

import functools
import warnings
from typing import ClassVar, Literal

import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np

from .._discretization import GRAPH_SCHEMES, SMOOTHING, Discretization
from .._encoding import quantization_step
from .._gradient import check_takes_mask, divergence, gradient, padded_divergence, valid_mask
from .._least_curvature import (
    MAX_COARSE_MODES,
    coarse_inverse,
    completes_by_curvature,
    least_curvature_completion,
)
from .._multigrid import VCycle
from .._null_space import (
    component_means,
    component_sums,
    objective_components,
    product_null_space,
    spread_components,
)
from .._objective import (
    curvature_counts,
    neighbour_conductances,
    normal_operator,
    objective_operator,
    second_difference_term,
)
from .._problem import Problem
from .._product_coarse import coarse_solver
from .._solution import AbstractMethod, Reconstruction
from .._spectral import (
    ProductSumInverse,
    SeparableInverse,
    cosine_solve,
    dct_eigenvalues,
    fourier_solve,
    fourier_symbols,
    product_terms,
    sine_eigenvalues,
    sine_solve,
)
from .._validate import is_concrete
from ._common import (
    PRIOR_GAUGE,
    boundary_field,
    boundary_ring,
    check_weight,
    default_rtol,
    finish,
    floating_components,
    refuse_stack,
    regularization_weight,
    separable_inverse_symbol,
    smoothing_needs_regularizer,
)
from .pcg import PreconditionedCG


class NumericalPrecisionWarning(UserWarning):
    """A setting asks for more than the working precision can resolve."""


class CG(AbstractMethod):
    """Least squares ``min Σ w |D h − g|² + λ R(h)`` by preconditioned conjugate gradients.

    For every rule, mask and weighting: the normal equations ``(Dᵀ W D + λ Rᵀ R) h = Dᵀ W g`` are
    solved matrix-free by `PreconditionedCG` through `lineax.linear_solve`, preconditioned by the
    exact FFT (wrap-around) or DCT (otherwise) solve of the nearest unmasked, unweighted problem:
    one operator and one transform pair per step. The operator is one fused stencil pass
    (`heightrecon._objective`). Gradients flow through lineax's implicit
    differentiation of the linear solve, not through the iterations.

    With a mask, only differences whose samples all lie inside count; pixels outside get height
    `outside` (default NaN). Each connected component of the objective's graph gets mean height 0
    (the gauge), unless free constants are given (unmasked maps only). Unregularized centred
    differences (float maps) leave the offsets of the parity classes free: of those heights the
    least curved is returned (`least_curvature_completion`), so a plane is not a checkerboard.

    - `rtol`: relative tolerance on the preconditioned residual, ``‖r‖_M ≤ rtol ‖b‖_M``; `None` is
      1e-12 in float64; in float32, for colour codes 1e-5, or 1e-4 for centred differences
      without regularization, and at least ``3e-8 √pixels``; for float maps and slopes, which only
      rounding limits, 1e-6, or 1e-5 for those centred differences (see `default_rtol`); for the
      smoothed operators under a mask, 1e-6 from 8-bit codes and 3e-7 from finer data, growing
      with the grid beyond 2048².
    - `max_steps`: iteration limit (always set).
    - `regularization`: ``λ``; `None` takes `default_weight` from the quantization step.
    - `precondition`: precondition the solve (else a scaling by ``1/σ²``, which is also what a
      mask with half or more of its pixels on its edge gets from the transform preconditioner,
      `FRAGMENTED_EDGE_SHARE`: for such a mask the unmasked problem is no near neighbour).
    - `preconditioner`: ``"transform"``, the FFT/DCT solve above; ``"multigrid"``, one V-cycle
      of black-box multigrid built from the weighted operator itself (`heightrecon._multigrid`),
      for weights that vary by orders of magnitude (the reweighted methods' cuts), where it
      takes a few steps in place of the transform's hundreds: one-sided differences without
      wrap-around or regularizer, on at most `MAX_MULTIGRID_COMPONENTS` regions; ``"auto"``
      (the reweighted methods' default), multigrid where it serves a weighted solve of at least
      `MULTIGRID_PIXELS` pixels, the transform otherwise. A multigrid step costs about five
      transform steps, and its cycle compiles in seconds, so on small grids and near-uniform
      weights the transform is faster.
    - `outside`: height given to pixels outside the mask.
    - `throw`: raise `NotConvergedError` if the tolerance is not met (outside `jax.jit`; inside,
      check `Reconstruction.converged`).
    """

    rtol: float | None = None
    max_steps: int = 2000
    regularization: float | None = None
    precondition: bool = True
    preconditioner: Literal["transform", "multigrid", "auto"] = "transform"
    outside: float = float("nan")
    throw: bool = True
    name: ClassVar[str] = "cg"

    def __check_init__(self):
        check_weight(self.regularization)
        if not (isinstance(self.max_steps, int) and self.max_steps >= 1):
            raise ValueError(f"max_steps must be a positive integer; got {self.max_steps!r}.")
        if self.rtol is not None and not (0 < self.rtol < 1):
            raise ValueError(f"rtol must lie in (0, 1); got {self.rtol!r}.")
        if self.preconditioner not in ("transform", "multigrid", "auto"):
            raise ValueError(f"Unknown preconditioner {self.preconditioner!r}. Use 'transform', 'multigrid' or 'auto'.")

    def check(self, problem: Problem) -> None:
        if problem.mask is not None and problem.free_constants is not None:
            raise ValueError(
                "free_constants name heights at the root pixels of the full grid; with a mask, "
                "drop free_constants and shift each region of the result afterwards."
            )
        if problem.mask is not None and problem.disc.scheme not in GRAPH_SCHEMES:
            check_takes_mask(problem.disc)
            if self.regularization == 0:
                raise ValueError(
                    f"a masked map under scheme={problem.disc.scheme!r} needs regularization > 0: the "
                    "gradient's null space under a mask has modes on the mask's edge that only the "
                    "regularizer fixes. Leave regularization=None (the default) or pass a positive weight."
                )
        refuse_stack(problem, self.name)
        weights = problem.weights_p
        if weights is not None and is_concrete(weights):
            inside = np.ones(problem.shape, bool) if problem.mask is None else problem.mask.array
            if np.any(np.asarray(weights)[inside] <= 0):
                raise ValueError(
                    "weights must be positive inside the mask; exclude pixels with mask=False instead of a zero weight."
                )
        if self.preconditioner == "multigrid" and (reason := self._multigrid_refusal(problem)) is not None:
            raise ValueError(f"preconditioner='multigrid' {reason}; use preconditioner='transform' or 'auto'.")

    def _multigrid_refusal(self, problem: Problem) -> str | None:
        """Why the multigrid preconditioner does not serve `problem`, or `None` if it does."""
        disc = problem.disc
        if disc.scheme != "one-sided" or disc.periodic:
            return f"needs one-sided differences without wrap-around; got {disc.scheme!r}, {disc.boundary!r}"
        if problem.boundary_heights is not None:
            return "takes no boundary_heights"
        if self.weight(problem) > 0:
            return "takes no curvature regularizer (regularization must be 0 or None)"
        _, count = objective_components(disc, problem.shape, None if problem.mask is None else problem.mask.array, 0.0)
        if count > MAX_MULTIGRID_COMPONENTS:
            return f"serves at most {MAX_MULTIGRID_COMPONENTS} regions; the mask has {count}"
        return None

    def uses_multigrid(self, problem: Problem) -> bool:
        """Whether the solve of `problem` is preconditioned by multigrid (`preconditioner`)."""
        if not self.precondition or self.preconditioner == "transform":
            return False
        pixels = problem.shape[0] * problem.shape[1]
        if self.preconditioner == "auto" and (problem.weights_p is None or pixels < MULTIGRID_PIXELS):
            return False
        return self._multigrid_refusal(problem) is None

    def weight(self, problem: Problem) -> float:
        """``λ``: the given `regularization`, else `default_weight` raised to `weight_floor`."""
        weight = regularization_weight(self.regularization, problem)
        if self.regularization is not None:
            floor = self.weight_floor(problem)
            if 0 < weight < floor and problem.disc.scheme in ("centred", *SMOOTHING):
                warnings.warn(
                    f"CG(regularization={weight:.3g}) is below the smallest weight conjugate gradients "
                    f"resolve in {jnp.dtype(problem.p.dtype).name} ({floor:.3g}): the centred "
                    "checkerboard modes may come out wrong. Raise it, or enable float64 "
                    "(jax.config.update('jax_enable_x64', True)).",
                    NumericalPrecisionWarning,
                    stacklevel=2,
                )
            return weight
        # A smoothed operator needs the regularizer even on a float map under a mask (see
        # `masked_smoothing_weight`), and in float32 on a boundary that does not wrap around
        # (`smoothing_needs_regularizer`).
        needs_regularizer = smoothing_needs_regularizer(problem)
        return max(weight, self.weight_floor(problem)) if weight > 0 or needs_regularizer else 0.0

    def weight_floor(self, problem: Problem) -> float:
        """The smallest regularizer weight this solve resolves in its working precision.

        Where the regularizer fixes the centred checkerboard modes (a mask, or a boundary that
        does not wrap around), their eigenvalues are ``λ`` times the second difference's symbol,
        16 per axis at the checkerboard frequency, while the largest eigenvalue of ``DᵀD`` is
        ``4 (σx² + σy²)``. Conjugate gradients stopped at a relative residual `rtol` do not
        resolve eigenvalues below `rtol` times the largest; so ``16 λ ≥ rtol · 4 (σx² + σy²)``,
        with a margin of 4, as measured on masked maps (the modulated checkerboards near those
        modes converge slower there): ``λ ≥ rtol (σx² + σy²)``, 3.2e-4 at σ = 4 in float32,
        4e-11 in float64. The default 8-bit weight at σ = 4 is 8.2e-5; the float64 solutions at
        both weights differ by 1e-3 of their error. Below the floor, a 16-bit map in float32 came
        out as a checkerboard.

        A smoothed operator under a mask leaves modes on the mask's edge that only the
        regularizer fixes, and CG resolves them only from `masked_smoothing_weight` on: there the
        floor is at least that.
        """
        sx, sy = problem.disc.scale
        floor = self.tolerance(problem, regularized=True) * (sx**2 + sy**2)
        if problem.mask is not None and problem.disc.scheme in SMOOTHING:
            floor = max(floor, masked_smoothing_weight(problem.disc))
        return floor

    def tolerance(self, problem: Problem, *, regularized: bool) -> float:
        """The relative residual this solve stops at: `rtol` where given, else `default_rtol` for
        the problem's dtype and size (looser where the centred checkerboard modes are free and
        unregularized, tighter where the data are exact floats)."""
        if self.rtol is not None:
            return self.rtol
        size = problem.shape[0] * problem.shape[1]
        near_singular = problem.disc.scheme in ("centred", *SMOOTHING) and not regularized
        if problem.mask is not None and problem.disc.scheme in SMOOTHING and jnp.dtype(problem.p.dtype) == jnp.float32:
            # The regularizer alone fixes the modes on the mask's edge, and they converge last: at
            # the default tolerance a 16-bit map of the author's bricks under Scharr's operator came
            # back 5x (256 x 224) to 15x (1024²) worse than in float64; at 1e-6, within 1 % of it
            # (converged at 2048² too). Finer data than 8-bit codes stop at 3e-7: at 1e-6 a 16-bit
            # sinusoid under a disk left the float64 solution by 1.2e-4 under Prewitt's operator
            # (25 x 23: 1.13x its error), and at 3e-7 by 2.0e-5 (1.02x), for 7 more steps; on
            # 16-bit bricks under Scharr's the error fell from 9.8e-5 to 7.6e-5 (1024²) and from
            # 9.5e-5 to 6.1e-5 (2048²), for a quarter more steps, converged at both. Beyond 2048²
            # the floor grows with the grid, as elsewhere.
            floor = 1e-6 if problem.quantization_step >= quantization_step(8) else 3e-7
            return floor * max(1.0, float(np.sqrt(size)) / 2048)
        exact_data = problem.quantization_step == 0 and not regularized
        return default_rtol(problem.p.dtype, size, near_singular=near_singular, exact_data=exact_data)

    def solve(
        self, problem: Problem, start: jax.Array | None = None, *, rtol: jax.Array | None = None
    ) -> Reconstruction:
        """Solve `problem`; `start` is a warm start ``(H, W)`` for one-sided and centred
        differences without `boundary_heights` (the tolerance stays relative to the right-hand
        side), and `rtol` a tolerance for this solve in place of `rtol`'s, which may be traced:
        both used by the reweighted methods, whose loop runs one solve at several tolerances."""
        if (start is not None or rtol is not None) and (
            problem.boundary_heights is not None or problem.disc.scheme not in GRAPH_SCHEMES
        ):
            raise ValueError(
                "a warm start or a per-solve rtol is taken for one-sided and centred differences without "
                "boundary_heights."
            )
        if problem.boundary_heights is not None:
            return self._solve_dirichlet(problem)
        if problem.disc.scheme not in GRAPH_SCHEMES:
            return self._solve_product(problem)
        disc, shape = problem.disc, problem.shape
        dtype = problem.p.dtype
        weight = self.weight(problem)
        mask = None if problem.mask is None else problem.mask.array
        restrict, keep_outside = _mask_functions(mask)
        mx, my = valid_mask(disc, shape, mask)
        wp = _equation_weights(mx, problem.weights_p, dtype)
        wq = _equation_weights(my, problem.weights_q, dtype)
        labels, count = objective_components(disc, shape, mask, weight)
        gauge_strength = sum(s**2 for s in disc.scale)
        # Where the regularizer alone fixes modes in the gradient's null space (the centred
        # checkerboards, on a mask or a boundary that does not wrap around), the right-hand side
        # is projected off that null space, where it has no component: the rounding residue it
        # would leave there is what the solve would otherwise fit, at ``ε / λ``.
        null_labels, null_count = objective_components(disc, shape, mask, 0.0)
        fixed_by_regularizer = weight > 0 and null_count > count
        weights = (problem.weights_p, problem.weights_q)
        normal = objective_operator(disc, shape, mask=mask, weights=weights, weight=weight)

        prior = problem.prior_weight
        # The gauge lifts the components of the objective's null space that no prior weight
        # reaches (all of them without a prior); the prior fixes the others.
        free = None if prior is None else _unreached(restrict(prior), labels, count)

        def normal_matvec(h):
            # The gauge, μ Σ_c u_c u_cᵀ h over the objective's null space, makes the system
            # positive definite and its solution the minimum-norm one (mean 0 on each component).
            # Neither term reads a pixel outside the mask, where the operator is the identity.
            gauge = gauge_strength * component_means(h, labels, count)
            if free is None:  # no prior
                return keep_outside(normal(h) + gauge, h)
            return keep_outside(normal(h) + free * gauge + restrict(prior * h), h)

        rhs = restrict(divergence(problem.p, problem.q, disc, weights=(wp, wq)))
        if prior is not None:
            rhs = rhs + restrict(problem.prior_right_hand_side())
        elif fixed_by_regularizer:
            rhs = rhs - component_means(rhs, null_labels, null_count)
        if self.uses_multigrid(problem):

            def weighted_operator(h):  # the normal operator without its gauge, which the cycle adds
                out = normal(h) if prior is None else normal(h) + restrict(prior * h)
                return keep_outside(out, h)

            sizes = component_sums(jnp.ones(shape, dtype), labels, count)
            strengths = gauge_strength / jnp.maximum(sizes, 1)
            if free is not None:
                strengths = strengths * (component_sums(free, labels, count) > 0)
            indicators = spread_components(jnp.eye(count, dtype=dtype), labels, count)
            precondition = multigrid_cycle(problem, weighted_operator, gauge=(indicators, strengths))
        elif self.precondition and not _fragmented(mask):
            precondition = self._preconditioner(problem, weight, restrict, keep_outside)
        else:

            def precondition(r):
                return r / min(disc.scale) ** 2

        if fixed_by_regularizer and null_count <= MAX_COARSE_MODES and prior is None:
            precondition = _with_coarse_correction(precondition, disc, shape, mask, weight, dtype)
        if start is not None:  # where the iteration begins, not a value the answer depends on
            start = jax.lax.stop_gradient(restrict(start))
        y, converged, steps, residual = self._run(problem, weight, normal_matvec, precondition, rhs, start, rtol)
        if prior is not None:
            y = _prior_levels(y, problem, restrict, labels, count)
        elif weight == 0 and completes_by_curvature(disc, shape, mask):
            y = least_curvature_completion(y, disc, shape, mask)
        h = y if mask is None else jnp.where(mask, y, jnp.asarray(self.outside, dtype))
        status = {"converged": converged, "iterations": steps, "solver_residual": residual}
        return finish(h, problem, method=self.name, gauge=self.graph_gauge(problem), **status)

    def graph_gauge(self, problem: Problem) -> str:
        """The gauge of `solve` on one-sided or centred differences without boundary heights, in
        words: it depends on the problem's structure (mask, prior, regularizer), not its values."""
        disc = problem.disc
        weight = self.weight(problem)
        mask = None if problem.mask is None else problem.mask.array
        _, count = objective_components(disc, problem.shape, mask, weight)
        if problem.prior_weight is not None:
            return PRIOR_GAUGE + " (a region it does not reach: mean height 0)"
        if weight == 0 and completes_by_curvature(disc, problem.shape, mask):
            text = "mean height 0" + (" on each connected region" if mask is not None else "")
            return text + "; checkerboard modes of least curvature (the slopes do not see them)"
        checkerboards = weight == 0 and count > objective_components(disc, problem.shape, mask, 1.0)[1]
        if mask is not None and not checkerboards:
            text = "mean height 0 on each connected region"
        elif count > 1:
            text = "minimum norm: mean 0 on each null-space component"
            if mask is not None:  # more of them than the least-curvature choice takes
                text += f" ({count} of them)"
        else:
            text = "mean height 0"
        if disc.scheme == "centred" and weight > 0:
            text += f"; checkerboard modes fixed by the curvature regularizer (lambda = {weight:.3g})"
        return text

    def _solve_dirichlet(self, problem: Problem) -> Reconstruction:
        """Heights given on the boundary ring (`boundary_heights`): with ``h = b + u``, ``b`` the
        given ring and ``u`` the inner heights, ``(N u)_inner = (Dᵀ W g − N b)_inner`` for the
        objective's normal operator ``N``, the identity on the ring (where ``u = 0``). A component
        of the objective's graph that holds no ring pixel (`floating_components`) keeps its gauge,
        mean height 0. Preconditioned by the exact DST-I solve of the nearest unweighted problem,
        the one `DST` solves for one-sided differences."""
        disc, shape = problem.disc, problem.shape
        dtype = problem.p.dtype
        weight = self.weight(problem)
        inner = ~boundary_ring(shape)
        restrict, keep_outside = _mask_functions(inner)
        mx, my = valid_mask(disc, shape, None)
        weights = (problem.weights_p, problem.weights_q)
        wp = _equation_weights(mx, problem.weights_p, dtype)
        wq = _equation_weights(my, problem.weights_q, dtype)
        normal = objective_operator(disc, shape, weights=weights, weight=weight)
        given = boundary_field(problem)
        labels, count = floating_components(problem, weight)
        gauge_strength = sum(s**2 for s in disc.scale)

        def normal_matvec(u):
            out = normal(restrict(u))
            if count:
                out = out + gauge_strength * component_means(u, labels, count)
            return keep_outside(out, u)

        rhs = restrict(divergence(problem.p, problem.q, disc, weights=(wp, wq)) - normal(given))
        precondition = _sine_preconditioner(disc, shape, weight, dtype, exact=self.precondition)
        u, converged, steps, residual = self._run(problem, weight, normal_matvec, precondition, rhs)
        h = jnp.where(inner, u, given)
        gauge_text = "heights given on the boundary (Dirichlet)"
        if count:
            gauge_text += f"; mean height 0 on each of the {count} parity class(es) no boundary pixel joins"
        if disc.scheme == "centred" and weight > 0:
            gauge_text += f"; curvature regularizer lambda = {weight:.3g}"
        status = {"converged": converged, "iterations": steps, "solver_residual": residual}
        return finish(h, problem, method=self.name, gauge=gauge_text, **status)

    def _solve_product(self, problem: Problem) -> Reconstruction:
        """The operators other tools use (no mask): the normal operator ``Dᵀ W D + λ RᵀR``
        applied as the gradient, its exact transpose and the regularizer's stencil; the gauge
        ``μ P`` on the objective's null space (the constant when ``λ > 0``, which fixes the rest of
        the gradient's null space; else that whole null space, by its projection); preconditioned
        by the exact FFT (wrap-around) or DCT (otherwise) solve of the unweighted problem with the
        same smoothing, whose inverse on the null modes is ``1/μ``."""
        disc, shape = problem.disc, problem.shape
        dtype = problem.p.dtype
        weight = self.weight(problem)
        if problem.mask is not None:
            return self._solve_masked_product(problem, weight, problem.mask.array)
        ns = product_null_space(disc, shape)
        wp, wq = problem.weights_p, problem.weights_q
        gauge_strength = sum(s**2 for s in disc.scale)
        regularizer = _curvature_operator(disc, shape, weight, None)

        def gauge(h):
            if weight:  # the objective's null space is the constant
                return jnp.broadcast_to(jnp.mean(h, axis=(-2, -1), keepdims=True), h.shape)
            return ns.project(h)

        def normal_matvec(h):
            p, q = gradient(h, disc)
            if wp is not None and wq is not None:
                p, q = wp * p, wq * q
            out = padded_divergence(p, q, disc) + gauge_strength * gauge(h)
            return out if regularizer is None else out + regularizer(h)

        p, q = problem.p, problem.q
        rhs = padded_divergence(p, q, disc) if wp is None or wq is None else padded_divergence(wp * p, wq * q, disc)
        # Dᵀ W g has no component in the gradient's null space; its rounding residue there is
        # what the regularizer would otherwise fit, at ε / λ.
        rhs = ns.project_out(rhs)
        nearest = self._product_nearest(disc, shape, weight, gauge_strength, dtype)
        corrected = _with_product_coarse_correction(nearest, ns, disc, weight, gauge_strength, dtype)
        h, converged, steps, residual = self._run(problem, weight, normal_matvec, corrected, rhs)
        if weight:
            gauge_text = (
                f"mean height 0; the rest of the {disc.scheme} null space fixed by the curvature "
                f"regularizer (lambda = {weight:.3g})"
            )
        else:
            gauge_text = "minimum norm: no component in the gradient's null space"
        status = {"converged": converged, "iterations": steps, "solver_residual": residual}
        return finish(h, problem, method=self.name, gauge=gauge_text, **status)

    def _solve_masked_product(self, problem: Problem, weight: float, mask: np.ndarray) -> Reconstruction:
        """A smoothed operator under `mask`: the equations whose every sample is inside count
        (`valid_mask`), the regularizer's second differences likewise, and each region they join
        gets mean height 0 (the gauge). Besides the checkerboards, the gradient's null space under
        a mask has modes on the mask's edge with no closed form, so only the regularizer fixes
        them: the default ``λ`` is at least `masked_smoothing_weight` (`weight_floor`). Preconditioned by the
        transform solve of the unmasked, unweighted problem, restricted to the mask."""
        disc, shape = problem.disc, problem.shape
        dtype = problem.p.dtype
        restrict, keep_outside = _mask_functions(mask)
        mx, my = valid_mask(disc, shape, mask)
        wp = _equation_weights(mx, problem.weights_p, dtype)
        wq = _equation_weights(my, problem.weights_q, dtype)

        def weighted(p, q):
            return (p if wp is None else wp * p), (q if wq is None else wq * q)

        labels, count = objective_components(disc, shape, mask, weight)
        gauge_strength = sum(s**2 for s in disc.scale)
        curvature = _curvature_operator(disc, shape, weight, mask)

        def normal_matvec(h):
            out = padded_divergence(*weighted(*gradient(restrict(h), disc)), disc)
            out = out + gauge_strength * component_means(h, labels, count)
            return keep_outside(out if curvature is None else out + curvature(h), h)

        rhs = restrict(padded_divergence(*weighted(problem.p, problem.q), disc))
        nearest = self._product_nearest(disc, shape, weight, gauge_strength, dtype)

        def precondition(r):
            return keep_outside(nearest(restrict(r)), r)

        y, converged, steps, residual = self._run(problem, weight, normal_matvec, precondition, rhs)
        h = jnp.where(mask, y, jnp.asarray(self.outside, dtype))
        gauge_text = (
            f"mean height 0 on each connected region; the rest of the {disc.scheme} null space fixed by "
            f"the curvature regularizer (lambda = {weight:.3g})"
        )
        status = {"converged": converged, "iterations": steps, "solver_residual": residual}
        return finish(h, problem, method=self.name, gauge=gauge_text, **status)

    def _product_nearest(self, disc: Discretization, shape, weight: float, gauge_strength: float, dtype):
        """The preconditioner of the operators other tools use: the exact FFT (wrap-around) or DCT
        (otherwise) solve of the unmasked, unweighted problem with the same smoothing, whose
        inverse on the null modes is ``1/μ``; without `precondition`, a scaling by ``1/σ²``."""
        if not self.precondition:
            return lambda r: r / min(disc.scale) ** 2
        terms, data_terms = product_terms(disc, shape, weight, cosine=not disc.periodic)
        inverse = ProductSumInverse.build(
            terms, data_terms, exclude_data_null=not weight, null_value=1.0 / gauge_strength
        )

        def transform_solve(r):
            solved = fourier_solve(r, inverse, shape) if disc.periodic else cosine_solve(r, inverse)
            return solved.astype(dtype)

        return transform_solve

    def _run(self, problem: Problem, weight: float, normal_matvec, precondition, rhs: jax.Array, start=None, rtol=None):
        """Solve ``A h = rhs`` by `PreconditionedCG` through `lineax.linear_solve` (from `start`, if
        given, to `rtol` if given); return the solution, whether it converged, the steps taken and
        the relative root-mean-square residual of the normal equations (absolute for a zero rhs)."""
        structure = jax.ShapeDtypeStruct(rhs.shape, rhs.dtype)
        solution = lx.linear_solve(
            lx.FunctionLinearOperator(normal_matvec, structure, lx.positive_semidefinite_tag),
            rhs,
            PreconditionedCG(
                rtol=self.tolerance(problem, regularized=weight > 0) if rtol is None else rtol, max_steps=self.max_steps
            ),
            options={
                "preconditioner": lx.FunctionLinearOperator(precondition, structure, lx.positive_semidefinite_tag),
                **({} if start is None else {"y0": start}),
            },
            throw=False,
        )
        rhs_rms = _rms(rhs)
        residual = _rms(normal_matvec(solution.value) - rhs) / jnp.where(rhs_rms > 0, rhs_rms, 1)
        converged = (solution.result == lx.RESULTS.successful) & jnp.isfinite(residual)
        return solution.value, converged, solution.stats["num_steps"], residual

    def _preconditioner(self, problem: Problem, weight: float, restrict, keep_outside):
        """``M``, the exact inverse of the nearest problem a transform diagonalizes, restricted to
        the mask (the identity outside), with its null modes (which the gauge term lifts) given
        M's largest eigenvalue so that M is definite."""
        disc, shape = problem.disc, problem.shape
        dtype = problem.p.dtype
        shift = problem.prior_uniform or 0.0  # a uniform prior weight, which the transforms keep diagonal
        if disc.boundary == "wrap":
            # Without a mask the gauge lifts the gradient's null modes, as the FFT method's
            # inverse leaves them; with one, the regularizer fixes them and its symbol is kept.
            if shift:
                inverse = _shifted_inverse(*fourier_symbols(disc, shape, weight), shift)
            elif problem.mask is None:
                inverse = separable_inverse_symbol(problem, weight)
            else:
                inverse = SeparableInverse.pseudo_inverse(*fourier_symbols(disc, shape, weight))
            solve = functools.partial(fourier_solve, shape=shape)
        else:
            # The DCT-II diagonalizes each axis' operator on the half-sample-symmetric extension:
            # one-sided differences give the Neumann Laplacian e = 4 sin²(πk/2N), read off the
            # one-sided free table; a centred difference is a one-sided one times a two-sample
            # sum, symbol e (4 - e) = 4 sin²(πk/N), which keeps the near-checkerboard modes small
            # as they are in the operator. The curvature regularizer has symbol e².
            unit = Discretization("one-sided", "free", 1.0, y_axis=disc.y_axis)
            ex, ey = dct_eigenvalues(unit, shape)
            sx, sy = disc.scale

            def axis_symbol(e, s):
                slope = e * (4 - e) if disc.scheme == "centred" else e
                return s**2 * slope + weight * e**2

            x_part, y_part = axis_symbol(ex, sx), axis_symbol(ey, sy)
            inverse = (
                _shifted_inverse(x_part, y_part, shift) if shift else SeparableInverse.pseudo_inverse(x_part, y_part)
            )
            solve = cosine_solve
        inverse = inverse.definite()

        def precondition(r):
            return keep_outside(solve(restrict(r), inverse).astype(dtype), r)

        return precondition


def masked_smoothing_weight(disc: Discretization) -> float:
    """The least default ``λ`` of a smoothed operator under a mask: `CG.weight_floor` in float32,
    ``1e-5 (σx² + σy²)``, in every precision. The modes the mask leaves in the gradient's null space
    (on the mask's edge; Sobel's Nyquist lines, clipped to it) have no closed form to lift, so
    the regularizer alone fixes them, and conjugate gradients resolve them only at a weight
    like this: on a sinusoid's Sobel map (12 × 12 disc, float64), CG met its tolerance 5.8e-4 away
    from the dense solution at the float64 floor (3e-11), 1e-11 away at this weight (2e-5)."""
    sx, sy = disc.scale
    return default_rtol(jnp.float32) * (sx**2 + sy**2)


def _curvature_operator(disc: Discretization, shape: tuple[int, int], weight: float, mask: np.ndarray | None):
    """``h ↦ λ Rᵀ U R h``, the curvature regularizer over the second differences that count under
    `mask` (`curvature_counts`); `None` when ``λ = 0``."""
    if not weight:
        return None
    return normal_operator(
        tuple(
            second_difference_term(n, axis, disc.periodic, weight, counts)
            for n, axis, counts in zip(shape[::-1], (-1, -2), curvature_counts(disc, mask), strict=True)
        ),
        shape,
    )


def _sine_preconditioner(disc: Discretization, shape: tuple[int, int], weight: float, dtype, *, exact: bool):
    """The preconditioner of a Dirichlet solve: on the inner pixels, the exact DST-I solve of the
    nearest unweighted problem (`DST`'s for one-sided differences; a centred difference's symbol is
    ``e (4 - e)``, the curvature regularizer's ``e²``, as for the DCT); the identity on the ring.
    Without `exact`, the inner pixels are scaled by ``1 / σ²`` instead."""
    if not exact:
        return lambda r: r.at[..., 1:-1, 1:-1].divide(min(disc.scale) ** 2)
    height, width = shape

    def axis_symbol(n, s):
        e = sine_eigenvalues(n)
        slope = e * (4 - e) if disc.scheme == "centred" else e
        return s**2 * slope + weight * e**2

    inverse = SeparableInverse(axis_symbol(width, disc.scale[0]), axis_symbol(height, disc.scale[1]))

    def precondition(r):
        return r.at[..., 1:-1, 1:-1].set(sine_solve(r[..., 1:-1, 1:-1], inverse).astype(dtype))

    return precondition


#: The most regions (components of the objective's graph) whose gauge the multigrid cycle carries.
MAX_MULTIGRID_COMPONENTS = 8
#: From this many pixels ``preconditioner="auto"`` takes multigrid for a weighted solve: on the
#: robust method's ledge (`benchmarks/jumps.py`) the method took 8–11 s at 1024² against 28–38 s
#: with the transform (its first call, compiling included, 43–49 s against 33–55 s), and at 512²
#: 2.1 s against 2.0 s (first call 32 s against 6 s).
MULTIGRID_PIXELS = 1 << 20


def _with_coarse_correction(precondition, disc: Discretization, shape, mask: np.ndarray | None, weight: float, dtype):
    """``M r + U (Uᵀ λR U)⁺ Uᵀ r``: the preconditioner with an exact solve on the span of `U`, the
    indicators of the gradient's null-space components (the centred checkerboards).

    On that span the operator is the regularizer ``λR`` alone (``D U = 0``), ``λ`` times smaller
    than elsewhere, and no transform preconditioner of the nearest problem sees it (the
    indicators are not its modes): left to `M`, those modes converge last and are still wrong
    when the tolerance is met (in float32 at 16 bits, by more than the map's own error). The
    ``count × count`` matrix is formed from the regularizer alone, since the gauge would swamp it
    in float32, and its pseudo-inverse leaves the constant, which the regularizer does not see, to
    `M` and the gauge. It depends on the rule, shape, mask and ``λ`` only (not on the data or
    its weights), so it is computed once for them (`coarse_inverse`), not in every solve.
    """
    labels, count = objective_components(disc, shape, mask, 0.0)
    inverse = jnp.asarray(coarse_inverse(disc, shape, mask, weight), dtype)

    def corrected(r):
        return precondition(r) + spread_components(inverse @ component_sums(r, labels, count), labels, count)

    return corrected


def _with_product_coarse_correction(precondition, ns, disc, weight: float, gauge_strength: float, dtype):
    """`_with_coarse_correction` for the null space of an operator other tools use
    (`ProductNullSpace`): ``M r + Q C⁻¹ Qᵀ r`` with ``C = Qᵀ (λ RᵀR + μ P) Q``, the operator on
    the gradient's null space (``D Q = 0``), where the gauge ``μ P`` is the constant's (``λ > 0``)
    or the whole null space's. Without it, the modes there (Sobel's Nyquist lines, the smoothing's
    boundary modes of a free rule) converge last and are still wrong when the tolerance is met
    (by 10× the map's own error at 16 bits). ``C⁻¹`` comes from the lines' 1-D factors
    (`coarse_solver`), never from a basis on the grid or a matrix of the null space's size."""
    if ns.dimension == 0:
        return precondition
    coarse = coarse_solver(ns, disc.periodic, weight, gauge_strength, dtype)

    def corrected(r):
        return precondition(r) + coarse(r)

    return corrected


def _unreached(prior_weight: jax.Array, labels: np.ndarray, count: int) -> jax.Array:
    """1 on the pixels of each component of the objective that no prior weight reaches, else 0."""
    totals = component_means(prior_weight, labels, count)
    return (totals == 0).astype(prior_weight.dtype)


def multigrid_cycle(problem: Problem, operator, *, gauge) -> VCycle:
    """The V-cycle of `operator`, the weighted normal operator of `problem` (its equations'
    weights and its prior's; the identity outside its mask) without its gauge: built from the
    conductances of the difference tables (`neighbour_conductances`) where they give it, by
    probing `operator` otherwise."""
    disc, shape, dtype = problem.disc, problem.shape, problem.p.dtype
    mask = None if problem.mask is None else problem.mask.array
    weights, prior = (problem.weights_p, problem.weights_q), problem.prior_weight
    conductances = neighbour_conductances(disc, shape, mask=mask, weights=weights, dtype=dtype)
    if conductances is None:
        return VCycle.build(operator, shape, dtype, gauge=gauge)
    ground = None if prior is None else jnp.asarray(prior, dtype)  # None: 0 everywhere
    if mask is not None:  # outside the mask the operator is the identity
        inside = jnp.zeros((), dtype) if ground is None else ground
        ground = jnp.where(mask, inside, jnp.ones((), dtype))
    return VCycle.of_laplacian(*conductances, ground, gauge=gauge)


#: The share of a mask's pixels on its edge (a neighbour outside) from which the transform
#: preconditioner is left out. Measured on 256² maps under random masks (one-sided and centred,
#: free and wrap, float32): keeping 60 % of the pixels (87 % of them on the edge, 1,706 regions)
#: the transform's steps did not converge in 2,000 where the plain scaling took 280–600; keeping
#: 70 % (76 % on the edge), 986 steps against 227; 80 % (59 %), 178 against 172; 90 % (36 %), 37–103
#: against 149–323, the transform ahead; a disk's edge holds 2/r of its pixels.
FRAGMENTED_EDGE_SHARE = 0.5


def _fragmented(mask: np.ndarray | None) -> bool:
    """Whether `mask` is so broken up that the unmasked problem is no near neighbour of the masked
    one (`FRAGMENTED_EDGE_SHARE`): there the transform preconditioner slows conjugate gradients
    down, and the plain scaling by ``1/σ²`` serves better."""
    if mask is None:
        return False
    padded = np.pad(mask, 1, constant_values=True)  # the map's own border is no edge of the mask
    interior = padded[:-2, 1:-1] & padded[2:, 1:-1] & padded[1:-1, :-2] & padded[1:-1, 2:]
    inside = int(mask.sum())
    return inside > 0 and int((mask & ~interior).sum()) >= FRAGMENTED_EDGE_SHARE * inside


def _shifted_inverse(x_part, y_part, shift: float) -> SeparableInverse:
    """``1 / (x + y + s)``, the preconditioner of a uniform prior weight `shift`: exact for the
    transform's problem where the weight is at least the smallest positive eigenvalue of the rest,
    and shifted by that eigenvalue where the weight is below it, so that the modes only the prior
    fixes are preconditioned as `definite` does without a prior (a weight of 1e-30 would give
    them 1e30); `_prior_levels` sets those modes exactly."""
    x_part, y_part = np.asarray(x_part, np.float64), np.asarray(y_part, np.float64)
    largest_inverse = SeparableInverse.pseudo_inverse(x_part, y_part).definite().null_value
    return SeparableInverse(x_part + max(shift, 1.0 / largest_inverse), y_part)


def _prior_levels(y: jax.Array, problem: Problem, restrict, labels: np.ndarray, count: int) -> jax.Array:
    """`y` with each component of the objective that the prior reaches shifted to the level its
    optimum has: ``Σ w (d − h) = 0`` over the component, the normal equations along its indicator
    (which ``DᵀD`` and the regularizer do not see). That mode's eigenvalue is the prior's weight
    alone, which a weak prior leaves below what CG resolves in float32 (``w = 1e-6`` once left the
    offset of the depth unrecovered); the shift is exact there and, at a converged solve, zero."""
    assert problem.prior_weight is not None and problem.prior_depth is not None
    weight = restrict(jnp.broadcast_to(problem.prior_weight, y.shape).astype(y.dtype))
    pulled = jnp.where(weight > 0, weight * (problem.prior_depth - y), 0)
    totals = component_sums(weight, labels, count)
    shifts = jnp.where(totals > 0, component_sums(pulled, labels, count) / jnp.where(totals > 0, totals, 1), 0)
    return y + restrict(spread_components(shifts, labels, count))


# Constant factors are built on the host and left out where they are all ones: XLA folds arithmetic
# on constants at compile time, slowly, and multiplying by ones costs a pass over the grid.
def _mask_functions(mask: np.ndarray | None):
    """``restrict`` (zero outside the mask) and ``keep_outside(inner, x)`` (`inner` inside, `x`
    outside: the normal operator and its preconditioner are the identity there)."""
    if mask is None:
        return (lambda x: x), (lambda inner, x: inner)
    return (lambda x: jnp.where(mask, x, 0)), (lambda inner, x: jnp.where(mask, inner, x))


def _equation_weights(valid: np.ndarray, weights, dtype):
    """The weight of each slope equation, 0 where it does not count; `None` when all are 1."""
    if weights is None:
        return None if valid.all() else jnp.asarray(valid, dtype)
    return jnp.where(valid, weights, 0)


def _rms(x: jax.Array) -> jax.Array:
    """Root-mean-square over the pixels (the reported residual)."""
    return jnp.sqrt(jnp.mean(jnp.square(x)))
