"""The null space of the operators other tools use (issue 16): no graph, but a product.

Their gradient is ``Dx = Sy ⊗ Mx`` and ``Dy = My ⊗ Sx``: a difference ``M`` along one axis and a
smoothing ``S`` (the identity for the spectral derivative) across it. Choosing on each axis a
basis adapted to both ``N(S)`` and ``N(M)`` (one exists for any two subspaces), the null spaces of
``Dx`` and ``Dy`` are spanned by products of basis vectors, and so is their intersection:

    N(D) = Zy ⊗ R^W  +  R^H ⊗ Zx  +  N(Sy) ⊗ N(Sx)  +  N(My) ⊗ N(Mx),    Z = N(S) ∩ N(M).

For Sobel ``Z`` is the Nyquist line ``(−1)^i``, which its smoothing and the centred difference both
annihilate, so the first two terms hold H + W modes. Nothing here forms a basis on the grid or a
matrix of that size: the space is split orthogonally as

    A = Zy ⊗ R^W,    B = Zy⊥ ⊗ Zx,    C = the rest, the products of the 1-D null spaces less
                                          their parts along Zy and Zx (at most eight modes),

``A`` and ``B`` kept as their 1-D factors, ``C`` as a few products of 1-D vectors. Each 1-D null
space comes in closed form (`axis_factors`): off the wrap-around rule the rows of ``S`` and ``M``
away from the ends are one three-tap stencil, whose null sequences are powers of the roots of its
characteristic polynomial; the end rows then cut that plane down.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import cast

import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg
import scipy.sparse

from ._discretization import Discretization

#: Singular values or symbol magnitudes at most this fraction of the largest are zeros.
_NULL_RTOL = 1e-10

#: The largest basis on the grid `ProductNullSpace.basis` forms.
BASIS_BYTES = 2**30


def _null_columns(matrix: np.ndarray, scale: float | None = None) -> np.ndarray:
    """An orthonormal basis of the null space of `matrix` (rows × n), as columns (n × k): the
    right singular vectors whose singular value is at most `_NULL_RTOL` times `scale` (the norm of
    the operator `matrix` restricts; by default its own largest singular value)."""
    if matrix.size == 0:
        return np.eye(matrix.shape[1])
    _, singular, vt = np.linalg.svd(matrix, full_matrices=matrix.shape[0] < matrix.shape[1])  # no n × n U
    largest = (singular[0] if singular.size else 0.0) if scale is None else scale
    rank = int(np.sum(singular > _NULL_RTOL * max(largest, 1e-300)))
    return vt[rank:].T.copy()


def _circulant_null(*first_rows: np.ndarray) -> np.ndarray:
    """An orthonormal real basis (n × k) of the common null space of circulant matrices given
    by their first rows: the frequencies where every symbol vanishes, as cosines and sines."""
    n = first_rows[0].size
    zero = np.ones(n, bool)
    for row in first_rows:
        symbol = np.abs(np.fft.fft(row))
        zero &= symbol <= _NULL_RTOL * max(symbol.max(), 1e-300)
    j = np.arange(n)
    columns = []
    for k in np.nonzero(zero)[0]:
        if k > n - k:
            continue  # the conjugate frequency of one already taken
        columns.append(np.cos(2 * np.pi * k * j / n))
        if 0 < k < n - k:
            columns.append(np.sin(2 * np.pi * k * j / n))
    basis = np.array(columns).T if columns else np.zeros((n, 0))
    return basis / np.linalg.norm(basis, axis=0, keepdims=True) if columns else basis


def _recurrence_solutions(taps: tuple[float, float, float], n: int) -> np.ndarray | None:
    """An orthonormal basis (n × 2) of the sequences on which the stencil ``taps`` (offsets −1, 0,
    1) vanishes at every sample but the two ends: ``z^i`` for the roots ``z`` of its characteristic
    polynomial (``i z^i`` with a double root; cosine and sine of a complex pair), each scaled to be
    at most 1, so powers of a root off the unit circle decay from the end where they are largest.
    `None` if an end tap is zero (no two-dimensional plane)."""
    low, centre, high = taps
    if low == 0 or high == 0:
        return None
    roots = np.roots([high, centre, low])
    i = np.arange(n)

    def powers(z: complex) -> np.ndarray:
        return z ** (i if abs(z) <= 1 else i - (n - 1))

    if abs(roots[0] - roots[1]) <= 1e-6 * max(1.0, abs(roots[0])):  # a double root, real
        z = float(np.mean(roots).real)
        columns = [powers(z), (i / n) * powers(z)]
    elif abs(np.imag(roots[0])) > 1e-12:  # a complex pair
        w = powers(complex(roots[0]))
        columns = [np.real(w), np.imag(w)]
    else:
        columns = [np.real(powers(float(np.real(z)))) for z in roots]
    q, _ = np.linalg.qr(np.stack(columns, axis=1).astype(float))
    return q


def _sparse(entries: tuple[np.ndarray, np.ndarray, np.ndarray], n: int) -> scipy.sparse.csr_array:
    rows, cols, values = entries
    return scipy.sparse.csr_array((values, (rows, cols)), shape=(n, n))


def _operator_norm(matrix: scipy.sparse.csr_array) -> float:
    """A bound on the spectral norm, ``sqrt(‖·‖₁ ‖·‖∞)``."""
    absolute = abs(matrix)
    return float(np.sqrt(absolute.sum(axis=0).max() * absolute.sum(axis=1).max()))


def _restricted_null(matrix: scipy.sparse.csr_array, plane: np.ndarray | None) -> np.ndarray:
    """The null space of `matrix`, searched in `plane` (orthonormal columns) that holds it, and
    checked; the dense SVD if there is no plane or the check fails."""
    scale = _operator_norm(matrix)
    if plane is not None:
        null = plane @ _null_columns(matrix @ plane, scale)
        if not null.size or np.abs(matrix @ null).max() <= 1e-9 * scale:
            return null
    return _null_columns(matrix.toarray())


def axis_factors(disc: Discretization, n: int, y_axis: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(N(S), N(M), Z)`` along one axis in the image frame, orthonormal columns, in ``O(n)``
    work (circulant symbols under wrap-around, `_recurrence_solutions` otherwise)."""
    from ._stencil import smoothing_1d, spectral_symbol, stencil_1d

    if disc.scheme == "spectral":  # S = I; M is the Fourier derivative, wrap-around only
        derivative = np.fft.irfft(spectral_symbol(n), n=n)  # a column of a circulant
        factors = [np.zeros((n, 0)), _circulant_null(derivative), np.zeros((n, 0))]
    else:
        smoothing = smoothing_1d(disc.scheme, disc.boundary, n)
        rows, cols, values = smoothing.entries()
        keep = smoothing.valid[rows]
        s = _sparse((rows[keep], cols[keep], values[keep]), n)
        m = _sparse(stencil_1d("centred", disc.boundary, n).entries(), n)
        if disc.periodic:
            first_s, first_m = s[[0]].toarray()[0], m[[0]].toarray()[0]
            factors = [_circulant_null(first_s), _circulant_null(first_m), _circulant_null(first_s, first_m)]
        else:
            b, a, _ = smoothing.taps
            null_s = _restricted_null(s, _recurrence_solutions((b, a, b), n) if n > 4 else None)
            null_m = _restricted_null(m, _recurrence_solutions((-1.0, 0.0, 1.0), n) if n > 4 else None)
            both = null_m @ _null_columns(s @ null_m, _operator_norm(s)) if null_m.size else null_m
            factors = [null_s, null_m, both]
    if y_axis and disc.y_up:
        factors = [f[::-1].copy() for f in factors]
    for f in factors:
        f.setflags(write=False)
    return factors[0], factors[1], factors[2]


