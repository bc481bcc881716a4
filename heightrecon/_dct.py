"""The orthonormal DCT-II along the last two axes, by one real FFT per axis (Makhoul, 1980).

``jax.scipy.fft.dctn`` is slow to compile; this is the same transform in a few lines. The inverse
is the transpose of an orthonormal transform, taken by `jax.linear_transpose`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def _dct_last_axis(x: jax.Array) -> jax.Array:
    n = x.shape[-1]
    # Even samples forward, odd samples backward: the DCT-II of x is a twisted DFT of v.
    v = jnp.concatenate([x[..., 0::2], x[..., 1::2][..., ::-1]], axis=-1)
    spectrum = jnp.fft.rfft(v, axis=-1)
    k = np.arange(n // 2 + 1)
    twiddle = np.exp(-1j * np.pi * k / (2 * n))
    scale = np.full(n, np.sqrt(2.0 / n))
    scale[0] = np.sqrt(1.0 / n)
    z = spectrum * jnp.asarray(twiddle, spectrum.dtype)
    head = jnp.real(z)  # X_k for k = 0 .. n//2
    tail = -jnp.imag(z[..., 1 : (n + 1) // 2])[..., ::-1]  # X_{n-m} for m = (n+1)//2 - 1 .. 1
    out = jnp.concatenate([head, tail], axis=-1)
    return out * jnp.asarray(scale, x.dtype)


def dct2(x: jax.Array) -> jax.Array:
    """Orthonormal DCT-II over the last two axes."""
    y = _dct_last_axis(x)
    return jnp.swapaxes(_dct_last_axis(jnp.swapaxes(y, -1, -2)), -1, -2)


def idct2(c: jax.Array) -> jax.Array:
    """The inverse of `dct2`: its transpose, the transform being orthonormal."""
    (x,) = jax.linear_transpose(dct2, jax.ShapeDtypeStruct(c.shape, c.dtype))(c)
    return x
