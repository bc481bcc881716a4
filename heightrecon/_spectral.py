"""Spectra of the normal equations where a fast transform diagonalizes them, the diagonal solves,
and the two-dimensional DCT-II that the cosine solves use.

The eigenvalues are not written down by hand: each is read off the operator itself. A circulant
operator ``C`` (wrap-around) acts as a convolution with its first column ``C e₀``, so its Fourier
symbol is ``fft(C e₀)``. An operator diagonalized by the DCT-II (the one-sided free boundary) has
eigenvalues ``dct(C e₀) / dct(e₀)``, every entry of ``dct(e₀)`` being non-zero.

**The DCT-II and its inverse**, each by one real FFT (Makhoul, 1980). Reordering each axis (even
samples forward, odd samples backward) turns the DCT-II into a twisted DFT. With ``V`` the DFT of
the reordered array, ``w(k) = exp(-iπk/2N)`` per axis and ``X`` the cosine sums of `dct2`,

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

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from ._discretization import GRAPH_SCHEMES, Discretization
from ._gradient import axis_stencils


def _delta(n: int) -> np.ndarray:
    e = np.zeros(n)
    e[0] = 1.0
    return e


def _normal_1d(st, x: np.ndarray) -> np.ndarray:
    """``Dᵀ D x`` for the 1-D table `st`, in float64 NumPy straight from the table."""
    rows = np.nonzero(st.valid)[0]
    d = st.coef[rows] * (x[st.plus[rows]] - x[st.minus[rows]])
    out = np.zeros(st.n)
    np.add.at(out, st.plus[rows], st.coef[rows] * d)
    np.add.at(out, st.minus[rows], -st.coef[rows] * d)
    return out


def _curvature_normal_1d(n: int) -> np.ndarray:
    """``Rᵀ R e₀`` of the periodic second difference ``x[i-1] - 2 x[i] + x[i+1]`` (symmetric, so
    ``Rᵀ = R``), in float64 NumPy."""

    def second(x):
        return np.roll(x, 1) - 2 * x + np.roll(x, -1)

    return second(second(_delta(n)))


@functools.lru_cache(maxsize=64)
def fourier_symbols(disc: Discretization, shape: tuple[int, int], weight: float):
    """The symbol of ``DᵀD + λ R`` on the rfft2 grid as ``x_part[None, :] + y_part[:, None]``.

    ``DᵀD = σx² Dxᵀ Dx + σy² Dyᵀ Dy`` and ``R`` act on one axis each, so the 2-D symbol is a sum of
    1-D ones: `x_part` has length ``W//2 + 1``, `y_part` length ``H`` (float64 NumPy). For a
    wrap-around rule only.
    """
    st_x, st_y = axis_stencils(disc, shape)
    height, width = shape
    sx, sy = disc.scale
    x_part = np.fft.rfft(sx**2 * _normal_1d(st_x, _delta(width))).real
    y_part = np.fft.fft(sy**2 * _normal_1d(st_y, _delta(height))).real
    if weight:
        x_part = x_part + weight * np.fft.rfft(_curvature_normal_1d(width)).real
        y_part = y_part + weight * np.fft.fft(_curvature_normal_1d(height)).real
    return x_part, y_part


@functools.lru_cache(maxsize=64)
def dct_eigenvalues(disc: Discretization, shape: tuple[int, int]):
    """Eigenvalues of ``DᵀD`` in the DCT-II basis per axis, float64 NumPy (one-sided free rule)."""
    st_x, st_y = axis_stencils(disc, shape)
    height, width = shape
    sx, sy = disc.scale
    import scipy.fft

    def eig(st, n, s):
        return s**2 * scipy.fft.dct(_normal_1d(st, _delta(n)), type=2) / scipy.fft.dct(_delta(n), type=2)

    return eig(st_x, width, sx), eig(st_y, height, sy)


#: Symbol parts at most this fraction of the largest symbol are the operator's exact zeros.
NULL_THRESHOLD = 1e-12


@dataclasses.dataclass(frozen=True)
class SeparableInverse:
    """``1 / (y_part[:, None] + x_part[None, :])``: the inverse of a symbol that is a sum of
    one-axis parts (see `fourier_symbols`, `dct_eigenvalues`), and `null_value` where the sum is 0.

    Evaluated where the spectrum is multiplied, never stored: a stored grid is a constant as
    large as the spectrum, and reading it costs the multiplication a pass over memory (measured at
    2048²: 2.5 ms with a stored grid, 1.7 ms computed in the loop).

    The parts are float64 NumPy. `pseudo_inverse` sets the entries that are zero up to rounding to
    exactly 0, so the null set is the same in every dtype.
    """

    x_part: np.ndarray
    y_part: np.ndarray
    null_value: float = 0.0
    x_null: np.ndarray | None = None
    y_null: np.ndarray | None = None

    @classmethod
    def pseudo_inverse(cls, x_part, y_part, *, data_parts=None) -> SeparableInverse:
        """The inverse on the range, `null_value` (0) on the null space: frequencies where both
        parts are at most `NULL_THRESHOLD` of the largest symbol (the parts are eigenvalues of
        positive semi-definite operators, so a vanishing sum means both parts vanish).

        `data_parts`, the parts of ``DᵀD`` alone when the symbol adds a regularizer: where both
        of those vanish, the frequency is a null mode of the gradient, and the inverse there is
        `null_value` whatever the regularizer adds. The right-hand side ``Dᵀ g`` is exactly 0 at
        those frequencies, so the exact solution is too; dividing its rounding residue by ``λ R̂``
        instead would put ``ε / λ`` into the centred checkerboards (at 16 bits in float32, more
        than the height range).
        """
        x_part, y_part = np.asarray(x_part, np.float64), np.asarray(y_part, np.float64)
        threshold = NULL_THRESHOLD * (x_part.max() + y_part.max())
        x_null = y_null = None
        if data_parts is not None:
            x_data, y_data = (np.asarray(part, np.float64) for part in data_parts)
            data_threshold = NULL_THRESHOLD * (x_data.max() + y_data.max())
            x_null, y_null = x_data <= data_threshold, y_data <= data_threshold
        return cls(
            np.where(x_part > threshold, x_part, 0.0),
            np.where(y_part > threshold, y_part, 0.0),
            x_null=x_null,
            y_null=y_null,
        )

    def definite(self) -> SeparableInverse:
        """The same inverse with the largest value on the null space, so that it is definite."""
        smallest = np.inf
        for x in _two_smallest(self.x_part):
            for y in _two_smallest(self.y_part):
                if x + y > 0:
                    smallest = min(smallest, x + y)
        return dataclasses.replace(self, null_value=float(1.0 / smallest))

    def rows(self, rows: slice, dtype) -> jax.Array:
        """The rows `rows` of the inverse in `dtype`, an expression XLA fuses into its reader."""
        return self.at(rows, slice(None), dtype)

    def at(self, rows, cols, dtype) -> jax.Array:
        """The inverse at rows `rows` and columns `cols` (slices or index arrays) as a grid."""
        y, x = jnp.asarray(self.y_part[rows], dtype), jnp.asarray(self.x_part[cols], dtype)
        symbol = y[:, None] + x[None, :]
        positive = symbol > 0
        if self.x_null is not None and self.y_null is not None:
            # An outer product of the two axes' masks in the compiled graph: formed in NumPy it
            # would be a constant the size of the spectrum (33 MB at 8192²) in the program.
            y_null, x_null = jnp.asarray(self.y_null[rows]), jnp.asarray(self.x_null[cols])
            positive &= ~(y_null[:, None] & x_null[None, :])
        return jnp.where(positive, 1 / jnp.where(positive, symbol, 1), jnp.asarray(self.null_value, dtype))


def _two_smallest(part: np.ndarray) -> list[float]:
    """The smallest entry of `part` and its smallest positive one: between them they give the
    smallest positive sum of two parts."""
    positive = part[part > 0]
    return [float(part.min())] + ([float(positive.min())] if positive.size else [])


def scale_in_place(spectrum: jax.Array, inverse: SeparableInverse | ProductSumInverse) -> jax.Array:
    """``spectrum * inverse`` (broadcast over the last two axes), written over `spectrum`.

    Two updates in place (the first row, then the rest) instead of one elementwise product. XLA on
    CPU runs an FFT on the thread that finished the operation before it: after a multi-threaded
    elementwise pass that is usually a worker of its thread pool, where the FFT runs on one thread
    (measured at 1024²: the inverse FFT 4.8 ms from the calling thread, 9.4 ms from a worker).
    An update in place is single-threaded and keeps the calling thread.
    """
    corner = (0,) * (spectrum.ndim - 2)
    dtype = jnp.finfo(spectrum.dtype).dtype
    # Each update reads only the rows it overwrites, so neither needs a copy of `spectrum`; each
    # computes its own rows of the inverse, so that XLA has no shared grid of it to store.
    spectrum = jax.lax.dynamic_update_slice(
        spectrum, spectrum[..., 1:, :] * inverse.rows(slice(1, None), dtype), (*corner, 1, 0)
    )
    return jax.lax.dynamic_update_slice(
        spectrum, spectrum[..., :1, :] * inverse.rows(slice(0, 1), dtype), (*corner, 0, 0)
    )


def fourier_solve(rhs: jax.Array, inverse: SeparableInverse | ProductSumInverse, shape: tuple[int, int]) -> jax.Array:
    """``irfft2(rfft2(rhs) · inverse)``: a system diagonal in Fourier space solved by its inverse
    symbol on the rfft2 grid (see `fourier_symbols`), the product taken in place."""
    return jnp.fft.irfft2(scale_in_place(jnp.fft.rfft2(rhs), inverse), s=shape)


def fourier_solve_with_phase_sums(
    rhs: jax.Array, inverse: SeparableInverse | ProductSumInverse, shape: tuple[int, int], periods: tuple[int, int]
) -> tuple[jax.Array, jax.Array]:
    """`fourier_solve`, and the sums of its solution over each phase ``(i mod a, j mod b)``,
    ``(..., a · b)`` for ``(a, b) = periods`` in {1, 2}, read off the solved spectrum: the sum over
    phase ``(p, q)`` is ``(1 / ab) Σ (−1)^(pu + qv) X[u H/2, v W/2]`` over ``u < a``, ``v < b``, four
    coefficients, where a reduction over the heights would read the grid again."""
    height, width = shape
    a, b = periods
    spectrum = scale_in_place(jnp.fft.rfft2(rhs), inverse)
    rows, cols = np.asarray([0, height // 2][:a]), np.asarray([0, width // 2][:b])
    corners = jnp.real(spectrum[..., rows[:, None], cols[None, :]]).reshape((*spectrum.shape[:-2], a * b))
    signs = np.kron(_HADAMARD[a], _HADAMARD[b])  # (−1)^(pu + qv), rows (p, q), columns (u, v)
    phases = corners @ jnp.asarray(signs / (a * b), corners.dtype)
    return jnp.fft.irfft2(spectrum, s=shape), phases


#: The sign patterns of one axis' phases at its frequencies 0 and n/2: ``(−1)^(p u)``.
_HADAMARD = {1: np.ones((1, 1)), 2: np.asarray([[1.0, 1.0], [1.0, -1.0]])}


def cosine_solve(rhs: jax.Array, inverse: SeparableInverse | ProductSumInverse) -> jax.Array:
    """``idct2(dct2(rhs) · inverse)``: a system diagonal in the DCT-II basis solved by its
    inverse eigenvalues (see `dct_eigenvalues`), in one pass between the FFTs (`diagonal_solve`)."""
    dtype = rhs.dtype
    return diagonal_solve(rhs, lambda rows, cols: inverse.at(rows, cols, dtype))


# The DCT-II by one real FFT (see the module docstring).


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
    shape = (*v.shape[:axis], 2 * half, *v.shape[axis + 1 :])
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


def _forward_fft(x: jax.Array):
    """``V`` (rfft2 of `x` reordered on both axes), ``V(-k1, k2)`` and the twiddles."""
    height, width = x.shape[-2:]
    spectrum = jnp.fft.rfft2(_reorder(_reorder(x, -2), -1))
    cdtype = spectrum.dtype
    mirrored = jnp.roll(spectrum[..., ::-1, :], 1, axis=-2)  # V(-k1, k2)
    w1 = jnp.asarray(_twiddle(height, height), cdtype)[:, None]
    w2 = jnp.asarray(_twiddle(width, width // 2 + 1), cdtype)[None, :]
    return spectrum, mirrored, w1, w2


def _inverse_fft(spectrum: jax.Array, height: int, width: int) -> jax.Array:
    v = jnp.fft.irfft2(spectrum, s=(height, width))
    return _unreorder(_unreorder(v, -2), -1)


def dct2(x: jax.Array) -> jax.Array:
    """The cosine sums ``X(k1, k2) = Σ x(n1, n2) cos(πk1(2n1+1)/2N1) cos(πk2(2n2+1)/2N2)`` over
    the last two axes (``scipy.fft.dctn(x, type=2) / 4``)."""
    width = x.shape[-1]
    spectrum, mirrored, w1, w2 = _forward_fft(x)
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
    return _inverse_fft(_half_spectrum(same, both, rows, cols, height, width, cdtype), height, width)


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
    spectrum, mirrored, w1, w2 = _forward_fft(x)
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
    return _inverse_fft(
        _half_spectrum(same, both, row_mirror, col_mirror, height, width, spectrum.dtype), height, width
    )


# The operators other tools use (issue 16): ``Dx = Sy ⊗ Mx`` and ``Dy = My ⊗ Sx`` make the symbol
# of ``DᵀD`` a sum of products of one-axis parts, ``σx² |m̂(ωx)|² |ŝ(ωy)|² + σy² |ŝ(ωx)|² |m̂(ωy)|²``,
# no longer a sum of one-axis parts: `ProductSumInverse` inverts it.


def _axis_parts(disc: Discretization, omega: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(|m̂|², |ŝ|²)`` at the frequencies `omega`: the difference's and the smoothing's
    squared symbols (float64). Centred: ``|2 sin ω|²``; spectral: ``ω²``, 0 at the Nyquist
    frequency; smoothing ``(a + 2b cos ω)²`` for taps ``(b, a, b)`` summing to 1."""
    from ._discretization import SMOOTHING

    if disc.scheme == "spectral":
        return np.where(np.isclose(np.abs(omega), np.pi), 0.0, omega**2), np.ones_like(omega)
    b, a, _ = SMOOTHING[disc.scheme]
    return (2 * np.sin(omega)) ** 2, (a + 2 * b * np.cos(omega)) ** 2


