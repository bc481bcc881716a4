"""`reconstruct`: one verb for every method, from normal map to height field."""

from __future__ import annotations

from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np

from ._discretization import Discretization
from ._encoding import decode, quantization_step
from ._operators import gradient, null_space, valid_mask
from ._solution import AbstractMethod, Problem, Reconstruction
from ._telescoping import telescope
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


def gradient_rms(h: jax.Array, problem: Problem) -> jax.Array:
    """Root-mean-square of ``D h - g`` over the weighted equations that exist."""
    p, q = gradient(h, problem.disc)
    valid_p, valid_q = valid_mask(problem.disc, problem.shape)
    wp = jnp.asarray(valid_p, p.dtype) * (1 if problem.weights_p is None else problem.weights_p)
    wq = jnp.asarray(valid_q, q.dtype) * (1 if problem.weights_q is None else problem.weights_q)
    total = jnp.sum(wp * (p - problem.p) ** 2, axis=(-2, -1)) + jnp.sum(
        wq * (q - problem.q) ** 2, axis=(-2, -1)
    )
    count = jnp.sum(wp > 0, axis=(-2, -1)) + jnp.sum(wq > 0, axis=(-2, -1))
    return jnp.sqrt(total / jnp.maximum(count, 1))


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
        return Reconstruction(
            height=h,
            free_constants=constants,
            gradient_residual=gradient_rms(h, problem),
            row_residuals=row_res,
            column_residuals=col_res,
            converged=jnp.ones(h.shape[:-2], bool),
            iterations=jnp.zeros(h.shape[:-2], jnp.int32),
            solver_residual=zero,
            method=self.name,
            gauge=gauge,
            root_pixels=null_space(disc, problem.shape).root_pixels,
        )


METHODS: dict[str, type[AbstractMethod]] = {"telescoping": Telescoping}


def choose_method(problem: Problem) -> AbstractMethod:
    """The method ``method="auto"`` picks for `problem`."""
    return Telescoping()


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
    mask_array = None
    if mask is not None:
        mask_array = jnp.asarray(mask)
        if mask_array.dtype != bool:
            raise ValueError(f"mask must be a boolean array; got dtype {mask_array.dtype}.")
        if tuple(mask_array.shape) != shape:
            raise ValueError(f"mask must have shape {shape} like the map; got {tuple(mask_array.shape)}.")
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
        mask=mask_array,
        free_constants=constants,
        quantization_step=quantization_step(bits),
        disc=disc,
    )
    solver = _resolve_method(method, problem)
    solver.check(problem)
    return solver.solve(problem)
