"""Two standard integrators from the literature, written from their published formulas.

They integrate a gradient field without knowing how the normal map was made, so on a map made with
another discretization they show what a mismatch costs. Both take the derivatives of the height
per pixel along the columns (``gx = ∂h/∂column``) and the rows (``gy = ∂h/∂row``), shape
``(..., H, W)``; `pixel_gradients` computes them from a normal map and its `Discretization`. Both
return the height of zero mean (their free constant).

- `frankot_chellappa`: R. T. Frankot and R. Chellappa, "A method for enforcing integrability in
  shape from shading algorithms", IEEE TPAMI 10(4):439–451, 1988.
- `simchony`: T. Simchony, R. Chellappa and M. Shao, "Direct analytical methods for solving Poisson
  equations in computer vision problems", IEEE TPAMI 12(5):435–446, 1990.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.fft import dctn, idctn

from ._arrays import Height, HeightLike, NormalsLike, Slope
from ._discretization import Discretization
from ._reconstruct import slopes_from_normals
from ._validate import as_float_array

__all__ = ["frankot_chellappa", "pixel_gradients", "simchony"]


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