def _orthonormal(u: np.ndarray) -> np.ndarray:
    """An orthonormal basis of the span of the columns of `u` (unit columns or shorter), the
    directions of singular value at most 1e-8 dropped."""
    if not u.shape[1]:
        return u
    left, singular, _ = np.linalg.svd(u, full_matrices=False)
    return left[:, singular > 1e-8]


def _pivot_rows(z: np.ndarray) -> np.ndarray:
    """``k`` rows of `z` ``(n, k)`` (orthonormal columns) at which it is best invertible."""
    if not z.shape[1]:
        return np.zeros(0, int)
    _, _, pivots = cast(tuple[np.ndarray, ...], scipy.linalg.qr(z.T, mode="economic", pivoting=True))
    return np.sort(pivots[: z.shape[1]])


@dataclasses.dataclass(frozen=True, eq=False)
class ProductNullSpace:
    """The null space of an operator other tools use, as ``A ⊕ B ⊕ C`` (module docstring).

    - `lines_y` ``Zy`` ``(H, k)`` and `lines_x` ``Zx`` ``(W, l)``: orthonormal columns. A vector of
      ``A`` is ``Zy a`` (``a`` of shape ``(k, W)``), one of ``B`` is ``β Zxᵀ`` (``β`` ``(H, l)``
      orthogonal to ``Zy``): ``a`` and ``β`` are its coordinates, of the same norm.
    - `blocks` and `coords`: ``C``, spanned by the products ``U ⊗ V`` of each block (``U ⊥ Zy``,
      ``V ⊥ Zx``; pixel ``(r, c)`` of block vector ``(i, j)`` is ``U[r, i] V[c, j]``), `coords`
      (span × m) turning the spanning set into an orthonormal basis.
    - `root_pixels`: pixels whose heights fix the null-space component (the free constants): all of
      the rows `line_rows` (where ``Zy`` is invertible) for ``A``, the columns `line_columns` for
      ``B`` off those rows, and `m` more for ``C``, chosen where ``C``'s modes, less what ``A ⊕ B``
      interpolates of them, are independent (`small_lines` and `small_inverse` hold that).

    Same interface as `NullSpace` (`dimension`, `basis`, `project_out`, `root_pixels`), without
    labels.
    """

    shape: tuple[int, int]
    lines_y: np.ndarray
    lines_x: np.ndarray
    blocks: tuple[tuple[np.ndarray, np.ndarray], ...]
    coords: np.ndarray
    line_rows: np.ndarray
    line_columns: np.ndarray
    root_pixels: tuple[tuple[int, int], ...]
    small_roots: np.ndarray
    small_lines: tuple[np.ndarray, np.ndarray]
    small_inverse: np.ndarray

    @property
    def dimension(self) -> int:
        height, width = self.shape
        k_y, k_x = self.lines_y.shape[1], self.lines_x.shape[1]
        return k_y * width + (height - k_y) * k_x + self.coords.shape[1]

    # -- the lines A ⊕ B -------------------------------------------------------------------------

    def off_lines_y(self, v):
        """``v − Zy Zyᵀ v`` along the first of the last two axes (NumPy or JAX)."""
        z = self.lines_y if isinstance(v, np.ndarray) else jnp.asarray(self.lines_y, v.dtype)
        return v - z @ (z.T @ v)

    def line_coordinates(self, h: jax.Array) -> tuple[jax.Array, jax.Array]:
        """``(a, β)``: the coordinates of the projection of `h` on ``A`` and on ``B``."""
        zy, zx = jnp.asarray(self.lines_y, h.dtype), jnp.asarray(self.lines_x, h.dtype)
        return zy.T @ h, self.off_lines_y(h @ zx)

    def from_lines(self, a: jax.Array | np.ndarray, beta: jax.Array | np.ndarray) -> jax.Array:
        """``Zy a + β Zxᵀ``."""
        zy, zx = jnp.asarray(self.lines_y, a.dtype), jnp.asarray(self.lines_x, a.dtype)
        return zy @ a + beta @ zx.T

    def interpolate_lines(self, on_rows, on_columns):
        """The coordinates ``(a, β)`` of the vector of ``A ⊕ B`` whose heights are `on_rows`
        ``(..., k, W)`` on the `line_rows` and `on_columns` ``(..., H, l)`` on the `line_columns`
        (read off those rows only). With ``E = Zy Zy[R]⁻¹``: ``γ = (v[:, C] − E v[R, C]) Zx[C]⁻ᵀ``
        off the rows, 0 on them; ``β = γ − Zy Zyᵀ γ``; ``a = Zy[R]⁻¹ (v[R] − β[R] Zxᵀ)``. NumPy or
        JAX, in float64 constants."""
        xp = np if isinstance(on_rows, np.ndarray) else jnp
        dtype = on_rows.dtype
        zy, zx = self.lines_y, self.lines_x
        rows, columns = self.line_rows, self.line_columns
        inverse_y = np.linalg.inv(zy[rows]) if rows.size else np.zeros((0, 0))
        spread = zy @ inverse_y  # E, (H, k)
        inverse_x = np.linalg.inv(zx[columns]) if columns.size else np.zeros((0, 0))
        gamma = on_columns - xp.asarray(spread, dtype) @ on_columns[..., rows, :]
        gamma = gamma @ xp.asarray(inverse_x.T, dtype)  # 0 on the rows R, as E[R] = I
        beta = gamma - xp.asarray(zy, dtype) @ (xp.asarray(zy.T, dtype) @ gamma)
        a = xp.asarray(inverse_y, dtype) @ (on_rows - beta[..., rows, :] @ xp.asarray(zx.T, dtype))
        return a, beta

    # -- the small part C ------------------------------------------------------------------------

    def _sizes(self) -> list[tuple[int, int]]:
        return [(u.shape[1], v.shape[1]) for u, v in self.blocks]

    def small_coordinates(self, h: jax.Array) -> jax.Array:
        """The coordinates of the projection of `h` on ``C``, ``(..., m)``."""
        if not self.blocks:
            return jnp.zeros((*h.shape[:-2], 0), h.dtype)
        parts = [
            (jnp.asarray(u.T, h.dtype) @ h @ jnp.asarray(v, h.dtype)).reshape((*h.shape[:-2], -1))
            for u, v in self.blocks
        ]
        return jnp.concatenate(parts, axis=-1) @ jnp.asarray(self.coords, h.dtype)

    def from_small(self, coordinates: jax.Array) -> jax.Array:
        """The vector of ``C`` with `coordinates`, on the grid."""
        batch = coordinates.shape[:-1]
        out = jnp.zeros((*batch, *self.shape), coordinates.dtype)
        span = coordinates @ jnp.asarray(self.coords.T, coordinates.dtype)
        start = 0
        for (u, v), (a, b) in zip(self.blocks, self._sizes(), strict=True):
            c = span[..., start : start + a * b].reshape((*batch, a, b))
            start += a * b
            out = out + jnp.asarray(u, c.dtype) @ c @ jnp.asarray(v.T, c.dtype)
        return out

    def small_factors(self) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """``C``'s basis vectors as sums of products: per block ``(U, c, V)``, ``c`` of shape
        ``(m, i, j)``, mode ``t`` being ``Σ U c[t] Vᵀ``."""
        out, start = [], 0
        for (u, v), (a, b) in zip(self.blocks, self._sizes(), strict=True):
            out.append((u, self.coords[start : start + a * b].T.reshape(-1, a, b), v))
            start += a * b
        return out

    # -- the interface of NullSpace --------------------------------------------------------------

    def project(self, h: jax.Array) -> jax.Array:
        """The orthogonal projection of `h` on the null space, on any leading batch axes."""
        return self.from_lines(*self.line_coordinates(h)) + self.from_small(self.small_coordinates(h))

    def projection_energy(self, h: jax.Array) -> jax.Array:
        """``‖P h‖²``, the squared norm of that projection, ``(...)``."""
        a, beta = self.line_coordinates(h)
        total = jnp.sum(a**2, axis=(-2, -1)) + jnp.sum(beta**2, axis=(-2, -1))
        return total + jnp.sum(self.small_coordinates(h) ** 2, axis=-1)

    def project_out(self, h: jax.Array) -> jax.Array:
        """`h` minus its orthogonal projection on the null space."""
        from ._null_space import projected_out

        return projected_out(self, h)

    def _minus_projection(self, h: jax.Array) -> jax.Array:
        return h - self.project(h)

    def basis(self, dtype=np.float64) -> np.ndarray:
        """An orthonormal basis, shape ``(dimension, H, W)``, in float64 on the host, for small
        grids: it holds ``(H + W) H W`` numbers for Sobel, and more than `BASIS_BYTES` is refused."""
        height, width = self.shape
        size = self.dimension * height * width * np.dtype(dtype).itemsize
        if size > BASIS_BYTES:
            raise ValueError(
                f"a basis of this null space holds {self.dimension} modes of {height}x{width} pixels "
                f"({size / 2**30:.1f} GiB); use project, project_out or match, which work from its 1-D factors."
            )
        zy, zx = self.lines_y, self.lines_x
        modes = [np.einsum("hi,wc->iwhc", zy, np.eye(width)).reshape(-1, height, width)]
        if zx.shape[1]:
            full, _ = np.linalg.qr(np.concatenate([zy, np.eye(height)], axis=1))
            across = full[:, zy.shape[1] : height]  # an orthonormal basis of Zy⊥
            modes.append(np.einsum("hi,wj->ijhw", across, zx).reshape(-1, height, width))
        small = np.zeros((self.coords.shape[1], height, width))
        for u, c, v in self.small_factors():
            small += u @ c @ v.T
        modes.append(small)
        return np.concatenate(modes, axis=0).astype(dtype)

    def match(self, h: jax.Array, constants: jax.Array) -> jax.Array:
        """`h` plus the null-space vector that makes its heights at the root pixels `constants`:
        `interpolate_lines` of the wanted change, then ``C``'s modes less their interpolation, by
        the change that `small_inverse` gives at the small roots."""
        rows, cols = np.asarray(self.root_pixels, int).reshape(-1, 2).T
        change = jnp.zeros(h.shape, h.dtype).at[..., rows, cols].set(constants - h[..., rows, cols])
        a, beta = self.interpolate_lines(change[..., self.line_rows, :], change[..., :, self.line_columns])
        lines = self.from_lines(a, beta)
        r, c = self.small_roots.T if self.small_roots.size else (np.zeros(0, int), np.zeros(0, int))
        small = (change[..., r, c] - lines[..., r, c]) @ jnp.asarray(self.small_inverse.T, h.dtype)
        small_a, small_beta = (jnp.asarray(x, h.dtype) for x in self.small_lines)
        a = a - jnp.einsum("...t,tkw->...kw", small, small_a)
        beta = beta - jnp.einsum("...t,thl->...hl", small, small_beta)
        return h + self.from_lines(a, beta) + self.from_small(small)


