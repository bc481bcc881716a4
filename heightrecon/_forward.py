"""The forward model: height field → slopes → unit normals (Eq 1, 4, 6); RGB → intensity.

And the way back to the normal equations' right-hand side: `normals_divergence`, ``Dᵀ (p, q)`` of
the slopes that normals (or their colour codes) encode, decoded window by window where the
divergence reads them."""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._arrays import Grey, HeightLike, ImageLike, Normals, Slope
from ._discretization import Discretization
from ._gradient import divergence_of, gradient, padded_divergence
from ._validate import STEEP_Z, as_array, as_float_array, check_finite, check_slope_pair

#: The seed's luminance weights for R, G and B (Section 2.5).
INTENSITY_WEIGHTS = (0.2125, 0.7154, 0.0721)


def height_gradient(height: HeightLike, disc: Discretization) -> tuple[Slope, Slope]:
    """The slopes ``(p, q) = (σx dx h, σy dy h)`` that the normal map of `height` encodes.

    Eq 3–4 (one-sided) or Eq 5–6 (centred) with the boundary rule of `disc`; on a free boundary
    the missing derivative duplicates its neighbour. `height` has shape ``(..., H, W)``.
    """
    h = as_float_array(height, "height")
    if h.ndim < 2:
        raise ValueError(f"height must have shape (H, W); got shape {h.shape}.")
    check_finite(h, "height")
    return _gradient_of_height(h, disc)


@functools.partial(jax.jit, static_argnums=1)
def _gradient_of_height(h: jax.Array, disc: Discretization) -> tuple[jax.Array, jax.Array]:
    # One compiled function per shape and rule, as `_normals_of_height`.
    return gradient(h, disc, fill=True)


def normals_from_slopes(p: Slope, q: Slope, disc: Discretization) -> Normals:
    """Unit normals ``(s p, s q, 1) / sqrt(1 + p² + q²)`` (Eq 1), ``s = -1``, or ``+1`` if
    left-handed (Section 2.3). Returns shape ``(..., H, W, 3)``."""
    p, q = as_float_array(p, "p"), as_float_array(q, "q")
    check_slope_pair(p, q, grid=False)
    return unit_normals(p, q, disc)


@functools.partial(jax.jit, static_argnums=2)
def unit_normals(p: jax.Array, q: jax.Array, disc: Discretization) -> jax.Array:
    """`normals_from_slopes` of float arrays, compiled once per shape and rule."""
    s = disc.normal_sign
    one = jnp.ones_like(p)
    inv_length = 1 / jnp.sqrt(p * p + q * q + one)
    plain = jnp.stack([s * p * inv_length, s * q * inv_length, inv_length], axis=-1)
    # Where p² + q² would overflow (slopes above ~1e19 in float32), the vector is divided by its
    # largest component first; elsewhere the plain formula keeps every stored byte as it was.
    largest = jnp.maximum(jnp.abs(p), jnp.abs(q))
    huge = largest > jnp.sqrt(jnp.finfo(p.dtype).max) / 2
    m = jnp.where(huge, largest, one)
    a, b, c = p / m, q / m, one / m
    inv_scaled = 1 / jnp.sqrt(a * a + b * b + c * c)
    scaled = jnp.stack([s * a * inv_scaled, s * b * inv_scaled, c * inv_scaled], axis=-1)
    return jnp.where(huge[..., None], scaled, plain)


def slopes_of_normals(n: jax.Array, disc: Discretization, *, poison: bool = False) -> tuple[jax.Array, jax.Array]:
    """The inverse of `normals_from_slopes`: ``p = s N0 / N2``, ``q = s N1 / N2`` (Section 3), on
    unit normals already checked. `heightrecon.slopes_from_normals` is the checked public form.

    With `poison`, the slopes of a normal whose z the input checks refuse (below `STEEP_Z`, or
    NaN) are NaN, as those of a non-finite normal are: a solve that spreads every slope to every
    height then shows a bad pixel in any one height (`reconstruct` reads one instead of the map).
    """
    s = disc.normal_sign
    x, y, z = (channel(n, k) for k in range(3))
    if poison:
        z = jnp.where(z >= STEEP_Z, z, jnp.nan)
    return s * x / z, s * y / z


class PoisonedDecode(NamedTuple):
    """A stored map's `decode` (`None` for float normals) whose slopes are poisoned
    (`slopes_of_normals`) where they are decoded window by window."""

    decode: Callable[[jax.Array], jax.Array] | None

    def __call__(self, stored: jax.Array) -> jax.Array:
        return stored if self.decode is None else self.decode(stored)


def channel(n: jax.Array, k: int) -> jax.Array:
    """Channel `k` of ``(..., H, W, 3)`` as ``(..., H, W)``: ``n[..., k]``, written as a strided
    slice of the rows. (XLA's CPU backend reduces ``n[..., k]``, a ``(..., H, W, 1)`` slice, one
    element at a time: a sum over it is 20–30 times slower than over this form.)"""
    if n.ndim < 2:
        return n[..., k]
    rows = n.reshape(*n.shape[:-2], n.shape[-2] * n.shape[-1])
    return rows[..., k :: n.shape[-1]]


