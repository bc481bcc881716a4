"""`reconstruct`: one verb for every method, from normal map to height field."""

from __future__ import annotations

import dataclasses
import functools
import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._arrays import ConstantsLike, HeightLike, MaskLike, NormalsLike, Slope, WeightsLike
from ._discretization import GRAPH_SCHEMES, SMOOTHING, Discretization, Rounding
from ._encoding import check_bits, check_decoded, decode_codes, quantization_step, storage_bits
from ._forward import PoisonedDecode, channel, slopes_of_normals
from ._gradient import image_stencils, pixels_read, valid_mask
from ._null_space import null_space
from ._problem import Problem, StaticMask
from ._solution import (
    AbstractMethod,
    CheckerboardWarning,
    NotConvergedError,
    Reconstruction,
    gradient_rms,
    mean_slope_steps,
)
from ._solvers import CG, DCT, DST, FFT, Bilateral, Consistent, Robust, Telescoping
from ._solvers._common import boundary_ring
from ._solvers.cg import masked_smoothing_weight
from ._validate import (
    STEEP_Z,
    as_float_array,
    check_codes,
    check_facing,
    check_finite,
    check_normals,
    check_normals_shape,
    check_slope_pair,
    copies_on_read,
    is_concrete,
    native,
    read_in_place,
)


def slopes_from_normals(normals: NormalsLike, disc: Discretization) -> tuple[Slope, Slope]:
    """The slopes ``(p, q)`` that Eq 4/6 encoded: ``p = s N0 / N2``, ``q = s N1 / N2``.

    ``s = -1``, or ``+1`` if `disc` is left-handed (Section 2.3). The seed's ``A = p/σx`` and
    ``B = q/σy`` are the raw differences (Section 3).
    """
    n = as_float_array(normals, "normals")
    check_normals(n)
    return _slopes_of_checked_normals(n, disc)


#: `slopes_of_normals` compiled once per shape and rule (eagerly, each channel and quotient would
#: be compiled on its own).
_slopes_of_checked_normals = jax.jit(slopes_of_normals, static_argnums=1)


METHODS: dict[str, type[AbstractMethod]] = {
    method.name: method for method in (Telescoping, FFT, DCT, DST, CG, Consistent, Bilateral, Robust)
}


def choose_method(problem: Problem) -> AbstractMethod:
    """The method ``method="auto"`` picks: the exact fast solve where a transform diagonalizes
    the problem (FFT under wrap-around, DCT for one-sided free boundaries, DST for those with the
    heights on the boundary given; with a depth prior, where its weight is one number), CG
    otherwise."""
    disc = problem.disc
    plain = problem.mask is None and problem.weights_p is None
    if problem.prior_depth is not None and problem.prior_uniform is None:
        return CG()
    if problem.boundary_heights is not None:
        return DST() if plain and disc.scheme == "one-sided" and disc.boundary == "free" else CG()
    if plain and disc.boundary == "wrap" and problem.p.ndim >= 2:
        return FFT()
    if plain and disc.scheme == "one-sided" and disc.boundary == "free":
        return DCT()
    return CG()


def _resolve_method(method, problem: Problem) -> AbstractMethod:
    if isinstance(method, AbstractMethod):
        return method
    if method == "auto":
        return choose_method(problem)
    if isinstance(method, str) and method in METHODS:
        return METHODS[method]()
    raise ValueError(
        f"Unknown method {method!r}. Use 'auto' or one of {sorted(METHODS)}, or pass a method "
        "object such as heightrecon.Telescoping()."
    )