def _small_gram(blocks) -> np.ndarray:
    """The Gram matrix of the spanning set of ``C``, block by block: ``(Uₖᵀ Uₗ) ⊗ (Vₖᵀ Vₗ)``."""
    return np.block([[np.kron(uk.T @ ul, vk.T @ vl) for ul, vl in blocks] for uk, vk in blocks])


@functools.lru_cache(maxsize=64)
def product_null_space(disc: Discretization, shape: tuple[int, int]) -> ProductNullSpace:
    """The null space of an operator other tools use on `shape` (see the module docstring)."""
    height, width = shape
    null_s_y, null_m_y, lines_y = axis_factors(disc, height, True)
    null_s_x, null_m_x, lines_x = axis_factors(disc, width, False)

    def off(u: np.ndarray, z: np.ndarray) -> np.ndarray:
        return _orthonormal(u - z @ (z.T @ u))

    blocks = []
    for u, v in ((null_s_y, null_s_x), (null_m_y, null_m_x)):
        u, v = off(u, lines_y), off(v, lines_x)
        if u.shape[1] and v.shape[1]:
            blocks.append((u, v))
    gram = _small_gram(blocks) if blocks else np.zeros((0, 0))
    eigenvalues, vectors = np.linalg.eigh((gram + gram.T) / 2)
    keep = eigenvalues > 1e-9 * max(eigenvalues.max(initial=0.0), 1e-300)
    coords = vectors[:, keep] / np.sqrt(eigenvalues[keep])
    for u, v in blocks:
        u.setflags(write=False)
        v.setflags(write=False)
    line_rows, line_columns = _pivot_rows(lines_y), _pivot_rows(lines_x)
    space = ProductNullSpace(
        shape,
        lines_y,
        lines_x,
        tuple(blocks),
        coords,
        line_rows,
        line_columns,
        (),
        np.zeros((0, 2), int),
        (np.zeros((0, lines_y.shape[1], width)), np.zeros((0, height, lines_x.shape[1]))),
        np.zeros((0, 0)),
    )
    return _with_roots(space)


