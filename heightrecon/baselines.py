"""Three standard integrators from the literature, written from their published formulas.

They integrate a gradient field without knowing how the normal map was made, so on a map made with
another discretization they show what a mismatch costs. Both take the derivatives of the height
per pixel along the columns (``gx = ∂h/∂column``) and the rows (``gy = ∂h/∂row``), shape
``(..., H, W)``; `pixel_gradients` computes them from a normal map and its `Discretization`. They
return the height of zero mean (their free constant).

- `frankot_chellappa`: R. T. Frankot and R. Chellappa, "A method for enforcing integrability in
  shape from shading algorithms", IEEE TPAMI 10(4):439–451, 1988.
- `simchony`: T. Simchony, R. Chellappa and M. Shao, "Direct analytical methods for solving Poisson
  equations in computer vision problems", IEEE TPAMI 12(5):435–446, 1990.
- `horn_brooks`: B. K. P. Horn and M. J. Brooks, "The variational approach to shape from shading",
  Computer Vision, Graphics, and Image Processing 33(2):174–208, 1986.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.fft import dctn, idctn

from ._arrays import Height, HeightLike, NormalsLike, Slope
from ._discretization import Discretization
from ._reconstruct import slopes_from_normals
from ._validate import as_float_array

__all__ = ["frankot_chellappa", "horn_brooks", "pixel_gradients", "simchony"]


def pixel_gradients(normals: NormalsLike, disc: Discretization) -> tuple[Slope, Slope]:
    """Derivatives per pixel ``(∂h/∂column, ∂h/∂row)`` that the normal map of `disc` encodes.

    The slopes ``p = σx dx h``, ``q = σy dy h`` of Eq 4/6 divided by ``σ`` and by the span of the
    difference (1 sample for one-sided, 2 for centred): ``p Δx`` with ``Δx`` = `disc.spacing`. The
    y derivative changes sign when the map's y axis runs up the image.
    """
    p, q = slopes_from_normals(normals, disc)
    dx, dy = disc.spacing
    row_sign = -1.0 if disc.y_up else 1.0
    return p * dx, row_sign * q * dy


def _angular_frequencies(n: int) -> np.ndarray:
    return 2 * np.pi * np.fft.fftfreq(n)


def frankot_chellappa(gx: HeightLike, gy: HeightLike) -> Height:
    """The Frankot–Chellappa projection: the periodic surface whose continuous gradient is closest
    to ``(gx, gy)`` in the least-squares sense.

    With ``u, v`` the angular frequencies of the columns and rows (``2π k / n``) and hats for the 2-D
    discrete Fourier transform, the projection is

        ẑ(u, v) = (-i u ĝx - i v ĝy) / (u² + v²),    ẑ(0, 0) = 0,

    and the height is the real part of the inverse transform. It assumes a periodic surface and
    exact derivatives ``i u``, ``i v``, not any finite difference.
    """
    return _frankot_chellappa(as_float_array(gx, "gx"), as_float_array(gy, "gy"))


@jax.jit
def _frankot_chellappa(gx: jax.Array, gy: jax.Array) -> jax.Array:
    height, width = gx.shape[-2:]
    u = jnp.asarray(_angular_frequencies(width), gx.dtype)[None, :]
    v = jnp.asarray(_angular_frequencies(height), gx.dtype)[:, None]
    denominator = u * u + v * v
    denominator = denominator.at[0, 0].set(1)
    numerator = -1j * u * jnp.fft.fft2(gx) - 1j * v * jnp.fft.fft2(gy)
    z = (numerator / denominator).at[..., 0, 0].set(0)
    return jnp.real(jnp.fft.ifft2(z)).astype(gx.dtype)


def _face_divergence(g: jax.Array, axis: int) -> jax.Array:
    """``g[i+½] - g[i-½]`` with faces ``g[i+½] = (g[i] + g[i+1]) / 2`` inside and 0 on the two
    boundary faces: centred differences ``(g[i+1] - g[i-1]) / 2`` in the interior."""
    axis = axis % g.ndim
    n = g.shape[axis]
    faces = (jax.lax.slice_in_dim(g, 0, n - 1, axis=axis) + jax.lax.slice_in_dim(g, 1, n, axis=axis)) / 2
    pad = [(0, 0)] * g.ndim
    pad[axis] = (1, 1)
    faces = jnp.pad(faces, pad)
    return jnp.diff(faces, axis=axis)


def simchony(gx: HeightLike, gy: HeightLike) -> Height:
    """Simchony, Chellappa and Shao's direct Poisson solver with Neumann boundary conditions.

    Solves ``∇² z = ∂gx/∂x + ∂gy/∂y`` with the five-point Laplacian, the divergence by centred
    differences, and Neumann conditions ``∂z/∂n = g · n`` by ghost samples half a step outside the
    grid (``z[-1] = z[0] - gx[0]``, ``z[n] = z[n-1] + gx[n-1]``). Eliminating the ghosts leaves the
    Laplacian of the homogeneous Neumann problem, which the type-II discrete cosine transform
    diagonalizes with eigenvalues ``2 cos(π k / W) + 2 cos(π l / H) - 4``, and a right-hand side
    whose boundary fluxes cancel: the divergence of face-averaged gradients with zero flux through
    the boundary faces. The ``k = l = 0`` mode is set to zero.
    """
    return _simchony(as_float_array(gx, "gx"), as_float_array(gy, "gy"))


@jax.jit
def _simchony(gx: jax.Array, gy: jax.Array) -> jax.Array:
    height, width = gx.shape[-2:]
    rhs = _face_divergence(gx, -1) + _face_divergence(gy, -2)
    kx = np.arange(width)
    ky = np.arange(height)
    eigen = (2 * np.cos(np.pi * kx / width) - 2)[None, :] + (2 * np.cos(np.pi * ky / height) - 2)[:, None]
    eigen[0, 0] = 1.0
    coefficients = dctn(rhs, type=2, axes=(-2, -1), norm="ortho") / jnp.asarray(eigen, rhs.dtype)
    coefficients = coefficients.at[..., 0, 0].set(0)
    return idctn(coefficients, type=2, axes=(-2, -1), norm="ortho")


def horn_brooks(
    gx: HeightLike, gy: HeightLike, mask=None, *, tol: float = 1e-6, max_steps: int = 200_000
) -> tuple[Height, jax.Array]:
    """Horn and Brooks' iterative integration: the discrete Euler–Lagrange equation of
    ``∬ (z_x − gx)² + (z_y − gy)²`` relaxed point by point, each height replaced by the mean of its
    neighbours minus the divergence of the data there.

    On the graph of the pixels inside `mask` (all of them by default), each pair of neighbours
    ``a → b`` (a step along the columns or down the rows) carries the datum ``f = (g[a] + g[b]) / 2``
    of its face, and the equation at ``a`` is ``Σ_n z_n − deg(a) z_a = div(a)``, with ``div`` the
    face divergence (out minus in) and ``deg`` the number of neighbours inside: the natural boundary
    condition on the domain's edge. On a rectangle this is the problem `simchony` solves directly.
    The sweeps are Jacobi's, damped by 0.9 (``z ← 0.1 z + 0.9 z_new``): a grid's graph is bipartite,
    so the undamped sweep keeps the alternating mode (eigenvalue −1) oscillating forever.

    Stops when no height moves by more than `tol` times the largest height (or after
    `max_steps`); returns the heights of mean 0 over the domain (NaN outside it) and the sweeps
    taken. Convergence takes of the order of (domain width)² sweeps, as the paper says.
    """
    p, q = as_float_array(gx, "gx"), as_float_array(gy, "gy")
    inside = np.ones(p.shape[-2:], bool) if mask is None else np.asarray(mask, bool)
    return _horn_brooks(jnp.where(inside, p, 0), jnp.where(inside, q, 0), inside, tol, max_steps)


@functools.partial(jax.jit, static_argnames=("max_steps",))
def _horn_brooks(p: jax.Array, q: jax.Array, inside, tol, max_steps: int):
    inside = jnp.asarray(inside)
    # Faces between neighbours both inside, along the columns (x) and down the rows (y).
    face_x = inside[:, :-1] & inside[:, 1:]
    face_y = inside[:-1, :] & inside[1:, :]
    flux_x = jnp.where(face_x, (p[:, :-1] + p[:, 1:]) / 2, 0)
    flux_y = jnp.where(face_y, (q[:-1, :] + q[1:, :]) / 2, 0)
    pad_x, pad_y = ((0, 0), (1, 1)), ((1, 1), (0, 0))
    divergence = jnp.diff(jnp.pad(flux_x, pad_x), axis=1) + jnp.diff(jnp.pad(flux_y, pad_y), axis=0)
    wx, wy = jnp.pad(face_x, pad_x).astype(p.dtype), jnp.pad(face_y, pad_y).astype(p.dtype)
    degree = wx[:, :-1] + wx[:, 1:] + wy[:-1, :] + wy[1:, :]
    safe = jnp.where(degree > 0, degree, 1)

    def sweep(z):
        zx, zy = jnp.pad(z, pad_x), jnp.pad(z, pad_y)
        neighbours = wx[:, :-1] * zx[:, :-2] + wx[:, 1:] * zx[:, 2:] + wy[:-1, :] * zy[:-2, :] + wy[1:, :] * zy[2:, :]
        return jnp.where(degree > 0, 0.1 * z + 0.9 * (neighbours - divergence) / safe, 0)

    def keep_going(state):
        _, change, scale, step = state
        return (change > tol * scale) & (step < max_steps)

    def step_once(state):
        z, _, _, step = state
        new = sweep(z)
        return new, jnp.max(jnp.abs(new - z)), jnp.maximum(jnp.max(jnp.abs(new)), 1e-30), step + 1

    zero = jnp.zeros((), p.dtype)
    z, _, _, steps = jax.lax.while_loop(
        keep_going, step_once, (jnp.zeros_like(p), jnp.asarray(jnp.inf, p.dtype), zero + 1, jnp.asarray(0))
    )
    count = jnp.maximum(jnp.sum(inside), 1)
    mean = jnp.sum(jnp.where(inside, z, 0)) / count
    return jnp.where(inside, z - mean, jnp.nan), steps
