"""Perspective cameras: camera-space normals to depth by the log-depth formulation.

A pinhole camera with intrinsics ``(fx, fy, cx, cy)`` in pixels sees pixel ``(u, v)`` (``u`` along
the columns, ``v`` down the rows) along the ray ``(x̄, ȳ, 1)``, ``x̄ = (u − cx)/fx``,
``ȳ = (v − cy)/fy``, in the OpenCV camera frame (x right, y down, z forward). A surface point is
``P = z (x̄, ȳ, 1)``. With ``h = log z`` and ``(p, q) = (∂h/∂u, ∂h/∂v)``, the cross product of
``∂P/∂u`` and ``∂P/∂v``, divided by ``z²/(fx fy)``, gives the normal towards the camera::

    n ∝ (fx p, fy q, −(1 + (u − cx) p + (v − cy) q))

and back, with ``λ = −(n3 + x̄ n1 + ȳ n2) = −n · (x̄, ȳ, 1) > 0`` for a normal that faces the
camera::

    p = n1 / (λ fx),   q = n2 / (λ fy).

So a camera-space normal map is a field of log-depth slopes, integrated by `reconstruct_slopes`
with the same difference scheme and boundary rule that make a map from a depth
(`normals_from_depth`), and the depth is ``exp(h)``: known up to scale, one per free constant.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._arrays import HeightLike, MaskLike, NormalsLike, WeightsLike
from ._discretization import Discretization
from ._forward import channel
from ._gradient import gradient
from ._solution import AbstractMethod, Reconstruction
from ._validate import as_float_array, check_finite, check_normals_shape, is_concrete


class Camera(eqx.Module):
    """A pinhole camera's intrinsics in pixels: focal lengths `fx`, `fy` and principal point
    `cx`, `cy` (the pixel the optical axis meets, column and row), in the OpenCV camera frame."""

    fx: float
    fy: float
    cx: float
    cy: float

    def __check_init__(self):
        for name in ("fx", "fy"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"Camera {name} must be a positive focal length in pixels; got {value!r}.")
        for name in ("cx", "cy"):
            if not np.isfinite(getattr(self, name)):
                raise ValueError(f"Camera {name} must be a finite pixel coordinate; got {getattr(self, name)!r}.")

    def rays(self, shape: tuple[int, ...], dtype) -> tuple[jax.Array, jax.Array]:
        """``(x̄, ȳ)`` of every pixel of an ``(H, W)`` image, each ``(H, W)``."""
        height, width = shape[-2:]
        shape = (height, width)
        u = (jnp.arange(width, dtype=dtype) - self.cx) / self.fx
        v = (jnp.arange(height, dtype=dtype) - self.cy) / self.fy
        return jnp.broadcast_to(u[None, :], shape), jnp.broadcast_to(v[:, None], shape)


def _in_log_depth_units(method, camera: Camera):
    """A reweighted method (`Bilateral`, `Robust`) with its threshold moved from the surface's
    own slope (depth per unit of lateral distance) to log depth per pixel: at depth ``z`` a pixel
    spans ``z / f``, so a slope ``s`` is ``s / f`` of log depth per pixel, ``f = √(fx fy)``. Other
    methods are returned as given."""
    from ._reconstruct import METHODS
    from ._solvers import Reweighted

    if isinstance(method, str) and method in METHODS and issubclass(METHODS[method], Reweighted):
        method = METHODS[method]()
    if isinstance(method, Reweighted):
        return method.rescaled(1 / float(np.sqrt(camera.fx * camera.fy)))
    return method


def _pixel_discretization(scheme: str, boundary: str) -> Discretization:
    """The differences of log depth per pixel, as `reconstruct_slopes` fits them (y down the rows)."""
    return Discretization(scheme, boundary, spacing=1.0, y_axis="down")


def normals_from_depth(
    depth: HeightLike, camera: Camera, scheme: str = "one-sided", boundary: str = "free"
) -> jax.Array:
    """Camera-space unit normals ``(H, W, 3)`` (towards the camera) of a depth map ``(H, W)``
    (``z > 0``) seen by `camera`, with the slopes of ``log z`` taken by `scheme` and `boundary`
    (Eq 3–11 per pixel, the free boundary's missing derivative copying its neighbour)."""
    z = as_float_array(depth, "depth")
    if z.ndim != 2:
        raise ValueError(f"depth must have shape (H, W); got {tuple(z.shape)}.")
    check_finite(z, "depth")
    if is_concrete(z) and np.any(np.asarray(z) <= 0):
        raise ValueError("depth must be positive everywhere (z > 0 in front of the camera).")
    return _normals_of_depth(z, camera, _pixel_discretization(scheme, boundary))


@eqx.filter_jit  # one program per camera, rule and shape: eagerly each slice would be compiled
def _normals_of_depth(z: jax.Array, camera: Camera, disc: Discretization) -> jax.Array:
    p, q = gradient(jnp.log(z), disc, fill=True)
    x_bar, y_bar = camera.rays(z.shape, z.dtype)
    n = jnp.stack([camera.fx * p, camera.fy * q, -(1 + camera.fx * x_bar * p + camera.fy * y_bar * q)], axis=-1)
    return n / jnp.linalg.norm(n, axis=-1, keepdims=True)


def log_depth_slopes(normals: jax.Array, camera: Camera) -> tuple[jax.Array, jax.Array, jax.Array]:
    """``(p, q, facing)``: the log-depth slopes per pixel of camera-space `normals` ``(H, W, 3)``,
    and whether each normal faces the camera (``λ > 0``); slopes where it does not are 0."""
    x_bar, y_bar = camera.rays(normals.shape[-3:-1], normals.dtype)
    n1, n2, n3 = (channel(normals, k) for k in range(3))
    lam = -(n3 + x_bar * n1 + y_bar * n2)
    facing = lam > 0
    safe = jnp.where(facing, lam, 1)
    p = jnp.where(facing, n1 / (safe * camera.fx), 0)
    q = jnp.where(facing, n2 / (safe * camera.fy), 0)
    return p, q, facing


#: `log_depth_slopes` as one program per camera and shape.
_log_depth_slopes = eqx.filter_jit(log_depth_slopes)


class DepthReconstruction(eqx.Module):
    """A depth map from camera-space normals.

    - `depth`: ``exp`` of the integrated log depth, ``(H, W)``; NaN where unknown. Known up to one
      scale per free constant of the scheme and region (four, one per parity class, for centred
      differences on a free or wrap-around boundary): the gauge of `log_depth` (mean log depth 0,
      a geometric mean depth of 1), unless a depth prior fixed it.
    - `log_depth`: the `Reconstruction` of ``log z`` (solver status, residuals, gauge).
    - `facing_away`: how many pixels had normals that face away from the camera (left out by the
      mask, not integrated).
    """

    depth: jax.Array
    log_depth: Reconstruction
    facing_away: int = eqx.field(static=True)


def reconstruct_depth(
    normals: NormalsLike,
    camera: Camera,
    scheme: str = "one-sided",
    boundary: str = "free",
    method: str | AbstractMethod = "auto",
    *,
    mask: MaskLike | None = None,
    weights: WeightsLike | None = None,
    prior_depth: HeightLike | None = None,
    prior_weight: HeightLike | float | None = None,
) -> DepthReconstruction:
    """Depth from camera-space unit normals ``(H, W, 3)`` (OpenCV frame, towards the camera) seen
    by a perspective `camera`: the log-depth slopes (module docstring) integrated by
    `reconstruct_slopes` with `scheme`, `boundary`, `method`, `mask` and `weights`.

    Pixels whose normal faces away from the camera are left out by the mask and counted in
    `DepthReconstruction.facing_away`. The threshold of a reweighted method (`Bilateral`'s `k`,
    `Robust`'s `scale`) is read in the surface's own slope units (depth per unit of lateral
    distance) and converted to log depth per pixel with the focal length. With `prior_depth` (``(H, W)``, positive where
    `prior_weight` is) the prior acts on ``log z`` and fixes the scale.
    """
    from ._reconstruct import reconstruct_slopes

    if not isinstance(camera, Camera):
        raise ValueError(f"camera must be a heightrecon.Camera(fx, fy, cx, cy); got {type(camera).__name__}.")
    n = as_float_array(normals, "normals")
    check_normals_shape(n)
    if n.ndim != 3:
        raise ValueError(f"normals must have shape (H, W, 3) for one camera; got {tuple(n.shape)}.")
    check_finite(n, "normals")
    p, q, facing = _log_depth_slopes(n, camera)
    shape = tuple(n.shape[:2])
    inside = np.ones(shape, bool) if mask is None else np.asarray(mask, bool)
    if inside.shape != shape:
        raise ValueError(f"mask must have shape {shape} like the map; got {inside.shape}.")
    facing_np = np.asarray(facing) if is_concrete(facing) else np.ones(shape, bool)
    away = int(np.count_nonzero(inside & ~facing_np))
    if not np.any(inside & facing_np):
        raise ValueError(
            "no normal faces the camera (n · ray < 0): give camera-space normals towards the camera "
            "(OpenCV frame: x right, y down, z forward, so a surface facing the camera has n_z < 0)."
        )
    used = inside & facing_np
    prior = None
    if prior_depth is not None:
        z = as_float_array(prior_depth, "prior_depth")
        weight = 1.0 if prior_weight is None else prior_weight
        reached = np.broadcast_to(np.asarray(weight) > 0, shape) if is_concrete(weight) else np.ones(shape, bool)
        if is_concrete(z) and np.any(~(np.asarray(z)[reached] > 0)):
            raise ValueError("prior_depth must be positive where its weight is (its logarithm is the prior).")
        prior = (jnp.log(jnp.where(z > 0, z, 1.0)), weight)
    result = reconstruct_slopes(
        p,
        q,
        scheme,
        boundary,
        _in_log_depth_units(method, camera),
        spacing=1.0,
        y_axis="down",
        mask=None if used.all() else used,
        weights=weights,
        prior=prior,
    )
    return DepthReconstruction(jnp.exp(result.height), result, away)