def reconstruct(
    normals: NormalsLike,
    disc: Discretization,
    method: str | AbstractMethod = "auto",
    *,
    free_constants: ConstantsLike | None = None,
    weights: WeightsLike | None = None,
    mask: MaskLike | None = None,
    bits: int | None = None,
    rounding: Rounding = "truncate",
    boundary_heights: HeightLike | float | None = None,
    prior: tuple[HeightLike, HeightLike | float] | None = None,
    residual: bool = False,
) -> Reconstruction:
    """Reconstruct the height field whose normal map is `normals` under `disc`.

    **Arguments:**

    - `normals`: unit normals, shape ``(..., H, W, 3)``; or integer colour codes (`uint8`,
      `uint16`), which are decoded with `rounding` first (see `decode`).
    - `disc`: the `Discretization` that made the map.
    - `method`: `"auto"`, a method name (`"telescoping"`), or a method object for full control.
    - `free_constants`: heights at the root pixels of `null_space(disc, (H, W))`, one per free
      constant; with them a noise-free reconstruction is exact, not only up to the null space.
    - `weights`: per-pixel weights ``(H, W)`` on both slope equations, for least-squares methods;
      relative: divided by their mean over the pixels `mask` keeps, so that only their ratios
      count against each other and the regularizer and a prior keep their strength (uniform
      weights of any value are no weights).
    - `mask`: boolean ``(H, W)``; only differences whose samples are all inside count (for a
      smoothed operator, the six pixels it reads; the spectral derivative takes no mask). Normals
      are read, and checked, only at the pixels whose slopes such a difference uses (with
      centred differences a pixel just outside the mask is one of them); the others may hold
      anything, NaN included. Pixels outside the mask get NaN heights.
    - `bits`: the bit depth the map was stored at, 8 or 16: for normals decoded already, it sets
      the quantization step that least-squares regularizers use; codes are read at it where given,
      else at their dtype's (`uint8` 8, `uint16` 16), as `decode` reads them.
    - `rounding`: the encoder's rule when `normals` are codes: `"truncate"` or `"round"`.
    - `boundary_heights`: heights given on the first and last rows and columns (a Dirichlet
      boundary): a number (``0``) or an ``(H, W)`` array, of which only those rows and columns are
      read. The other heights are solved for, with no free constant left; the result takes the
      given ones there exactly. For rules that do not wrap around, with no mask and no
      `free_constants`; solved by DST-I (one-sided, free) or CG.
    - `prior`: ``(depth, weight)``, a depth prior (screened Poisson): ``‖√w (h − d)‖²`` is added
      to the objective. `depth` is ``(H, W)`` (NaN allowed where the weight is 0), `weight` one
      number or ``(H, W)``, at least 0 (a sparse prior is a weight that is 0 but at its pixels).
      The prior fixes the free constants of each region its weight reaches, and the gauge says so.
      One-sided or centred differences, no `boundary_heights` or `free_constants`; solved by FFT
      (wrap-around) or DCT (one-sided, free) where the weight is one number and there is no mask
      or weighting, by CG otherwise.
    - `residual`: also measure `Reconstruction.gradient_residual`, the RMS of ``D h − g``: one
      more pass over the map (`None` without it).

    Returns a `Reconstruction`.
    """
    if not isinstance(disc, Discretization):
        raise ValueError(
            f"disc must be a heightrecon.Discretization; got {type(disc).__name__}. For example "
            "Discretization('centred', 'wrap', scale=4.0)."
        )
    codes_bits = None
    if bits is not None:
        bits = check_bits(bits)
    normals = native(normals)
    if isinstance(normals, (np.ndarray, jax.Array)) and np.dtype(normals.dtype).kind in "iu":
        codes_bits = storage_bits(normals.dtype, bits)
        if normals.ndim < 3 or normals.shape[-1] != 3:
            raise ValueError(
                f"normals must have shape (H, W, 3); got shape {tuple(normals.shape)}. Drop the "
                "alpha channel (normals[..., :3]) or rebuild z of a two-channel map first."
            )
        check_codes(normals, codes_bits, rounding)
        stored = read_in_place(normals)
        bits = codes_bits
        dtype = jnp.result_type(float)
    else:
        if isinstance(normals, (np.ndarray, jax.Array)) and normals.dtype == bool:
            raise ValueError(
                "normals must be floats or integer colour codes; got a boolean array. A mask of "
                "the pixels to use goes in mask=."
            )
        if not (isinstance(normals, np.ndarray) and normals.dtype in (np.float32, np.float64)):
            normals = as_float_array(normals, "normals")
        check_normals_shape(normals)
        stored = read_in_place(normals)
        dtype = stored.dtype
    shape = tuple(normals.shape[-3:-1])
    disc.check_shape(shape)
    static_mask = _static_mask(mask, shape)
    given = normals

    weights_array = None if weights is None else _checked_weights(weights, shape, dtype, static_mask)
    constants = None if free_constants is None else _checked_constants(free_constants, disc, shape, dtype)
    known = _checked_boundary_heights(boundary_heights, disc, normals.shape[:-1], dtype, static_mask, constants)
    outline = Problem.outline(
        normals.shape[:-1],
        dtype,
        disc,
        weights=weights_array,
        mask=static_mask,
        free_constants=constants,
        quantization_step=quantization_step(bits),
        boundary_heights=known,
        storage=None if bits is None else (bits, rounding),
        prior=_checked_prior(prior, disc, normals.shape[:-1], dtype, known, constants),
    )
    solver = _resolve_method(method, outline)
    solver.check(outline)
    read = _read_set(solver, outline)
    if solver.reads_codes and codes_bits is None and bits is not None and is_concrete(normals):
        check_decoded(normals, bits, rounding, read)
    _check_flag(residual, "residual")
    by_spread = is_concrete(stored) and _checks_by_spread(solver, read)
    stage = None
    if by_spread and not residual and _solved_in_two_passes(solver, normals, outline):
        # The map is our copy: freed once the first pass has read it, before the solve allocates.
        divergence, steps, suspect = _first_pass(solver, stored, outline, codes_bits, rounding)
        stored = None
        jax.block_until_ready(divergence)  # the copy freed before the second pass allocates
        result, late = _solve_divergence((solver, outline), divergence, steps)
        suspect = suspect | late
    elif solver.staged and is_concrete(stored):
        result, stage, suspect = _solve_first_stage(solver, stored, outline, codes_bits, rounding, residual)
    else:
        result, suspect = _solve(solver, stored, outline, codes_bits, rounding, residual, by_spread)
    if is_concrete(suspect) and bool(suspect):
        _check_values(given, codes_bits, rounding, read)  # raises, or warns of steep normals
        if by_spread:  # steep normals are solved as asked: not through the poisoned decode
            if stored is None:  # freed by the two passes
                stored = read_in_place(normals)
            result, _ = _solve(solver, stored, outline, codes_bits, rounding, residual, False)
    while stage is not None and bool(stage.wants_pass):
        result, stage = _solve_next_stage(solver, stored, outline, codes_bits, rounding, residual, stage)
    converged = result.converged
    if getattr(solver, "throw", False) and is_concrete(converged) and not np.asarray(converged).all():
        raise NotConvergedError(
            f"{solver.name} did not converge in {int(np.max(result.iterations))} steps (relative "
            f"residual {float(np.max(result.solver_residual)):.2e}). Raise max_steps, loosen rtol, "
            f"or pass {type(solver).__name__}(throw=False) to get the unconverged result."
            + _unregularized_hint(solver, outline)
        )
    _warn_of_checkerboard(result, outline)
    return result


