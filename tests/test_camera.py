"""Perspective cameras: a depth's camera-space normal map (the log-depth forward model) inverted
exactly up to scale, analytic sphere normals ray-traced here and a vase's from its formula, normals
facing away left out, the scale fixed by a depth prior, gradients and bad input (float64; float32
round trips)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.ndimage

import heightrecon as hr

SHAPE = (40, 56)
CAMERA = hr.Camera(60.0, 62.0, 27.5, 20.0)


def wavy_depth(dtype=np.float64):
    y, x = np.mgrid[0 : SHAPE[0], 0 : SHAPE[1]]
    return (5.0 + 0.5 * np.sin(x / 9.0) * np.cos(y / 7.0) + 0.02 * x).astype(dtype)


def relative_error_after_scale(depth, truth, where=None):
    where = np.ones(truth.shape, bool) if where is None else where
    depth, truth = np.asarray(depth, np.float64)[where], np.asarray(truth, np.float64)[where]
    scale = np.exp(np.mean(np.log(truth) - np.log(depth)))
    return float(np.max(np.abs(depth * scale - truth) / truth))


@pytest.mark.usefixtures("x64")
@pytest.mark.parametrize(
    ("scheme", "boundary"), [("one-sided", "free"), ("centred", "extrapolate"), ("centred", "free")]
)
def test_a_depths_normal_map_is_inverted_exactly_up_to_scale(scheme, boundary):
    truth = wavy_depth()
    normals = hr.normals_from_depth(truth, CAMERA, scheme, boundary)
    assert np.all(np.asarray(normals)[..., 2] < 0)  # towards the camera in the OpenCV frame
    result = hr.reconstruct_depth(normals, CAMERA, scheme, boundary)
    # One scale per free constant of the scheme: with centred differences on a free boundary, the
    # four parity classes each keep their own (removed here in log depth, as rmse does).
    disc = hr.Discretization(scheme, boundary, spacing=1.0, y_axis="down")
    error = hr.error_modulo_null_space(jnp.log(result.depth), np.log(truth), disc)
    assert float(jnp.max(jnp.abs(error))) < 1e-10  # 1e-15 to 3e-14 measured
    assert result.facing_away == 0


def sphere_normals(size: int, camera: hr.Camera, cone_degrees: float = 60.0):
    """Ray-traced normals and depths of a sphere of radius 3 at distance 8, on the pixels whose
    normal is within `cone_degrees` of the view direction."""
    u, v = np.meshgrid(np.arange(size), np.arange(size))
    ray = np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, np.ones((size, size))], -1)
    ray /= np.linalg.norm(ray, axis=-1, keepdims=True)
    centre, radius = np.array([0.0, 0.0, 8.0]), 3.0
    b = ray @ centre
    reach = b**2 - (centre @ centre - radius**2)
    distance = b - np.sqrt(np.maximum(reach, 0))
    points = ray * distance[..., None]
    normals = (points - centre) / radius
    seen = (reach > 0) & (np.sum(normals * -ray, axis=-1) > np.cos(np.radians(cone_degrees)))
    return np.where(seen[..., None], normals, [0.0, 0.0, -1.0]), points[..., 2], seen


@pytest.mark.usefixtures("x64")
def test_analytic_sphere_normals_give_its_depth():
    camera = hr.Camera(50.0, 50.0, 63.5, 63.5)
    normals, depth, seen = sphere_normals(128, camera)
    result = hr.reconstruct_depth(normals, camera, "centred", "free", mask=seen)
    assert relative_error_after_scale(result.depth, depth, seen) < 1e-3
    assert np.all(np.isnan(np.asarray(result.depth)[~seen]))


@pytest.mark.usefixtures("x64")
def test_normals_facing_away_are_left_out_and_counted():
    truth = wavy_depth()
    normals = np.array(hr.normals_from_depth(truth, CAMERA))
    away = np.zeros(SHAPE, bool)
    away[5:8, 10:14] = True
    normals[away] *= -1
    result = hr.reconstruct_depth(normals, CAMERA)
    assert result.facing_away == int(away.sum())
    depth = np.asarray(result.depth)
    assert np.all(np.isnan(depth[away])) and np.all(np.isfinite(depth[~away]))


@pytest.mark.usefixtures("x64")
def test_a_sparse_depth_prior_fixes_the_scale():
    truth = wavy_depth()
    normals = hr.normals_from_depth(truth, CAMERA, "centred", "extrapolate")
    known = np.zeros(SHAPE, bool)
    known[::9, ::11] = True
    result = hr.reconstruct_depth(
        normals, CAMERA, "centred", "extrapolate", prior_depth=np.where(known, truth, np.nan), prior_weight=known * 1.0
    )
    np.testing.assert_allclose(np.asarray(result.depth), truth, rtol=1e-8)  # no scale fitted


def test_float32_round_trip():
    truth = wavy_depth(np.float32)
    result = hr.reconstruct_depth(hr.normals_from_depth(truth, CAMERA), CAMERA)
    assert result.depth.dtype == np.float32
    assert relative_error_after_scale(result.depth, truth) < 1e-4


@pytest.mark.usefixtures("x64")
def test_gradient_with_respect_to_the_normals():
    truth = wavy_depth()
    normals = jnp.asarray(hr.normals_from_depth(truth, CAMERA))
    rng = np.random.default_rng(0)
    probe, direction = jnp.asarray(rng.normal(size=SHAPE)), jnp.asarray(rng.normal(size=normals.shape))

    def loss(n):
        return jnp.sum(probe * hr.reconstruct_depth(n, CAMERA).depth)

    step = 1e-6
    numeric = (loss(normals + step * direction) - loss(normals - step * direction)) / (2 * step)
    assert float(jnp.sum(jax.grad(loss)(normals) * direction)) == pytest.approx(float(numeric), rel=1e-5)


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: hr.Camera(0.0, 1.0, 0.0, 0.0), "fx must be a positive focal length"),
        (lambda: hr.Camera(1.0, -2.0, 0.0, 0.0), "fy must be a positive focal length"),
        (lambda: hr.Camera(1.0, 1.0, float("nan"), 0.0), "cx must be a finite"),
        (lambda: hr.normals_from_depth(-wavy_depth(), CAMERA), "depth must be positive"),
        (
            lambda: hr.reconstruct_depth(-np.asarray(hr.normals_from_depth(wavy_depth(), CAMERA)), CAMERA),
            "no normal faces the camera",
        ),
        (
            lambda: hr.reconstruct_depth(
                hr.normals_from_depth(wavy_depth(), CAMERA), CAMERA, mask=np.ones((2, 2), bool)
            ),
            "mask must have shape",
        ),
        (lambda: hr.reconstruct_depth(hr.normals_from_depth(wavy_depth(), CAMERA), "camera"), "heightrecon.Camera"),
        (
            lambda: hr.reconstruct_depth(
                hr.normals_from_depth(wavy_depth(), CAMERA), CAMERA, prior_depth=-wavy_depth()
            ),
            "prior_depth must be positive",
        ),
    ],
)
def test_bad_input_is_refused(call, message):
    with pytest.raises(ValueError, match=message):
        call()


@pytest.mark.usefixtures("x64")
def test_the_forward_model_is_the_cross_product_of_the_surface_tangents():
    """`normals_from_depth` against the normal of the surface ``P(u, v) = z (x̄, ȳ, 1)`` computed
    here as ``−∂P/∂u × ∂P/∂v`` with exact derivatives (`jax.jacfwd` of an analytic depth). Centred
    differences of log depth are second order: seen at twice the resolution (the same scene, a
    camera of twice the focal length and twice the pixels), the error falls about 4×."""

    def error(k: int) -> float:
        camera = hr.Camera(CAMERA.fx * k, CAMERA.fy * k, CAMERA.cx * k, CAMERA.cy * k)

        def depth(u, v):
            return 5.0 + 0.5 * jnp.sin(u / (9.0 * k)) * jnp.cos(v / (7.0 * k)) + 0.02 * u / k

        def point(uv):
            u, v = uv
            return depth(u, v) * jnp.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, 1.0])

        shape = (SHAPE[0] * k, SHAPE[1] * k)
        v, u = np.mgrid[0 : shape[0], 0 : shape[1]].astype(np.float64)
        tangents = jax.vmap(jax.jacfwd(point))(jnp.stack([u.ravel(), v.ravel()], -1))  # (n, 3, 2)
        normal = -jnp.cross(tangents[:, :, 0], tangents[:, :, 1])
        normal = np.asarray(normal / jnp.linalg.norm(normal, axis=-1, keepdims=True)).reshape(*shape, 3)
        assert np.all(normal[..., 2] < 0)  # towards the camera
        made = np.asarray(hr.normals_from_depth(np.asarray(depth(u, v)), camera, "centred", "extrapolate"))
        inner = (slice(1, -1), slice(1, -1))  # the boundary rows take one-sided differences
        return float(np.max(np.abs(made[inner] - normal[inner])))

    coarse, fine = error(1), error(2)
    assert coarse < 5e-3 and fine < coarse / 3, (coarse, fine)


def vase_normals(size: int, camera: hr.Camera, cone_degrees: float = 60.0):
    """The vase of `heightrecon.surfaces.vase` as a depth in front of `camera` (`surfaces.seen_by`,
    distance 3) with its normals from the exact derivatives of its formula, on the pixels where it
    stands and whose normal is within `cone_degrees` of the view direction."""
    y, x = np.mgrid[0:size, 0:size] / (size - 1.0)
    yy = 1.6 * y - 0.8
    profile = 0.15 * (1 + np.cos(2 * np.pi * yy)) + 0.1 * np.sin(np.pi * (yy + 0.8) / 1.6) + 0.05
    d_profile = -0.48 * np.pi * np.sin(2 * np.pi * yy) + 0.1 * np.pi * np.cos(np.pi * (yy + 0.8) / 1.6)
    stands = profile**2 - (x - 0.5) ** 2 > 0
    h = np.sqrt(np.where(stands, profile**2 - (x - 0.5) ** 2, 1.0))
    # In pixel units (one unit of x is size - 1 pixels), slopes per pixel.
    gx, gy = np.where(stands, -(x - 0.5) / h, 0.0), np.where(stands, profile * d_profile / h, 0.0)
    scene = hr.surfaces.Scene(np.where(stands, h, 0.0) * (size - 1), gx, gy, None, 0.0, ())  # pyright: ignore[reportArgumentType]
    depth, normals = hr.surfaces.seen_by(scene, camera)
    u, v = np.meshgrid(np.arange(size), np.arange(size))
    ray = np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, np.ones((size, size))], -1)
    ray /= np.linalg.norm(ray, axis=-1, keepdims=True)
    seen = stands & (np.sum(normals * -ray, axis=-1) > np.cos(np.radians(cone_degrees)))
    return np.where(seen[..., None], normals, [0.0, 0.0, -1.0]), depth, seen


def test_analytic_vase_normals_give_its_depth():
    """A vase's exact camera-space normals within 60° of the view, read as samples at the pixels:
    relative depth error at most 1e-3 after the scale fit, one scale per connected region (the
    60° cone cuts the vase into three, each known up to its own scale). Float32, 128²: 9e-5
    measured; at 512², 7e-6."""
    camera = hr.Camera(128.0, 128.0, 63.5, 63.5)
    normals, depth, seen = vase_normals(128, camera)
    result = hr.reconstruct_depth(normals, camera, "pixel-centred", mask=seen)
    regions, count = scipy.ndimage.label(seen)
    assert count == 3
    for region in range(1, count + 1):
        assert relative_error_after_scale(result.depth, depth, regions == region) < 1e-3