def _fourier_omega(n: int, half: bool) -> np.ndarray:
    """The angular frequencies of the rfft (`half`) or fft grid of `n` samples, in (−π, π];
    the spectral derivative's Nyquist frequency is 0."""
    k = np.arange(n // 2 + 1) if half else np.fft.fftfreq(n) * n
    omega = 2 * np.pi * np.asarray(k, float) / n
    if n % 2 == 0:
        omega[np.isclose(np.abs(omega), np.pi)] = np.pi
    return omega


def product_terms(disc: Discretization, shape: tuple[int, int], weight: float, *, cosine: bool = False):
    """The symbol of ``DᵀD + λR`` as terms ``(x_part, y_part)`` whose products sum to it, and the
    number of leading terms that are ``DᵀD``'s. On the rfft2 grid (wrap-around), or with `cosine`
    in the DCT-II basis of the nearest problem it diagonalizes (frequencies ``πk/N``)."""
    height, width = shape
    sx, sy = disc.scale
    if cosine:
        wx, wy = np.pi * np.arange(width) / width, np.pi * np.arange(height) / height
    else:
        wx, wy = _fourier_omega(width, True), _fourier_omega(height, False)
    (mx, smx), (my, smy) = _axis_parts(disc, wx), _axis_parts(disc, wy)
    terms = [(sx**2 * mx, smy), (smx, sy**2 * my)]
    if weight:
        # The curvature regularizer: (2 - 2 cos ω)² per axis, i.e. 16 sin⁴(ω/2).
        rx, ry = (2 - 2 * np.cos(wx)) ** 2, (2 - 2 * np.cos(wy)) ** 2
        terms += [(weight * rx, np.ones_like(wy)), (np.ones_like(wx), weight * ry)]
    return tuple(terms), 2


@dataclasses.dataclass(frozen=True, eq=False)
class ProductSumInverse:
    """``1 / Σ_t y_t[:, None] x_t[None, :]`` where that symbol is `positive` (a float64 host
    grid: the zeros up to rounding, and the gradient's null frequencies, are excluded), and
    `null_value` elsewhere. Same interface as `SeparableInverse` (`rows`, `at`), for
    `fourier_solve` and `cosine_solve`."""

    terms: tuple[tuple[np.ndarray, np.ndarray], ...]
    positive: np.ndarray
    null_value: float = 0.0

    @classmethod
    def build(cls, terms, data_terms: int, *, exclude_data_null: bool, null_value: float = 0.0):
        """The inverse of the symbol of `terms`; with `exclude_data_null`, also `null_value`
        where the first `data_terms` (``DᵀD``) vanish, whatever the regularizer adds there (the
        right-hand side ``Dᵀ g`` is exactly 0 there; see `SeparableInverse.pseudo_inverse`)."""

        def total(ts) -> np.ndarray:
            return np.asarray(sum(y[:, None] * x[None, :] for x, y in ts))

        symbol = total(terms)
        positive = symbol > NULL_THRESHOLD * symbol.max()
        if exclude_data_null:
            data = total(terms[:data_terms])
            positive &= data > NULL_THRESHOLD * data.max()
        positive.setflags(write=False)
        return cls(tuple(terms), positive, float(null_value))

    def rows(self, rows: slice, dtype) -> jax.Array:
        return self.at(rows, slice(None), dtype)

    def at(self, rows, cols, dtype) -> jax.Array:
        symbol = sum(jnp.asarray(y[rows], dtype)[:, None] * jnp.asarray(x[cols], dtype)[None, :] for x, y in self.terms)
        positive = jnp.asarray(self.positive[rows][:, cols])
        return jnp.where(positive, 1 / jnp.where(positive, symbol, 1), jnp.asarray(self.null_value, dtype))


def gradient_symbol(disc: Discretization, shape: tuple[int, int]) -> np.ndarray:
    """``σx² |Dx(ω)|² + σy² |Dy(ω)|²``, the symbol of ``DᵀD`` on the rfft2 grid of `shape` under
    wrap-around, for every scheme (float64)."""
    if disc.scheme in GRAPH_SCHEMES:
        x_part, y_part = fourier_symbols(disc, shape, 0.0)
        return y_part[:, None] + x_part[None, :]
    terms, _ = product_terms(disc, shape, 0.0)
    return np.asarray(sum(y[:, None] * x[None, :] for x, y in terms))


# The DST-I, for heights given on the boundary (Dirichlet).


def sine_eigenvalues(n: int) -> np.ndarray:
    """Eigenvalues of the one-sided path Laplacian on the ``n - 2`` inner samples of an axis whose
    end samples are given: ``tridiag(-1, 2, -1)``, diagonal in the DST-I basis with
    ``e_k = 4 sin²(πk / 2(n - 1))``, ``k = 1 … n - 2``; float64 NumPy."""
    k = np.arange(1, n - 1)
    return 4.0 * np.sin(np.pi * k / (2 * (n - 1))) ** 2


def dst1(x: jax.Array, axis: int) -> jax.Array:
    """The sine sums ``X_k = Σ_j x_j sin(π j k / (m + 1))``, ``j, k = 1 … m``, along `axis`, by one
    real FFT of the odd extension ``[0, x, 0, -x reversed]``: its transform is ``-2i X``. Applied
    twice it is ``(m + 1) / 2`` times the identity."""
    axis = axis % x.ndim
    m = x.shape[axis]
    zero = jnp.zeros_like(jax.lax.slice_in_dim(x, 0, 1, axis=axis))
    extended = jnp.concatenate([zero, x, zero, -jax.lax.rev(x, (axis,))], axis=axis)
    spectrum = jnp.fft.rfft(extended, axis=axis)
    return -0.5 * jnp.imag(jax.lax.slice_in_dim(spectrum, 1, m + 1, axis=axis)).astype(x.dtype)


def sine_solve(rhs: jax.Array, inverse: SeparableInverse) -> jax.Array:
    """``S⁻¹ (inverse · S rhs)`` over the last two axes, with ``S`` the DST-I on each: a system
    diagonal in the sine basis (see `sine_eigenvalues`) solved by its inverse eigenvalues."""
    rows, cols = rhs.shape[-2:]
    coefficients = dst1(dst1(rhs, -1), -2) * inverse.at(slice(None), slice(None), rhs.dtype)
    return dst1(dst1(coefficients, -2), -1) * (4.0 / ((rows + 1) * (cols + 1)))


# The Fourier solve of one map split over devices by rows.

#: The mesh axis along which `fourier_solve_split` splits the rows.
ROWS = "rows"


def fourier_solve_split(rhs: jax.Array, inverse: SeparableInverse, shape: tuple[int, int], devices) -> jax.Array:
    """`fourier_solve` of one map ``(H, W)`` with its rows split evenly over `devices`.

    Each device holds ``H / n`` rows. It transforms them along the columns (`rfft`), one
    ``all_to_all`` hands each device a block of the spectrum's columns with every row, the row
    transform, the diagonal solve and its inverse run there, and a second ``all_to_all`` returns the
    rows for the last column transform. No device holds more than its share of the map or of the
    spectrum (whose ``W/2 + 1`` columns are padded to a multiple of ``n``).
    """
    from jax.sharding import Mesh, PartitionSpec

    width = shape[1]
    count = len(devices)
    columns = width // 2 + 1
    block = -(-columns // count)
    dtype = rhs.dtype
    # Each device's columns of the inverse, from the 1-D parts: no grid of it is stored.
    pad = block * count - columns
    x_part = jnp.asarray(np.pad(inverse.x_part, (0, pad)), dtype)
    y_part = jnp.asarray(inverse.y_part, dtype)
    x_null = None if inverse.x_null is None else jnp.asarray(np.pad(inverse.x_null, (0, pad)))
    y_null = None if inverse.y_null is None else jnp.asarray(inverse.y_null)

    def local(rows: jax.Array) -> jax.Array:
        spectrum = jnp.fft.rfft(rows, axis=-1)
        spectrum = jnp.pad(spectrum, ((0, 0), (0, pad)))
        spectrum = jax.lax.all_to_all(spectrum, ROWS, split_axis=1, concat_axis=0, tiled=True)
        spectrum = jnp.fft.fft(spectrum, axis=0)
        start = jax.lax.axis_index(ROWS) * block
        x = jax.lax.dynamic_slice_in_dim(x_part, start, block)
        symbol = y_part[:, None] + x[None, :]
        positive = symbol > 0
        if x_null is not None and y_null is not None:
            positive &= ~(y_null[:, None] & jax.lax.dynamic_slice_in_dim(x_null, start, block)[None, :])
        scale = jnp.where(positive, 1 / jnp.where(positive, symbol, 1), jnp.asarray(inverse.null_value, dtype))
        spectrum = jnp.fft.ifft(spectrum * scale, axis=0)
        spectrum = jax.lax.all_to_all(spectrum, ROWS, split_axis=0, concat_axis=1, tiled=True)
        return jnp.fft.irfft(spectrum[:, :columns], n=width, axis=-1)

    mesh = Mesh(np.asarray(devices), (ROWS,))
    split = PartitionSpec(ROWS, None)
    return jax.shard_map(local, mesh=mesh, in_specs=split, out_specs=split)(rhs)