def _unregularized_hint(solver: AbstractMethod, outline: Problem) -> str:
    """The fix for a smoothed operator solved without the regularizer (a float map in float64,
    Sobel's free or duplicated edge), whose near-null modes conjugate gradients resolve too slowly."""
    if not (isinstance(solver, CG) and outline.disc.scheme in SMOOTHING and solver.weight(outline) == 0):
        return ""
    weight = masked_smoothing_weight(outline.disc)
    return (
        f" The {outline.disc.scheme} operator has modes near its null space that only a regularizer "
        f"resolves: pass CG(regularization={weight:.2g})."
    )


class SlopesWarning(UserWarning):
    """A gradient field that looks swapped, read with the wrong y direction, or with gy in other
    units than gx."""


def reconstruct_slopes(
    gx: HeightLike,
    gy: HeightLike,
    scheme: str = "pixel-centred",
    boundary: str = "free",
    method: str | AbstractMethod = "auto",
    *,
    spacing: float | tuple[float, float] = 1.0,
    y_axis: str = "down",
    mask: MaskLike | None = None,
    weights: WeightsLike | None = None,
    free_constants: ConstantsLike | None = None,
    boundary_heights: HeightLike | float | None = None,
    prior: tuple[HeightLike, HeightLike | float] | None = None,
    residual: bool = False,
) -> Reconstruction:
    """Reconstruct the height field whose gradient field is ``(gx, gy)``.

    - `gx`: ``∂h/∂x``, the derivative along the columns (axis -1), per unit of `spacing`.
    - `gy`: ``∂h/∂y``, the derivative along the rows (axis -2), y growing down the rows
      (``y_axis="down"``, image order) or up them (``"up"``, mathematical order).
    - `scheme`, `boundary`: the differences the slopes are fitted to (Eq 3–11), each over
      `spacing`, so that slopes of one pixel per pixel mean one whatever the scheme:
        - ``"pixel-centred"`` (alias ``"trapezoid"``, the default): slopes sampled at the pixels,
          as analytic and network-predicted slopes are. Each one-sided difference
          ``h[i+1] - h[i]`` is fitted to the mean of its two samples' slopes (the trapezoid rule,
          the normal-integration survey's quadratic functional), which lies where the difference
          does, half a pixel from either sample. The free constants and solves are the one-sided
          rule's. This is a rule of slope input only: normal maps are made by differences, so
          there is no `Discretization` of it (and no forward model: the means of neighbouring
          slopes do not determine the slopes).
        - ``"one-sided"``: ``h[i+1] - h[i]`` fitted to the slope at ``i`` (Eq 3).
        - ``"centred"``: ``(h[i+1] - h[i-1]) / 2`` fitted to the slope at ``i`` (Eq 5).
    - `spacing`: the sample spacing ``(Δx, Δy)`` (or one number); the scale ``σ`` follows from it
      (Section 2.1–2.2), so the factor 2 of centred differences is never the caller's to add.
    - `mask`, `weights`, `free_constants`, `boundary_heights`, `prior`, `method`, `residual`: as for
      `reconstruct` (the residual is over the slopes the solve fits: the trapezoid means by default)
      (``boundary_heights=0`` is the normal-integration survey's DST setting).

    The mapping from other conventions (README, "Slopes in"): ``numpy.gradient(h)`` returns
    ``(gy, gx)``, in that order; the normal-integration survey's ``(p, q)`` are ``(gy, gx)``, ``p``
    along the rows; OpenCV's 3×3 ``Sobel`` with ``dx=1`` (``dy=1``) is ``8 gx`` (``8 gy``).
    A field whose components look swapped, whose y direction looks reversed, or whose gy looks
    scaled against gx (by 1/4, 1/2, 2 or 4) warns with `SlopesWarning` (the curl test of
    `identify`): the result is still computed as asked.
    """
    if y_axis not in ("down", "up"):
        raise ValueError(f"Unknown y_axis {y_axis!r}. Use y_axis='down' (image rows) or 'up'.")
    trapezoid = isinstance(scheme, str) and scheme.lower() in PIXEL_CENTRED
    try:
        disc = Discretization("one-sided" if trapezoid else scheme, boundary, spacing=spacing, y_axis=y_axis)
    except ValueError as error:
        if str(error).startswith("Unknown scheme"):
            raise ValueError(
                f"Unknown scheme {scheme!r}. Use scheme='pixel-centred' (slopes sampled at the pixels, "
                "the default), 'one-sided' (Eq 3) or 'centred' (Eq 5), or an operator other tools use "
                "('sobel', 'scharr', 'prewitt', 'spectral')."
            ) from None
        raise
    p = as_float_array(gx, "gx")
    q = as_float_array(gy, "gy")
    check_slope_pair(p, q, ("gx", "gy"))
    shape = (int(p.shape[-2]), int(p.shape[-1]))
    disc.check_shape(shape)
    static_mask = _static_mask(mask, shape)
    if static_mask is not None:  # slopes no counting equation reads may hold anything, NaN too
        both = trapezoid or _reads_both_samples(method)
        read = _trapezoid_pixels_read(disc, shape, static_mask) if both else _pixels_read(disc, shape, static_mask)
        p, q = jnp.where(read, p, 0), jnp.where(read, q, 0)
    check_finite(p, "gx")
    check_finite(q, "gy")
    dtype = jnp.result_type(p.dtype, q.dtype)
    p, q = p.astype(dtype), q.astype(dtype)
    weights_array = None if weights is None else _checked_weights(weights, shape, dtype, static_mask)
    constants = None if free_constants is None else _checked_constants(free_constants, disc, shape, dtype)
    known = _checked_boundary_heights(boundary_heights, disc, p.shape, dtype, static_mask, constants)
    outline = Problem.outline(
        p.shape,
        dtype,
        disc,
        weights=weights_array,
        mask=static_mask,
        free_constants=constants,
        boundary_heights=known,
        prior=_checked_prior(prior, disc, p.shape, dtype, known, constants),
    )
    solver = _resolve_method(method, outline)
    solver.check(outline)
    # The reweighted methods read each slope as a sample at its pixel and weigh the two samples of
    # every difference themselves; the trapezoid rule is their start.
    if trapezoid and not solver.reads_both_samples:
        p, q = _trapezoid_means(p, q, disc)
    if is_concrete(p) and is_concrete(q) and p.ndim == 2:
        _warn_of_misread_slopes(np.asarray(p), np.asarray(q), disc, None if static_mask is None else static_mask.array)
    _check_flag(residual, "residual")
    result = _solve_slopes(solver, p, q, outline, residual)
    _warn_of_checkerboard(result, outline)
    return result