def _with_roots(space: ProductNullSpace) -> ProductNullSpace:
    """`space` with its root pixels: those of the lines (the class docstring), then ``C``'s, by
    column-pivoted QR of its modes less their interpolation by ``A ⊕ B`` (which vanishes there)
    at candidate pixels: the first and last rows and columns, or every pixel if those do not
    suffice."""
    height, width = space.shape
    rows, columns = space.line_rows, space.line_columns
    off_rows = np.setdiff1d(np.arange(height), rows)
    line_roots = [(int(r), int(c)) for r in rows for c in range(width)]
    line_roots += [(int(r), int(c)) for r in off_rows for c in columns]
    factors = space.small_factors()
    count = space.coords.shape[1]

    def modes_at(r: np.ndarray, c: np.ndarray) -> np.ndarray:
        """``C``'s modes at the pixels ``(r, c)``, ``(m, pixels)``."""
        return sum((np.einsum("pi,tij,pj->tp", u[r], cc, v[c]) for u, cc, v in factors), np.zeros((count, r.size)))

    on_rows = np.zeros((count, rows.size, width))
    on_columns = np.zeros((count, height, columns.size))
    for u, cc, v in factors:
        on_rows += np.einsum("ri,tij,wj->trw", u[rows], cc, v)
        on_columns += np.einsum("hi,tij,cj->thc", u, cc, v[columns])
    small_a, small_beta = space.interpolate_lines(on_rows, on_columns)
    zy, zx = space.lines_y, space.lines_x

    def residual_at(r: np.ndarray, c: np.ndarray) -> np.ndarray:
        lines = np.einsum("pk,tkp->tp", zy[r], small_a[:, :, c]) + np.einsum("tpl,pl->tp", small_beta[:, r, :], zx[c])
        return modes_at(r, c) - lines

    small_roots = np.zeros((0, 2), int)
    if count:
        band = min(4, height, width)
        index = np.arange(height * width).reshape(height, width)
        edges = [index[:band], index[-band:], index[:, :band], index[:, -band:]]
        candidates = np.unique(np.concatenate([e.ravel() for e in edges]))
        off_line_roots = ~np.isin(index // width, rows) & ~np.isin(index % width, columns)
        for pixels in (candidates[off_line_roots.ravel()[candidates]], index[off_line_roots]):
            r, c = np.divmod(pixels, width)
            at = residual_at(r, c)
            _, triangle, pivots = cast(tuple[np.ndarray, ...], scipy.linalg.qr(at, mode="economic", pivoting=True))
            diagonal = np.abs(np.diag(triangle))[:count]
            if diagonal.size == count and diagonal.min() > 1e-8 * diagonal.max():
                small_roots = np.stack(np.divmod(pixels[pivots[:count]], width), axis=1)
                break
        assert small_roots.shape[0] == count, "the null space has no root pixels"
    small_inverse = np.linalg.inv(residual_at(*small_roots.T).T) if count else np.zeros((0, 0))
    roots = sorted(line_roots + [(int(r), int(c)) for r, c in small_roots])
    return dataclasses.replace(
        space,
        root_pixels=tuple(roots),
        small_roots=small_roots,
        small_lines=(small_a, small_beta),
        small_inverse=small_inverse,
    )
