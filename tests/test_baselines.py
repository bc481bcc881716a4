"""The literature baselines against independent truths: exact surfaces and dense solves."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import heightrecon as hr
from heightrecon.baselines import frankot_chellappa, horn_brooks, pixel_gradients, simchony


@pytest.fixture
def x64():
    with jax.enable_x64(True):
        yield


def _band_limited(shape, seed=0):
    """A periodic surface with frequencies below Nyquist and its exact derivatives per pixel."""
    height, width = shape
    rng = np.random.default_rng(seed)
    rows, cols = np.meshgrid(np.arange(height), np.arange(width), indexing="ij")
    z = np.zeros(shape)
    gx = np.zeros(shape)
    gy = np.zeros(shape)
    for _ in range(6):
        kx = rng.integers(-((width - 1) // 2), (width - 1) // 2 + 1)
        ky = rng.integers(-((height - 1) // 2), (height - 1) // 2 + 1)
        a, phase = rng.normal(), rng.uniform(0, 2 * np.pi)
        u, v = 2 * np.pi * kx / width, 2 * np.pi * ky / height
        arg = u * cols + v * rows + phase
        z += a * np.cos(arg)
        gx -= a * u * np.sin(arg)
        gy -= a * v * np.sin(arg)
    return z - z.mean(), gx, gy


@pytest.mark.parametrize("shape", [(16, 16), (15, 22), (9, 7)])
def test_frankot_chellappa_exact_on_band_limited_surface(x64, shape):
    z, gx, gy = _band_limited(shape)
    out = frankot_chellappa(jnp.asarray(gx), jnp.asarray(gy))
    assert out.dtype == jnp.float64
    np.testing.assert_allclose(np.asarray(out), z, atol=1e-12)


def _dense_neumann_poisson(gx, gy):
    """The five-point Laplacian with ghost samples z[-1] = z[0] - g[0], z[n] = z[n-1] + g[n-1]
    and centred-difference divergence, assembled pixel by pixel; solved by dense least squares."""
    height, width = gx.shape
    n = height * width
    lap = np.zeros((n, n))
    rhs = np.zeros(n)

    def index(r, c):
        return r * width + c

    for r in range(height):
        for c in range(width):
            e = index(r, c)
            for dr, dc, g, boundary_sign in ((0, 1, gx, 1), (0, -1, gx, -1), (1, 0, gy, 1), (-1, 0, gy, -1)):
                rr, cc = r + dr, c + dc
                lap[e, e] -= 1
                if 0 <= rr < height and 0 <= cc < width:
                    lap[e, index(rr, cc)] += 1
                else:  # ghost: z_ghost = z[r, c] + boundary_sign * g[r, c]
                    lap[e, e] += 1
                    rhs[e] -= boundary_sign * g[r, c]
            # Centred divergence with the boundary samples' own gradients as ghost neighbours.
            right = gx[r, c + 1] if c + 1 < width else gx[r, c]
            left = gx[r, c - 1] if c > 0 else gx[r, c]
            down = gy[r + 1, c] if r + 1 < height else gy[r, c]
            up = gy[r - 1, c] if r > 0 else gy[r, c]
            rhs[e] += (right - left) / 2 + (down - up) / 2
    z = np.linalg.lstsq(lap, rhs, rcond=None)[0]
    return z.reshape(height, width)


@pytest.mark.parametrize("shape", [(4, 4), (5, 7), (6, 3)])
def test_simchony_matches_dense_neumann_poisson(x64, shape):
    rng = np.random.default_rng(1)
    gx, gy = rng.normal(size=shape), rng.normal(size=shape)
    expected = _dense_neumann_poisson(gx, gy)
    out = np.asarray(simchony(jnp.asarray(gx), jnp.asarray(gy)))
    np.testing.assert_allclose(out - out.mean(), expected - expected.mean(), atol=1e-11)


def test_simchony_exact_on_a_plane(x64):
    rows, cols = np.meshgrid(np.arange(6), np.arange(9), indexing="ij")
    z = 0.3 * cols - 0.7 * rows
    out = np.asarray(simchony(jnp.full(z.shape, 0.3), jnp.full(z.shape, -0.7)))
    np.testing.assert_allclose(out, z - z.mean(), atol=1e-12)


def test_baselines_keep_float32():
    g = jnp.ones((8, 8), jnp.float32)
    assert frankot_chellappa(g, g).dtype == jnp.float32
    assert simchony(g, g).dtype == jnp.float32


@pytest.mark.parametrize(
    "disc",
    [
        hr.Discretization("one-sided", "wrap", 3.0),
        hr.seed_example(),
        hr.Discretization("centred", "wrap", 2.0, y_axis="down"),
    ],
)
def test_pixel_gradients_are_derivatives_per_pixel(x64, disc):
    rng = np.random.default_rng(2)
    h = rng.normal(size=(6, 8)) * 0.1
    gx, gy = pixel_gradients(hr.normals_from_height(jnp.asarray(h), disc), disc)
    if disc.scheme == "one-sided":
        ex, ey = np.roll(h, -1, 1) - h, np.roll(h, -1, 0) - h
    else:
        ex = (np.roll(h, -1, 1) - np.roll(h, 1, 1)) / 2
        ey = (np.roll(h, -1, 0) - np.roll(h, 1, 0)) / 2
    np.testing.assert_allclose(np.asarray(gx), ex, atol=1e-12)
    np.testing.assert_allclose(np.asarray(gy), ey, atol=1e-12)


def _face_lstsq(gx, gy, inside):
    """The dense least-squares heights of the face equations ``z_b − z_a = (g[a] + g[b]) / 2`` over
    neighbours both inside, mean 0 (the functional Horn and Brooks relax)."""
    index = -np.ones(inside.shape, int)
    index[inside] = np.arange(inside.sum())
    rows, data = [], []
    for (da, db), g in (((0, 1), gx), ((1, 0), gy)):
        for i, j in zip(*np.nonzero(inside), strict=True):
            k, m = i + da, j + db
            if k < inside.shape[0] and m < inside.shape[1] and inside[k, m]:
                row = np.zeros(inside.sum())
                row[index[k, m]], row[index[i, j]] = 1.0, -1.0
                rows.append(row)
                data.append((g[i, j] + g[k, m]) / 2)
    z = np.linalg.lstsq(np.array(rows), np.array(data), rcond=None)[0]
    out = np.full(inside.shape, np.nan)
    out[inside] = z - z.mean()
    return out


def test_horn_brooks_relaxes_to_the_direct_solutions(x64):
    """On a rectangle the sweeps end at Simchony's direct DCT solve, and on a disc-shaped domain at
    the dense least squares of the same face equations (float64, 1e-9 of the range)."""
    y, x = np.mgrid[0:16, 0:12] / 4.0
    rng = np.random.default_rng(0)
    gx = np.cos(x) * np.cos(0.8 * y) / 4 + 0.01 * rng.standard_normal(x.shape)
    gy = -0.8 * np.sin(x) * np.sin(0.8 * y) / 4 + 0.01 * rng.standard_normal(x.shape)
    z, steps = horn_brooks(gx, gy, tol=1e-13)
    direct = np.asarray(simchony(gx, gy))
    assert 0 < int(steps) < 200_000
    assert np.max(np.abs(np.asarray(z) - direct)) < 1e-9 * np.ptp(direct)
    inside = (x - 1.5) ** 2 + (y - 2) ** 2 < 3.5
    z, _ = horn_brooks(np.where(inside, gx, np.nan), np.where(inside, gy, np.nan), inside, tol=1e-13)
    dense = _face_lstsq(gx, gy, inside)
    assert np.all(np.isnan(np.asarray(z)[~inside]))
    assert np.nanmax(np.abs(np.asarray(z) - dense)) < 1e-9 * np.nanmax(np.abs(dense))