#: The names of the trapezoid rule of `reconstruct_slopes`.
PIXEL_CENTRED = ("pixel-centred", "pixel-centered", "trapezoid")


@functools.partial(jax.jit, static_argnums=2)  # one program, not a gather and a sum compiled each
def _trapezoid_means(gx: jax.Array, gy: jax.Array, disc: Discretization) -> tuple[jax.Array, jax.Array]:
    """The data of the trapezoid rule: at each one-sided difference ``h[plus] - h[minus]`` of
    `disc` (image frame, the boundary rule's wrap or repeated end included), the mean of the slopes
    at `plus` and `minus`."""
    st_x, st_y = image_stencils(disc, gx.shape[-2:])

    def take(x, index, axis):  # int32 indices: one compiled gather whether float64 is enabled or not
        return jnp.take(x, jnp.asarray(index, jnp.int32), axis=axis)

    p = (take(gx, st_x.plus, -1) + take(gx, st_x.minus, -1)) / 2
    q = (take(gy, st_y.plus, -2) + take(gy, st_y.minus, -2)) / 2
    return p, q


@functools.lru_cache(maxsize=32)
def _trapezoid_pixels_read(disc: Discretization, shape: tuple[int, int], mask: StaticMask) -> np.ndarray:
    """The pixels whose slopes the trapezoid rule reads under `mask`: both samples of every
    counting difference (the one-sided rule reads only the first)."""
    (st_x, st_y), (valid_x, valid_y) = image_stencils(disc, shape), valid_mask(disc, shape, mask.array)
    read = np.zeros(shape, bool)
    rows, cols = np.nonzero(valid_x)
    read[rows, st_x.plus[cols]] = read[rows, st_x.minus[cols]] = True
    rows, cols = np.nonzero(valid_y)
    read[st_y.plus[rows], cols] = read[st_y.minus[rows], cols] = True
    read.setflags(write=False)
    return read


