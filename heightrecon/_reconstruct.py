"""`reconstruct`: one verb for every method, from normal map to height field."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._discretization import Discretization
from ._encoding import decode, quantization_step
from ._operators import null_space
from ._solution import AbstractMethod, Problem, Reconstruction, StaticMask
from ._solvers import CG, DCT, FFT, NotConvergedError, Telescoping
from ._validate import as_float_array, check_finite, check_normals, is_concrete


def slopes_from_normals(normals, disc: Discretization) -> tuple[jax.Array, jax.Array]:
    """The slopes ``(p, q)`` that Eq 4/6 encoded: ``p = s N0 / N2``, ``q = s N1 / N2``.

    ``s = -1``, or ``+1`` if `disc` is left-handed (Section 2.3). The seed's ``A = p/σx`` and
    ``B = q/σy`` are the raw differences (Section 3).
    """
    n = as_float_array(normals, "normals")
    check_normals(n)
    s = disc.normal_sign
    return s * n[..., 0] / n[..., 2], s * n[..., 1] / n[..., 2]


METHODS: dict[str, type[AbstractMethod]] = {
    method.name: method for method in (Telescoping, FFT, DCT, CG)
}


def choose_method(problem: Problem) -> AbstractMethod:
    """The method ``method="auto"`` picks: the exact fast solve where a transform diagonalizes
    the problem (FFT under wrap-around, DCT for one-sided free boundaries), CG otherwise."""
    disc = problem.disc
    plain = problem.mask is None and problem.weights_p is None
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
    normals,
    disc: Discretization,
    method: str | AbstractMethod = "auto",
    *,
    free_constants=None,
    weights=None,
    mask=None,
    bits: int | None = None,
    rounding: str = "truncate",
) -> Reconstruction:
    """Reconstruct the height field whose normal map is `normals` under `disc`.

    **Arguments:**

    - `normals`: unit normals, shape ``(..., H, W, 3)``; or integer colour codes (`uint8`,
      `uint16`), which are decoded with `rounding` first (see `decode`).
    - `disc`: the `Discretization` that made the map.
    - `method`: `"auto"`, a method name (`"telescoping"`), or a method object for full control.
    - `free_constants`: heights at the root pixels of `null_space(disc, (H, W))`, one per free
      constant; with them a noise-free reconstruction is exact, not only up to the null space.
    - `weights`: per-pixel weights ``(H, W)`` on both slope equations, for least-squares methods.
    - `mask`: boolean ``(H, W)``; only differences whose samples are all inside count.
    - `bits`: the bit depth the map was stored at, if `normals` were decoded already (sets the
      quantization step that least-squares regularizers use); taken from the dtype of codes.
    - `rounding`: the encoder's rule when `normals` are codes: `"truncate"` or `"round"`.

    Returns a `Reconstruction`.
    """
    if not isinstance(disc, Discretization):
        raise ValueError(
            f"disc must be a heightrecon.Discretization; got {type(disc).__name__}. For example "
            "Discretization('centred', 'wrap', scale=4.0)."
        )
    if hasattr(normals, "dtype") and np.dtype(normals.dtype).kind in "iu":
        bits = {np.dtype(np.uint8): 8, np.dtype(np.uint16): 16}.get(np.dtype(normals.dtype), bits)
        if normals.ndim < 3 or normals.shape[-1] != 3:
            raise ValueError(
                f"normals must have shape (H, W, 3); got shape {tuple(normals.shape)}. Drop the "
                "alpha channel (normals[..., :3]) or rebuild z of a two-channel map first."
            )
        normals = decode(normals, bits=bits, rounding=rounding)
    p, q = slopes_from_normals(normals, disc)
    shape = tuple(p.shape[-2:])
    disc.check_shape(shape)

    weights_p = weights_q = None
    if weights is not None:
        w = as_float_array(weights, "weights")
        if tuple(w.shape[-2:]) != shape:
            raise ValueError(f"weights must have shape {shape} like the map; got {tuple(w.shape)}.")
        check_finite(w, "weights")
        if is_concrete(w) and bool(jnp.any(w < 0)):
            raise ValueError("weights must be non-negative; clip them with numpy.clip(w, 0, None).")
        weights_p = weights_q = w.astype(p.dtype)
    static_mask = None
    if mask is not None:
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
        static_mask = StaticMask(mask_array)
    constants = None
    if free_constants is not None:
        k = null_space(disc, shape).dimension
        constants = as_float_array(free_constants, "free_constants")
        if constants.shape[-1:] != (k,):
            raise ValueError(
                f"free_constants must hold {k} value(s), the heights at the root pixels "
                f"{null_space(disc, shape).root_pixels} of this discretization; got shape "
                f"{tuple(constants.shape)}."
            )
        constants = constants.astype(p.dtype)
    problem = Problem(
        p=p,
        q=q,
        weights_p=weights_p,
        weights_q=weights_q,
        mask=static_mask,
        free_constants=constants,
        quantization_step=quantization_step(bits),
        disc=disc,
    )
    solver = _resolve_method(method, problem)
    solver.check(problem)
    result = _solve(solver, problem)
    converged = result.converged
    if getattr(solver, "throw", False) and is_concrete(converged) and not bool(jnp.all(converged)):
        raise NotConvergedError(
            f"{solver.name} did not converge in {int(jnp.max(result.iterations))} steps (relative "
            f"residual {float(jnp.max(result.solver_residual)):.2e}). Raise max_steps, loosen rtol, "
            f"or pass {type(solver).__name__}(throw=False) to get the unconverged result."
        )
    return result


@eqx.filter_jit
def _solve(solver: AbstractMethod, problem: Problem) -> Reconstruction:
    # One compiled solve per (method, discretization, shape, mask); reused across calls.
    return solver.solve(problem)
