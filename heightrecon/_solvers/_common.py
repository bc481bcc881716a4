"""What several methods share: the checks of their settings and problems, the regularizer's
weight, the inverse symbol of the wrap-around normal equations, tolerances, the gauge of user-given
free constants, the known pixels of a Dirichlet boundary and the packaging of the result
(`finish`)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .._discretization import GRAPH_SCHEMES, SMOOTHING, smoothing_vanishes_at_nyquist
from .._null_space import ProductNullSpace, null_space, objective_components
from .._objective import default_weight
from .._problem import Problem
from .._solution import Reconstruction, checkerboard_offsets
from .._spectral import NULL_THRESHOLD, ProductSumInverse, SeparableInverse, fourier_symbols, product_terms


def check_weight(weight) -> None:
    """A method's `regularization`: `None` or a finite non-negative number."""
    if weight is not None and not (np.isfinite(weight) and weight >= 0):
        raise ValueError(f"regularization must be a non-negative number or None; got {weight!r}.")


def require_plain(problem: Problem, name: str) -> None:
    """Transform solvers need the whole grid with equal weights."""
    if problem.mask is not None or problem.weights_p is not None:
        raise ValueError(f"method {name!r} takes no mask or weights; use method='cg' (or 'auto').")


def refuse_boundary_heights(problem: Problem, name: str) -> None:
    """Methods that solve for every pixel take no heights given on the boundary."""
    if problem.boundary_heights is not None:
        raise ValueError(
            f"method {name!r} takes no boundary_heights; use method='dst' (one-sided differences, "
            "boundary='free') or method='cg' (or 'auto')."
        )


def refuse_prior(problem: Problem, name: str) -> None:
    """Methods without a depth prior term."""
    if problem.prior_depth is not None:
        raise ValueError(
            f"method {name!r} takes no depth prior; use method='cg' (or 'auto'; 'fft' and 'dct' take a prior "
            "whose weight is one number)."
        )


def require_uniform_prior(problem: Problem, name: str) -> None:
    """The transform solves diagonalize ``DᵀD + w`` only for one weight at every pixel."""
    if problem.prior_depth is not None and problem.prior_uniform is None:
        raise ValueError(
            f"method {name!r} takes a depth prior whose weight is one number for every pixel; for "
            "per-pixel weights use method='cg' (or 'auto')."
        )


def boundary_ring(shape: tuple[int, int]) -> np.ndarray:
    """The first and last rows and columns: the pixels a Dirichlet boundary gives."""
    ring = np.ones(shape, bool)
    ring[1:-1, 1:-1] = False
    ring.setflags(write=False)
    return ring


def boundary_field(problem: Problem) -> jax.Array:
    """``b``: the given heights on the boundary ring and 0 inside, in the slopes' dtype."""
    assert problem.boundary_heights is not None
    given = problem.boundary_heights.astype(problem.p.dtype)
    return jnp.where(boundary_ring(problem.shape), given, 0)


def floating_components(problem: Problem, weight: float) -> tuple[np.ndarray, int]:
    """The components of the objective's graph that hold no boundary pixel, labelled ``0 …
    count-1`` (-1 elsewhere): what a Dirichlet boundary leaves unfixed. Centred differences on a
    free boundary with an odd number of rows and of columns leave one: the parity class of odd
    rows and odd columns, which no boundary pixel belongs to and no equation joins to one."""
    labels, count = objective_components(problem.disc, problem.shape, None, weight)
    touching = np.unique(labels[boundary_ring(problem.shape)])
    floating = np.setdiff1d(np.arange(count), touching)
    relabel = np.full(count + 1, -1)
    relabel[floating] = np.arange(floating.size)
    return relabel[np.where(labels >= 0, labels, count)], int(floating.size)


def inverse_symbol(problem: Problem, weight: float) -> SeparableInverse | ProductSumInverse:
    """``1 / (|Ŝ|² + λ R̂)`` on the rfft2 grid, zero on the null frequencies of ``D`` (the gauge),
    whatever the regularizer adds there."""
    if problem.disc.scheme not in GRAPH_SCHEMES:
        terms, data_terms = product_terms(problem.disc, problem.shape, float(weight))
        return ProductSumInverse.build(terms, data_terms, exclude_data_null=True)
    return separable_inverse_symbol(problem, weight)