@eqx.filter_jit
def _solve_slopes(solver: AbstractMethod, p, q, outline: Problem, residual: bool) -> Reconstruction:
    problem = dataclasses.replace(outline, p=p, q=q)
    return _measured(solver.solve(problem), problem, residual)


def _measured(result: Reconstruction, problem: Problem, residual: bool) -> Reconstruction:
    """`result` with its gradient residual, where asked for."""
    if not residual:
        return result
    return dataclasses.replace(result, gradient_residual=gradient_rms(result.height, problem))


def _check_flag(value, name: str) -> None:
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name} must be True or False; got {value!r}.")


def _warn_of_misread_slopes(p: np.ndarray, q: np.ndarray, disc: Discretization, mask) -> None:
    """Warn if ``(gy, gx)``, ``(gx, -gy)`` or ``(gx, c gy)`` is far more integrable than the field
    as given: the components swapped, y read in the wrong direction, or gy in other units than gx
    (the curl test of `identify`)."""
    from ._identify import slope_readings

    fits = slope_readings(p, q, disc, mask)
    given = fits["as given"]
    best = min(fits, key=fits.__getitem__)
    if best != "as given" and fits[best] < 0.25 * given:
        fixes = {
            "swapped": "gx is the derivative along the columns (axis -1), gy along the rows: swap them",
            "y reversed": f"y runs the other way: pass y_axis={'up' if disc.y_axis == 'down' else 'down'!r} "
            "(or negate gy)",
            "swapped and y reversed": "swap gx and gy and negate the new gy",
        }
        fix = fixes.get(
            best,
            f"gy is in other units than gx ({best} fits them): give spacing=(Δx, Δy) with each axis' own "
            "spacing, or rescale gy",
        )
        warnings.warn(
            f"the slopes look misread ({best}: its curl is {fits[best] / given:.2g} of the field's as given); {fix}.",
            SlopesWarning,
            stacklevel=3,
        )


def _warn_of_checkerboard(result: Reconstruction, outline: Problem) -> None:
    """Warn when the result's checkerboard offsets exceed what the slopes justify (eager calls).
    Not when the user gave the free constants: then the null-space component is theirs."""
    if not is_concrete(result.checkerboard) or outline.free_constants is not None:
        return
    offsets, limits = np.asarray(result.checkerboard), np.asarray(result.checkerboard_limit)
    if np.any(offsets > limits):
        worst = int(np.argmax(offsets - limits))
        where = (
            "checkerboard offsets of {:.3g} between the centred parity classes"
            if outline.disc.scheme in GRAPH_SCHEMES
            else "{:.3g} (root mean square) in the null modes of its gradient"
        ).format(offsets.flat[worst])
        known = "use method='telescoping' with known" if outline.disc.scheme in GRAPH_SCHEMES else "pass known"
        warnings.warn(
            f"the {result.method} reconstruction carries {where}, more than the "
            f"{limits.flat[worst]:.3g} the map's slopes justify: they are an artefact, not the map's "
            "height. Enable float64 (jax.config.update('jax_enable_x64', True)), raise the "
            f"regularization, or {known} free_constants.",
            CheckerboardWarning,
            stacklevel=3,
        )


def _checked_weights(weights, shape: tuple[int, ...], dtype, mask: StaticMask | None) -> jax.Array:
    """The user's weights, checked, divided by their mean over the pixels `mask` keeps: weights
    are relative, so that only their ratios weigh the equations against each other, while the
    regularizer, the gauge and a prior keep the strength they have against unit weights. Uniform
    weights are then no weights at all, whatever their value (1e-4 once smoothed a map flat and
    1e12 overflowed float32), and weights that sum to 1 weigh as inverse variances do."""
    weights_array = as_float_array(weights, "weights")
    if tuple(weights_array.shape) != shape:
        raise ValueError(f"weights must have shape {shape} like the map; got {tuple(weights_array.shape)}.")
    check_finite(weights_array, "weights")
    if not is_concrete(weights_array):
        inside = weights_array if mask is None else weights_array[mask.array]
        mean = jnp.mean(inside)
        return (weights_array / jnp.where(mean > 0, mean, 1)).astype(dtype)
    values = np.asarray(weights_array, np.float64)
    if np.any(values < 0):
        raise ValueError("weights must be non-negative; clip them with numpy.clip(w, 0, None).")
    mean = float(np.mean(values if mask is None else values[mask.array]))
    return jax.device_put((values / mean if mean > 0 else values).astype(dtype))  # converted on the host


def _checked_constants(free_constants, disc: Discretization, shape: tuple[int, ...], dtype) -> jax.Array:
    ns = null_space(disc, (shape[0], shape[1]))
    constants = as_float_array(free_constants, "free_constants")
    if constants.shape[-1:] != (ns.dimension,):
        raise ValueError(
            f"free_constants must hold {ns.dimension} value(s), the heights at the root pixels "
            f"{ns.root_pixels} of this discretization; got shape {tuple(constants.shape)}."
        )
    check_finite(constants, "free_constants")
    return constants.astype(dtype)


