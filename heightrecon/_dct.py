"""The two-dimensional DCT-II and its inverse, each by one real FFT (Makhoul, 1980).

Reordering each axis (even samples forward, odd samples backward) turns the DCT-II into a twisted
DFT. With ``V`` the DFT of the reordered array, ``w(k) = exp(-iπk/2N)`` per axis and ``X`` the
cosine sums of `dct2`,

    X(k1, k2)      =  ½ Re(w1 (w2 V(k1, k2) + w̄2 V̄(-k1, k2)))
    X(k1, N2 - k2) = -½ Im(w1 (w2 V(k1, k2) - w̄2 V̄(-k1, k2)))
    V(k1, k2)      =  w̄1 w̄2 (X(k1, k2) - X(N1 - k1, N2 - k2) - i (X(N1 - k1, k2) + X(k1, N2 - k2)))

(``X`` is 0 at index ``N``), so the half spectrum of one ``rfft2`` gives every coefficient and one
``irfft2`` inverts them. `diagonal_solve` joins the two relations: a diagonal operator in the cosine
basis is applied in one pass between the two FFTs. The transform is not normalized: an operator
diagonal in the cosine basis acts as ``idct2(eigenvalues * dct2(x))`` whatever the scaling of the
basis.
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


def _cosine_pair(w1, w2, spectrum, mirrored):
    """``X(k1, k2)`` and ``X(k1, N2 - k2)`` on the half-spectrum grid, from ``V(k1, k2)`` and
    ``V(-k1, k2)`` (the module's first two relations)."""
    direct = w2 * spectrum
    reflected = jnp.conj(w2) * jnp.conj(mirrored)
    return 0.5 * jnp.real(w1 * (direct + reflected)), -0.5 * jnp.imag(w1 * (direct - reflected))


def _half_spectrum(same, both, rows, cols, height: int, width: int, cdtype):
    """The half spectrum ``V`` of the reordered array, from ``X(k1, k2)``, ``X(N1 - k1, N2 - k2)``,
    ``X(N1 - k1, k2)`` and ``X(k1, N2 - k2)`` on its grid (the module's third relation)."""
    w1 = jnp.asarray(np.conj(_twiddle(height, height)), cdtype)[:, None]
    w2 = jnp.asarray(np.conj(_twiddle(width, width // 2 + 1)), cdtype)[None, :]
    return w1 * w2 * jax.lax.complex(same - both, -(rows + cols))


def _forward(x: jax.Array):
    """``V`` (rfft2 of `x` reordered on both axes), ``V(-k1, k2)`` and the twiddles."""
    height, width = x.shape[-2:]
    spectrum = jnp.fft.rfft2(_reorder(_reorder(x, -2), -1))
    cdtype = spectrum.dtype
    mirrored = jnp.roll(spectrum[..., ::-1, :], 1, axis=-2)  # V(-k1, k2)
    w1 = jnp.asarray(_twiddle(height, height), cdtype)[:, None]
    w2 = jnp.asarray(_twiddle(width, width // 2 + 1), cdtype)[None, :]
    return spectrum, mirrored, w1, w2


def _inverse(spectrum: jax.Array, height: int, width: int) -> jax.Array:
    v = jnp.fft.irfft2(spectrum, s=(height, width))
    return _unreorder(_unreorder(v, -2), -1)


def dct2(x: jax.Array) -> jax.Array:
    """The cosine sums ``X(k1, k2) = Σ x(n1, n2) cos(πk1(2n1+1)/2N1) cos(πk2(2n2+1)/2N2)`` over
    the last two axes (``scipy.fft.dctn(x, type=2) / 4``)."""
    width = x.shape[-1]
    spectrum, mirrored, w1, w2 = _forward(x)
    head, tail = _cosine_pair(w1, w2, spectrum, mirrored)
    return jnp.concatenate([head, tail[..., 1 : (width + 1) // 2][..., ::-1]], axis=-1)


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
    return _inverse(_half_spectrum(same, both, rows, cols, height, width, cdtype), height, width)


def diagonal_solve(x: jax.Array, inverse_at) -> jax.Array:
    """``idct2(Λ · dct2(x))`` for a diagonal ``Λ`` given by ``inverse_at(rows, cols)``, its values
    at two integer index arrays as a ``(len(rows), len(cols))`` grid; one pass between the FFTs.

    The half-spectrum sample ``(k1, k2)`` of `idct2`'s input needs the four coefficients
    ``X(k1, k2)``, ``X(k1, N2 - k2)``, ``X(N1 - k1, k2)`` and ``X(N1 - k1, N2 - k2)``, and `dct2`
    makes all four from ``V(k1, k2)`` and ``V(-k1, k2)``: the last two through
    ``V(N1 - k1, ·) = V(-k1, ·)`` and ``w1(N1 - k1) = -i w̄1(k1)``. So the coefficients are never
    stored (as `dct2` followed by `idct2` stores them, and several reordered copies).
    """
    height, width = x.shape[-2:]
    spectrum, mirrored, w1, w2 = _forward(x)
    first, first_tail = _cosine_pair(w1, w2, spectrum, mirrored)
    last, last_tail = _cosine_pair(-1j * jnp.conj(w1), w2, mirrored, spectrum)
    k1 = np.arange(height)[:, None]
    k2 = np.arange(width // 2 + 1)[None, :]
    # X(N1, ·) = X(·, N2) = 0: the mirrored indices k1 = 0 and k2 = 0 are outside the transform.
    first_tail = jnp.where(k2 > 0, first_tail, 0)
    last = jnp.where(k1 > 0, last, 0)
    last_tail = jnp.where((k1 > 0) & (k2 > 0), last_tail, 0)
    rows, mirrored_rows = np.arange(height), (height - np.arange(height)) % height
    cols, mirrored_cols = np.arange(width // 2 + 1), (width - np.arange(width // 2 + 1)) % width
    same = inverse_at(rows, cols) * first
    both = inverse_at(mirrored_rows, mirrored_cols) * last_tail
    row_mirror = inverse_at(mirrored_rows, cols) * last
    col_mirror = inverse_at(rows, mirrored_cols) * first_tail
    return _inverse(_half_spectrum(same, both, row_mirror, col_mirror, height, width, spectrum.dtype),
                    height, width)