def prior_inverse_symbols(
    x_part: np.ndarray, y_part: np.ndarray, data_parts: tuple[np.ndarray, np.ndarray], prior_weight: float
) -> tuple[SeparableInverse, SeparableInverse]:
    """``1 / (x + y + w)``, a separable symbol shifted by a uniform prior weight ``w > 0`` (no null
    frequency: the prior fixes the constant and the checkerboards alike), for the two parts of
    the right-hand side ``Dᵀg + w d``: for ``Dᵀg`` it is 0 at the null frequencies of the gradient
    (`data_parts`, the parts of ``DᵀD`` alone), where ``Dᵀg`` is 0 in exact arithmetic and its
    rounding would be divided by ``w`` alone (a weak prior, ``w = 1e-6`` in float32, once moved the
    heights by a tenth of their range, and ``1e-30`` by 1e22); for ``w d`` it is the plain inverse,
    whose scale ``w / w`` keeps the depth's relative precision however small ``w`` is."""
    x_part, y_part = np.asarray(x_part, np.float64) + prior_weight, np.asarray(y_part, np.float64)
    x_data, y_data = (np.asarray(part, np.float64) for part in data_parts)
    threshold = NULL_THRESHOLD * (x_data.max() + y_data.max())
    slopes = SeparableInverse(x_part, y_part, x_null=x_data <= threshold, y_null=y_data <= threshold)
    return slopes, SeparableInverse(x_part, y_part)


def refuse_stack(problem: Problem, name: str, why: str = "") -> None:
    """`ValueError` for a stack of maps given to method `name`, which solves one at a time (`why`
    says how its steps make it so): the fix is `jax.vmap` over the batch."""
    if problem.p.ndim > 2:
        raise ValueError(
            f"method {name!r} solves one map at a time{why}; got a stack of shape {problem.p.shape}. "
            "Use jax.vmap over the batch."
        )


#: The gauge text of a solve with a depth prior.
PRIOR_GAUGE = "fixed by the depth prior"


def separable_inverse_symbol(problem: Problem, weight: float) -> SeparableInverse:
    """`inverse_symbol` of the difference schemes, whose symbol is a sum of one per axis."""
    x_part, y_part = fourier_symbols(problem.disc, problem.shape, float(weight))
    data_parts = fourier_symbols(problem.disc, problem.shape, 0.0)
    return SeparableInverse.pseudo_inverse(x_part, y_part, data_parts=data_parts)


def regularization_weight(regularization: float | None, problem: Problem) -> float:
    """``λ``: the method's `regularization` if given, else `default_weight` from the map's
    quantization step (0 for one-sided schemes and float maps)."""
    if regularization is not None:
        return float(regularization)
    return default_weight(problem.disc, problem.quantization_step)


def smoothing_needs_regularizer(problem: Problem) -> bool:
    """Whether a smoothed operator's solve takes the regularizer on a float map, where the default
    weight is 0: under a mask (CG's `masked_smoothing_weight`), and in float32 on a boundary that
    does not wrap around, or on any for Sobel. Off wrap-around the transform preconditioner's
    symbol vanishes where the operator does not (Sobel's, to fourth order at the Nyquist lines),
    and unregularized CG failed. On a float map of a smooth surface (peaks, heights spanning
    0.14 n), Sobel with a free or duplicated edge did not converge in 2000 steps from 128², and with
    linear extrapolation it met its tolerance 0.08–0.67 away from the surface modulo the null
    space (128²–512²). With the floor weight, every smoothed rule converged in 3–106 steps, 1e-6 to
    1e-3 away (the most, 9e-4, for Sobel's free edge at 512²). Under wrap-around CG converges
    without it, but for Sobel to the float32 rounding of the map amplified near (π, π)
    (`smoothing_vanishes_at_nyquist`), as the FFT solve does (`FFT.weight`, which asks this too):
    Gaussian bumps at 256², 1.2e-2 from the surface against 6.9e-5 with it. In float64, CG
    resolves the unregularized problem, and the least-squares solution stays the minimum-norm
    one; Sobel's free and duplicated edges are the exception, and there it still does not
    converge."""
    disc = problem.disc
    if disc.scheme not in SMOOTHING:
        return False
    float32 = jnp.dtype(problem.p.dtype) == jnp.float32
    return problem.mask is not None or (float32 and (not disc.periodic or smoothing_vanishes_at_nyquist(disc.scheme)))