def _checked_boundary_heights(
    boundary_heights, disc: Discretization, shape: tuple[int, ...], dtype, mask, constants
) -> jax.Array | None:
    """The user's Dirichlet heights as an array of the slopes' shape ``(..., H, W)``, checked
    against the rest of the problem; `None` for none."""
    if boundary_heights is None:
        return None
    height, width = shape[-2:]
    if disc.boundary == "wrap":
        raise ValueError(
            "boundary_heights needs a boundary: under wrap-around the first and last rows and columns "
            "are neighbours. Use boundary='free' (the survey's Dirichlet setting) or another rule."
        )
    if disc.scheme not in GRAPH_SCHEMES:
        raise ValueError(
            f"boundary_heights is defined for one-sided and centred differences, not scheme={disc.scheme!r}."
        )
    if mask is not None:
        raise ValueError(
            "boundary_heights gives the first and last rows and columns of the whole grid; it takes "
            "no mask. Drop the mask, or crop the map to the region."
        )
    if constants is not None:
        raise ValueError("boundary_heights leaves no free constant to give; drop free_constants.")
    if min(height, width) < 3:
        raise ValueError(
            f"boundary_heights needs at least 3 samples along each axis (a pixel inside the boundary); "
            f"got {height} × {width}."
        )
    given = as_float_array(boundary_heights, "boundary_heights")
    if given.ndim and tuple(given.shape[-2:]) != (height, width):
        raise ValueError(
            f"boundary_heights must be one number or an array of shape {(height, width)} like the map; "
            f"got shape {tuple(given.shape)}."
        )
    check_finite(given if given.ndim == 0 else jnp.where(boundary_ring((height, width)), given, 0), "boundary_heights")
    return jnp.broadcast_to(given.astype(dtype), tuple(shape))


def _checked_prior(prior, disc: Discretization, shape: tuple[int, ...], dtype, known, constants):
    """The user's depth prior as ``(depth, weight, uniform)``: arrays of the slopes' shape
    ``(..., H, W)`` and the weight as one number where it is one (`None` otherwise); `None` for
    no prior."""
    if prior is None:
        return None
    if not (isinstance(prior, tuple) and len(prior) == 2):
        raise ValueError("prior must be a pair (depth, weight): a depth map and its weight (one number or a map).")
    depth, weight = prior
    if disc.scheme not in GRAPH_SCHEMES:
        raise ValueError(f"prior is defined for one-sided and centred differences, not scheme={disc.scheme!r}.")
    if known is not None:
        raise ValueError("prior and boundary_heights both fix the heights; pass one of them.")
    if constants is not None:
        raise ValueError("a prior fixes the free constants; drop free_constants.")
    height, width = shape[-2:]
    depth = as_float_array(depth, "prior depth")
    if tuple(depth.shape[-2:]) != (height, width) or depth.ndim < 2:
        raise ValueError(f"the prior's depth must have shape {(height, width)} like the map; got {tuple(depth.shape)}.")
    uniform = None
    if np.ndim(weight) == 0 and is_concrete(weight):
        uniform = float(weight)
        if not (np.isfinite(uniform) and uniform > 0):
            raise ValueError(f"the prior's weight must be a positive number or a map of weights >= 0; got {uniform!r}.")
    weight = as_float_array(weight, "prior weight")
    if weight.ndim and tuple(weight.shape[-2:]) != (height, width):
        raise ValueError(
            f"the prior's weight must be one number or of shape {(height, width)}; got {tuple(weight.shape)}."
        )
    check_finite(weight, "prior weight")
    if is_concrete(weight):
        values = np.asarray(weight)
        if np.any(values < 0):
            raise ValueError("the prior's weights must be >= 0; clip them with numpy.clip(w, 0, None).")
        if not np.any(values > 0):
            raise ValueError("the prior's weight is 0 everywhere; give some pixels a positive weight, or drop prior.")
    if is_concrete(depth):
        reached = np.broadcast_to(np.asarray(weight) > 0, np.shape(depth)) if is_concrete(weight) else True
        if not np.all(np.isfinite(np.asarray(depth))[reached]):
            raise ValueError(
                "the prior's depth is not finite where its weight is positive; give those pixels weight 0, "
                "or fill the depth there."
            )
    depth = jnp.broadcast_to(jnp.where(jnp.isfinite(depth), depth, 0).astype(dtype), tuple(shape))
    return depth, jnp.broadcast_to(weight.astype(dtype), tuple(shape)), uniform


def _static_mask(mask, shape: tuple[int, ...]) -> StaticMask | None:
    """The user's pixel mask, checked, as static data; `None` for no mask."""
    if mask is None:
        return None
    if not is_concrete(mask):
        raise ValueError(
            "mask must be a concrete boolean array, not a traced value: it sets the structure "
            "of the problem. Close over it instead of passing it through jax.jit or jax.vmap."
        )
    mask_array = np.asarray(mask)
    if mask_array.dtype != bool:
        raise ValueError(f"mask must be a boolean array; got dtype {mask_array.dtype}.")
    if tuple(mask_array.shape) != shape:
        raise ValueError(f"mask must have shape {shape} like the map; got {tuple(mask_array.shape)}.")
    if not mask_array.any():
        raise ValueError("mask selects no pixel; pass a mask with some True values.")
    return StaticMask(mask_array)


