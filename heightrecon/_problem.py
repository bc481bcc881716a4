"""The inverse problem handed to a method: measured slopes, weights, mask and discretization."""

from __future__ import annotations

from collections.abc import Callable
from typing import cast

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._discretization import Discretization
from ._forward import normals_divergence
from ._gradient import divergence


class StaticArray:
    """A NumPy array held as static (hashable) data: the structure of a problem, not a value to
    differentiate, so compiled functions are reused for equal arrays."""

    def __init__(self, array):
        self.array = np.array(array)
        self.array.setflags(write=False)
        self._key = (self.array.shape, self.array.dtype.str, self.array.tobytes())

    def __hash__(self):
        return hash(self._key)

    def __eq__(self, other):
        return type(other) is type(self) and self._key == other._key


class StaticMask(StaticArray):
    """A boolean mask as static data (`StaticArray`): compiled solves are reused for the same mask."""

    def __init__(self, mask):
        super().__init__(np.asarray(mask, dtype=bool))


class Problem(eqx.Module):
    """The inverse problem handed to a method: slopes, weights and the discretization.

    - `p`, `q`: measured slopes ``σx dx h`` and ``σy dy h`` (Section 3: ``p = σx A``, ``q = σy B``).
    - `weights_p`, `weights_q`: the user's per-equation weights; `None` means all ones. Equations
      a free boundary leaves undefined are zero rows of ``D`` and never count, whatever the weight.
    - `mask`: a `StaticMask`; pixels whose height is unknown are False. `None` means all pixels.
    - `free_constants`: user-given heights at the root pixels, or `None`.
    - `quantization_step`: width of one colour code in normal units (0 for float maps).
    - `normals`: the unit normals `p` and `q` were decoded from, shape ``(..., H, W, 3)``, or `None`;
      or the colour codes they were decoded from, when `decode` is given.
    - `decode`: maps codes (any window of them) to unit normals, or `None` if `normals` are normals.
    - `boundary_heights`: heights given on the first and last rows and columns (a Dirichlet
      boundary), shape ``(..., H, W)`` with the inner pixels ignored; or `None`. Given, those
      pixels are known, not unknowns, and the gradient's null space is gone.
    - `codes`: the integer colour codes of the map, ``(..., H, W, 3)``, where the solve was given
      them, or `None`.
    - `storage`: ``(bits, rounding)``, how the map was stored, where known (codes, or normals with
      `bits`); `None` for a float map.
    - `prior_depth`, `prior_weight`: a depth prior ``d`` and its per-pixel weight ``w``, both
      ``(..., H, W)``, adding ``‖√w (h − d)‖²`` to the objective (screened Poisson); `None` for
      none. `prior_uniform` is the weight where it is one number for every pixel (the transform
      solves need it), else `None`.
    - `divergence`, `slope_steps`: ``Dᵀ (p, q)`` and the mean slope step of the checkerboard
      limit (`checkerboard_offsets`), where a first pass over the map computed them so that the
      map could be freed before the solve (`reconstruct` of a large map it copied); `p` and `q`
      are then shapes only, and a method reads neither (`AbstractMethod.solves_from_divergence`).
    """

    p: jax.Array
    q: jax.Array
    weights_p: jax.Array | None
    weights_q: jax.Array | None
    free_constants: jax.Array | None
    mask: StaticMask | None = eqx.field(static=True)
    quantization_step: float = eqx.field(static=True)
    disc: Discretization = eqx.field(static=True)
    normals: jax.Array | None = None
    decode: Callable[[jax.Array], jax.Array] | None = eqx.field(static=True, default=None)
    boundary_heights: jax.Array | None = None
    codes: jax.Array | None = None
    storage: tuple[int, str] | None = eqx.field(static=True, default=None)
    prior_depth: jax.Array | None = None
    prior_weight: jax.Array | None = None
    prior_uniform: float | None = eqx.field(static=True, default=None)
    divergence: jax.Array | None = None
    slope_steps: jax.Array | None = None

    @classmethod
    def outline(
        cls,
        shape: tuple[int, ...],
        dtype: jax.typing.DTypeLike,
        disc: Discretization,
        *,
        weights: jax.Array | None = None,
        mask: StaticMask | None = None,
        free_constants: jax.Array | None = None,
        quantization_step: float = 0.0,
        normals: jax.Array | None = None,
        decode: Callable[[jax.Array], jax.Array] | None = None,
        boundary_heights: jax.Array | None = None,
        storage: tuple[int, str] | None = None,
        prior: tuple[jax.Array, jax.Array, float | None] | None = None,
    ) -> Problem:
        """A problem known by the shape and dtype of its slopes only, with the same `weights` on
        both equations: what methods choose and check from before any slope is computed."""
        slope = cast(jax.Array, jax.ShapeDtypeStruct(tuple(shape), dtype))
        return cls(
            slope,
            slope,
            weights,
            weights,
            free_constants,
            mask,
            quantization_step,
            disc,
            normals,
            decode,
            boundary_heights,
            None,
            storage,
            *(prior if prior is not None else (None, None, None)),
        )

    @property
    def shape(self) -> tuple[int, int]:
        height, width = self.p.shape[-2:]
        return height, width

    def prior_right_hand_side(self) -> jax.Array:
        """``w d``, what the depth prior adds to the normal equations' right-hand side (0 where
        the weight is 0, whatever the depth holds there)."""
        assert self.prior_depth is not None and self.prior_weight is not None
        return jnp.where(self.prior_weight > 0, self.prior_weight * self.prior_depth, 0)

    def slope_divergence(self) -> jax.Array:
        """``Dᵀ (p, q)``, the unweighted right-hand side of the normal equations. From `normals`
        when given, decoded window by window where the divergence reads them (one pass over the
        map, no stored slopes); or as a first pass computed it (`divergence`)."""
        if self.divergence is not None:
            return self.divergence
        if self.normals is None:
            return divergence(self.p, self.q, self.disc)
        return normals_divergence(self.normals, self.disc, self.decode)