def default_rtol(dtype, size: int = 1, *, near_singular: bool = False, exact_data: bool = False) -> float:
    """Relative tolerance of iterative solves (on the preconditioned residual) on `size` pixels.

    Tight in float64 (1e-12). In float32 it depends on what limits the data:

    - colour codes (`exact_data` false): their rounding does. 1e-5, or 1e-4 for `near_singular`
      problems (centred differences without regularization), and at least ``3e-8 √size``.
    - float maps and slopes (`exact_data`): only float32's rounding does, and the solve's error
      is what a looser stop leaves. 1e-6, or 1e-5 where `near_singular`, each times
      ``√size / 4096`` beyond 4096². Measured on a smooth surface (float normals, float32), under a disk
      mask, one-sided differences: the error at the codes' tolerance is 50x (512²) to 460x
      (4096²) what 1e-6 leaves, for 1.4–1.8x the steps; both converge at every size up to 4096²,
      where 3e-7 does too.
    """
    if jnp.dtype(dtype) == jnp.float64:
        return 1e-12
    if exact_data:
        return (1e-5 if near_singular else 1e-6) * max(1.0, float(np.sqrt(size)) / 4096)
    return max(1e-4 if near_singular else 1e-5, 3e-8 * float(np.sqrt(size)))


def match_free_constants(h: jax.Array, problem: Problem) -> jax.Array:
    """Shift each null-space component of ``D`` so the heights at the root pixels equal the
    user's `free_constants`; exact reconstruction on noise-free maps."""
    if problem.free_constants is None:
        return h
    ns = null_space(problem.disc, problem.shape)
    if isinstance(ns, ProductNullSpace):
        return ns.match(h, problem.free_constants)
    rows, cols = np.asarray(ns.root_pixels).T
    shift = problem.free_constants - h[..., rows, cols]
    return h + shift[..., ns.labels]


def finish(
    h: jax.Array,
    problem: Problem,
    *,
    method: str,
    gauge: str,
    converged=None,
    iterations=None,
    solver_residual=None,
    free_constants=None,
    row_residuals=None,
    column_residuals=None,
    reencoded=None,
    phase_sums=None,
) -> Reconstruction:
    """Package heights `h` as the `Reconstruction` of `problem`.

    A least-squares method passes its own gauge's heights: user-given free constants are applied
    here (`match_free_constants`), and the result's free constants are read at the root pixels.
    The telescoping inverse passes the `free_constants` it integrated from (the user's, if given)
    and its consistency residuals. Direct methods leave `converged`, `iterations` and
    `solver_residual` out: `True`, 0 and 0. `phase_sums`: the sums of `h` over its parity
    classes, where the solve has them (`checkerboard_offsets`).
    """
    batch = h.shape[:-2]
    if problem.boundary_heights is not None:  # no free constant: the boundary fixes the heights
        root_pixels: tuple[tuple[int, int], ...] = ()
        free_constants = jnp.zeros((*batch, 0), h.dtype)
        checkerboard = checkerboard_limit = jnp.zeros(batch, h.dtype)
    else:
        if problem.free_constants is not None:
            gauge = "user-given heights at the root pixels"
        root_pixels = null_space(problem.disc, problem.shape).root_pixels
        if free_constants is None:
            if problem.free_constants is not None:
                h = match_free_constants(h, problem)
            rows, cols = np.asarray(root_pixels).T
            free_constants = h[..., rows, cols]
        if problem.free_constants is not None:  # the heights were shifted: not the solve's sums
            phase_sums = None
        checkerboard, checkerboard_limit = checkerboard_offsets(h, problem, phase_sums)
    return Reconstruction(
        height=h,
        free_constants=free_constants,
        gradient_residual=None,  # measured on request, by `reconstruct`
        row_residuals=row_residuals,
        column_residuals=column_residuals,
        converged=jnp.ones(batch, bool) if converged is None else converged,
        iterations=jnp.zeros(batch, jnp.int32) if iterations is None else iterations,
        solver_residual=jnp.zeros(batch, h.dtype) if solver_residual is None else solver_residual,
        checkerboard=checkerboard,
        checkerboard_limit=checkerboard_limit,
        method=method,
        gauge=gauge,
        root_pixels=root_pixels,
        reencoded=reencoded,
    )