@functools.lru_cache(maxsize=32)
def _reads_both_samples(method) -> bool:
    """Whether `method` (a name or an object) reads the slopes at both samples of a difference."""
    if isinstance(method, AbstractMethod):
        return method.reads_both_samples
    return isinstance(method, str) and method in METHODS and METHODS[method].reads_both_samples


def _read_set(solver: AbstractMethod, outline: Problem) -> np.ndarray | None:
    """The pixels whose slopes `solver` reads under the problem's mask (`None`: every pixel)."""
    if outline.mask is None:
        return None
    if solver.reads_both_samples:
        return _trapezoid_pixels_read(outline.disc, outline.shape, outline.mask)
    return _pixels_read(outline.disc, outline.shape, outline.mask)


@functools.lru_cache(maxsize=32)
def _pixels_read(disc: Discretization, shape: tuple[int, int], mask: StaticMask) -> np.ndarray:
    """`pixels_read` once per structure: the checks and the compiled solve both need it, and an
    eager call would otherwise spend 4 ms on it at 1024²."""
    read = pixels_read(disc, shape, mask.array)
    read.setflags(write=False)
    return read


def _check_values(normals, codes_bits, rounding, read) -> None:
    """The value checks of `reconstruct`'s input, on the host, with the count and place of each bad
    pixel: run when the compiled solve finds one (`_solve`)."""
    if codes_bits is None:
        check_normals(normals, mask=read)
        return
    z = np.asarray(decode_codes(jnp.asarray(normals[..., 2]), codes_bits, rounding))
    check_facing(z if read is None else z[..., read], "the map (decoded from its codes)", read)


def _checks_by_spread(solver: AbstractMethod, read) -> bool:
    """Whether the input checks can read the map's edge and one height of the solve (the centre,
    solved for even where `boundary_heights` gives the edge's) instead of a pass over the map: a
    solve whose every height depends on every slope of the inner pixels, of a map read whole."""
    return solver.spreads_every_slope and read is None


def _edge(stored: jax.Array) -> jax.Array:
    """The first and last rows and columns of a map ``(..., H, W, 3)`` as ``(..., 2 (H + W), 3)``
    (the corners twice), by slices."""
    lines = (stored[..., :1, :, :], stored[..., -1:, :, :], stored[..., :, :1, :], stored[..., :, -1:, :])
    return jnp.concatenate([line.reshape((*stored.shape[:-3], -1, stored.shape[-1])) for line in lines], axis=-2)


def _suspect(screen: jax.Array) -> jax.Array:
    """Whether `_screen` found a value the checks would refuse."""
    lowest_z, largest = screen[..., 0], screen[..., 1]
    return ~(jnp.isfinite(largest) & (lowest_z >= STEEP_Z))


def _screen(stored: jax.Array, outline: Problem, codes_bits, rounding, read) -> jax.Array:
    """``[lowest z, largest |component|]`` over the pixels the solve reads: both checks of the input
    in one pass inside the compiled solve. The largest is not finite if any value is not (NaN
    propagates through the maximum); codes are finite, and their lowest z is the decoded lowest
    code (decoding is monotonic)."""
    z = channel(stored, 2)
    if codes_bits is not None:
        top = jnp.iinfo(z.dtype).max
        lowest = jnp.min(z if read is None else jnp.where(read, z, top))
        lowest_z = decode_codes(lowest, codes_bits, rounding)
        return jnp.stack([lowest_z, jnp.zeros_like(lowest_z)])
    if read is not None:
        z = jnp.where(read, z, 1)
        stored = jnp.where(read[..., None], stored, 0)
    return jnp.stack([jnp.min(z), jnp.max(jnp.abs(stored))])


#: From this many pixels, a transform solve of a map `reconstruct` copied runs in two passes
#: (`_solved_in_two_passes`); below it, one compiled program is the cheaper first call.
TWO_PASS_PIXELS = 1 << 22


def _solved_in_two_passes(solver: AbstractMethod, normals, outline: Problem) -> bool:
    """Whether to solve in two compiled passes, the first reading the map into its divergence
    (`_first_pass`), the second solving from that (`_solve_divergence`): for a large map that
    `read_in_place` copies, whose copy (three heights' worth from float normals, three quarters
    from 8-bit codes) is then freed before the solve's own buffers are made, and for a method
    that reads the slopes only through the divergence."""
    height, width = outline.shape
    return solver.solves_from_divergence and copies_on_read(normals) and height * width >= TWO_PASS_PIXELS