def _decoded_slopes(normals: jax.Array, disc: Discretization, decode) -> tuple[jax.Array, jax.Array]:
    poison = isinstance(decode, PoisonedDecode)
    return slopes_of_normals(normals if decode is None else decode(normals), disc, poison=poison)


@functools.partial(jax.custom_jvp, nondiff_argnums=(1, 2))
def normals_divergence(normals: jax.Array, disc: Discretization, decode=None) -> jax.Array:
    """``Dᵀ (p, q)`` of the slopes that `normals` encode, decoded window by window where the
    divergence reads them (see `divergence_of`). With `decode`, `normals` are colour codes and
    each window is decoded from them where it is read: decoded whole first, the normals would be
    stored, as XLA stores a division that several loops read."""
    return divergence_of(lambda n: _decoded_slopes(n, disc, decode), (normals,), normals.shape[:-1], disc)


@normals_divergence.defjvp
def _normals_divergence_jvp(disc, decode, primals, tangents):
    (normals,), (tangent,) = primals, tangents
    _, (dp, dq) = jax.jvp(lambda n: _decoded_slopes(n, disc, decode), (normals,), (tangent,))
    return normals_divergence(normals, disc, decode), padded_divergence(dp, dq, disc)


def normals_from_height(height: HeightLike, disc: Discretization) -> Normals:
    """The normal map of `height` under `disc`: shape ``(..., H, W)`` → ``(..., H, W, 3)``.

    Eq 4 (one-sided) or Eq 6 (centred), with the boundary rule, scales, handedness and y direction
    of `disc`. Values are unit vectors in ``[-1, 1]``; `encode` turns them into colour.
    """
    h = as_float_array(height, "height")
    if h.ndim < 2:
        raise ValueError(f"height must have shape (H, W); got shape {h.shape}.")
    check_finite(h, "height")
    return _normals_of_height(h, disc)


@functools.partial(jax.jit, static_argnums=1)
def _normals_of_height(h: jax.Array, disc: Discretization) -> jax.Array:
    # One compiled function per shape and rule: eagerly, each slice and boundary row would be
    # compiled, and run, on its own.
    p, q = gradient(h, disc, fill=True)
    return unit_normals(p, q, disc)


def intensity(rgb: ImageLike, *, bits: int | None = None) -> Grey:
    """Grey level ``I = (0.2125 R + 0.7154 G + 0.0721 B) / μ`` in ``[0, 1]`` (Section 2.5).

    `rgb` has shape ``(H, W, 3)`` or ``(H, W, 4)`` (alpha is ignored). ``μ`` comes from the dtype:
    255 for `uint8`, 65535 for `uint16`, ``2**bits - 1`` for other integer arrays (pass `bits`), and
    1 for floating-point colour already in ``[0, 1]``. Integer colour is weighted in float64 and
    rounded once to the working dtype, as the seed's tool did.
    """
    rgb = as_array(rgb, "rgb")
    if rgb.ndim != 3 or rgb.shape[-1] not in (3, 4):
        raise ValueError(
            f"rgb must have shape (H, W, 3) or (H, W, 4); got shape {tuple(rgb.shape)}. "
            "For a grey image, use it directly as the height."
        )
    if jnp.issubdtype(rgb.dtype, jnp.integer):
        mu = _integer_maximum(rgb.dtype, bits)
        colour = np.asarray(rgb[..., :3], dtype=np.float64)
        if colour.min() < 0 or colour.max() > mu:
            raise ValueError(
                f"rgb values must lie in [0, {mu}] for {bits or np.dtype(rgb.dtype).itemsize * 8}"
                f"-bit colour; got [{colour.min():g}, {colour.max():g}]. Pass the right bits=."
            )
        grey = colour @ np.asarray(INTENSITY_WEIGHTS) / mu
        return jnp.asarray(grey, dtype=jnp.result_type(float))
    colour = as_float_array(rgb, "rgb")[..., :3]
    check_finite(colour, "rgb")
    weights = jnp.asarray(INTENSITY_WEIGHTS, dtype=colour.dtype)
    return colour @ weights


def _integer_maximum(dtype, bits: int | None) -> int:
    dtype = np.dtype(dtype)
    if bits is not None:
        if not (isinstance(bits, int) and 1 <= bits <= 32):
            raise ValueError(f"bits must be an integer from 1 to 32; got {bits!r}.")
        return 2**bits - 1
    if dtype == np.uint8:
        return 255
    if dtype == np.uint16:
        return 65535
    raise ValueError(
        f"Integer colour of dtype {dtype} has no known bit depth. Pass bits= (for example bits=8 "
        "or bits=16), or convert to uint8 / uint16."
    )
