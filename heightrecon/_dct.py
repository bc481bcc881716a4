"""The two-dimensional DCT-II and its inverse, each by one real FFT (Makhoul, 1980).

Reordering each axis (even samples forward, odd samples backward) turns the DCT-II into a twisted
DFT. With ``V`` the DFT of the reordered array, ``w(k) = exp(-iπk/2N)`` per axis and ``X`` the
cosine sums of `dct2`,

    X(k1, k2)      =  ½ Re(w1 (w2 V(k1, k2) + w̄2 V̄(-k1, k2)))
    X(k1, N2 - k2) = -½ Im(w1 (w2 V(k1, k2) - w̄2 V̄(-k1, k2)))
    V(k1, k2)      =  w̄1 w̄2 (X(k1, k2) - X(N1 - k1, N2 - k2) - i (X(N1 - k1, k2) + X(k1, N2 - k2)))

(``X`` is 0 at index ``N``), so the half spectrum of one ``rfft2`` gives every coefficient and one
``irfft2`` inverts them. The transform is not normalized: an operator diagonal in the cosine basis
acts as ``idct2(eigenvalues * dct2(x))`` whatever the scaling of the basis.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def _reorder(x: jax.Array, axis: int) -> jax.Array:
    """``[x0, x2, x4, …, x5, x3, x1]`` along `axis`."""
    axis = axis % x.ndim
    even = jax.lax.slice_in_dim(x, 0, None, 2, axis=axis)
    odd = jax.lax.rev(jax.lax.slice_in_dim(x, 1, None, 2, axis=axis), (axis,))
    return jnp.concatenate([even, odd], axis=axis)


def _unreorder(v: jax.Array, axis: int) -> jax.Array:
    """The inverse of `_reorder`: interleave the first half with the reversed second half."""
    axis = axis % v.ndim
    n = v.shape[axis]
    half = (n + 1) // 2
    even = jax.lax.slice_in_dim(v, 0, half, axis=axis)
    odd = jax.lax.rev(jax.lax.slice_in_dim(v, half, n, axis=axis), (axis,))
    if n % 2:
        odd = jax.lax.pad(odd, jnp.zeros((), odd.dtype), [(0, int(a == axis), 0) for a in range(v.ndim)])
    pairs = jnp.stack([even, odd], axis=axis + 1)
    shape = v.shape[:axis] + (2 * half,) + v.shape[axis + 1 :]
    return jax.lax.slice_in_dim(pairs.reshape(shape), 0, n, axis=axis)


def _twiddle(n: int, count: int) -> np.ndarray:
    return np.exp(-1j * np.pi * np.arange(count) / (2 * n))


def dct2(x: jax.Array) -> jax.Array:
    """The cosine sums ``X(k1, k2) = Σ x(n1, n2) cos(πk1(2n1+1)/2N1) cos(πk2(2n2+1)/2N2)`` over
    the last two axes (``scipy.fft.dctn(x, type=2) / 4``)."""
    height, width = x.shape[-2:]
    spectrum = jnp.fft.rfft2(_reorder(_reorder(x, -2), -1))
    cdtype = spectrum.dtype
    mirrored = jnp.roll(spectrum[..., ::-1, :], 1, axis=-2)  # V(-k1, k2)
    w1 = jnp.asarray(_twiddle(height, height), cdtype)[:, None]
    w2 = jnp.asarray(_twiddle(width, width // 2 + 1), cdtype)[None, :]
    direct = w2 * spectrum
    reflected = jnp.conj(w2) * jnp.conj(mirrored)
    head = 0.5 * jnp.real(w1 * (direct + reflected))
    tail = -0.5 * jnp.imag(w1 * (direct - reflected))[..., 1 : (width + 1) // 2][..., ::-1]
    return jnp.concatenate([head, tail], axis=-1)


def idct2(c: jax.Array) -> jax.Array:
    """The inverse of `dct2`."""
    height, width = c.shape[-2:]
    pad = [(0, 0)] * (c.ndim - 2) + [(0, 1), (0, 1)]
    padded = jnp.pad(c, pad)  # X(N1, ·) = X(·, N2) = 0
    columns = width // 2 + 1
    same = padded[..., :height, :columns]
    both = padded[..., ::-1, ::-1][..., :height, :columns]  # X(N1 - k1, N2 - k2)
    rows = padded[..., ::-1, :][..., :height, :columns]  # X(N1 - k1, k2)
    cols = padded[..., :, ::-1][..., :height, :columns]  # X(k1, N2 - k2)
    cdtype = jnp.result_type(c.dtype, jnp.complex64)
    w1 = jnp.asarray(np.conj(_twiddle(height, height)), cdtype)[:, None]
    w2 = jnp.asarray(np.conj(_twiddle(width, columns)), cdtype)[None, :]
    spectrum = w1 * w2 * jax.lax.complex(same - both, -(rows + cols))
    v = jnp.fft.irfft2(spectrum, s=(height, width))
    return _unreorder(_unreorder(v, -2), -1)