@eqx.filter_jit
def _first_pass(solver: AbstractMethod, normals, outline: Problem, codes_bits, rounding):
    """What a transform solve reads of the map, in one pass: ``Dᵀ (p, q)`` (window by window,
    through the poisoned decode of `_read_problem`), the mean slope step of the checkerboard
    limit, and whether the map's edge holds a value the checks would refuse."""
    problem, suspect = _read_problem(solver, normals, outline, codes_bits, rounding, by_spread=True)
    return problem.slope_divergence(), mean_slope_steps(problem, None), suspect


@eqx.filter_jit(donate="all-except-first")
def _solve_divergence(
    method: tuple[AbstractMethod, Problem], divergence: jax.Array, steps: jax.Array
) -> tuple[Reconstruction, jax.Array]:
    """The second pass: the solve from the first pass's `divergence` (given to the solve, which
    may write its buffer) and `steps`, and whether the refused values it was poisoned with reached
    it (`_poisoned`)."""
    solver, outline = method
    problem = dataclasses.replace(outline, divergence=divergence, slope_steps=steps)
    result = solver.solve(problem)
    return result, _poisoned(result)


@eqx.filter_jit
def _solve(
    solver: AbstractMethod, normals, outline: Problem, codes_bits, rounding, residual: bool, by_spread: bool
) -> tuple[Reconstruction, jax.Array]:
    """The solve and whether its input needs the host's checks: from a screen of the map, or, where
    `by_spread`, from the map's edge and one height of a solve that the refused values poison
    (`slopes_of_normals`), which saves a pass over the map."""
    # One compiled function per (method, discretization, shape, mask), reused across calls.
    problem, suspect = _read_problem(solver, normals, outline, codes_bits, rounding, by_spread=by_spread)
    result = _measured(solver.solve(problem), problem, residual)
    if by_spread:
        suspect = suspect | _poisoned(result)
    return result, suspect


@eqx.filter_jit
def _solve_first_stage(solver: AbstractMethod, normals, outline: Problem, codes_bits, rounding, residual: bool):
    """`_solve` of a staged method (`AbstractMethod.staged`), without its later stages: the result,
    the state the next stage starts from, and whether the input needs the host's checks."""
    problem, suspect = _read_problem(solver, normals, outline, codes_bits, rounding, by_spread=False)
    result, stage = solver.first_stage(problem)
    return _measured(result, problem, residual), stage, suspect


@eqx.filter_jit
def _solve_next_stage(solver: AbstractMethod, normals, outline: Problem, codes_bits, rounding, residual: bool, stage):
    """The result of a staged method after the stage that follows `stage`, and the state after it:
    compiled, and run, only for maps whose last state asks for it."""
    problem, _ = _read_problem(solver, normals, outline, codes_bits, rounding, by_spread=False)
    result, stage = solver.next_stage(problem, stage)
    return _measured(result, problem, residual), stage


def _read_problem(
    solver: AbstractMethod, normals, outline: Problem, codes_bits, rounding, *, by_spread: bool
) -> tuple[Problem, jax.Array]:
    """The problem of a stored map (normals, or codes with their decoder) as the solve reads it, and
    whether the screen of its input (`_screen`: the edge alone where `by_spread`) found a value the
    checks would refuse."""
    decode = None
    read = _read_set(solver, outline)
    stored = given = normals
    if codes_bits is not None:
        decode = functools.partial(decode_codes, bits=codes_bits, rounding=rounding)
    if by_spread:
        decode = PoisonedDecode(decode)
        # Without a mask a solve may leave the slopes of a pixel on the map's edge out (the last
        # column's under one-sided differences), or read them only where the heights are given:
        # the edge is screened as a strip.
        suspect = _suspect(_screen(_edge(normals), outline, codes_bits, rounding, None))
    else:
        suspect = _suspect(_screen(normals, outline, codes_bits, rounding, read))
    if decode is not None:
        normals = decode(normals)
    if read is not None:
        # The pixels no counting equation reads may hold anything (NaN, z <= 0): a flat normal
        # there keeps it out of the arithmetic.
        up = jnp.asarray([0, 0, 1], normals.dtype)
        normals = jnp.where(read[..., None], normals, up)
        stored, decode = normals, None
    # The slopes for the methods that read them (CG, telescoping) and for the measures of masked or
    # weighted problems; the transform solves and the measures of plain problems read the stored
    # map window by window, and XLA drops these where nothing reads them.
    p, q = slopes_of_normals(normals, outline.disc, poison=by_spread)
    codes = given if codes_bits is not None else None
    return dataclasses.replace(outline, p=p, q=q, normals=stored, decode=decode, codes=codes), suspect


def _poisoned(result: Reconstruction) -> jax.Array:
    """Whether the centre height is not finite: a refused value, given NaN slopes
    (`slopes_of_normals`, `PoisonedDecode`), spreads to every height of a transform solve."""
    height, width = result.height.shape[-2:]
    return ~jnp.all(jnp.isfinite(result.height[..., height // 2, width // 2]))
