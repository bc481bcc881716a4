"""Depth priors (screened Poisson): ``‖D h − g‖² + ‖√w (h − d)‖²`` against the dense least squares
of the stencil matrix stacked on ``diag(√w)``, on every rule, with uniform, per-pixel and sparse
weights and a mask; the absolute depth a sparse prior fixes; gradients; bad input (float64)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import heightrecon as hr
from heightrecon._gradient import valid_mask

pytestmark = pytest.mark.usefixtures("x64")

SHAPE = (9, 11)
RULES = [
    ("one-sided", "wrap"),
    ("one-sided", "free"),
    ("one-sided", "extrapolate"),
    ("centred", "wrap"),
    ("centred", "extrapolate"),
    ("centred", "duplicate"),
    ("centred", "free"),
]


def noisy_problem(disc, seed=0):
    rng = np.random.default_rng(seed)
    truth = rng.normal(size=SHAPE)
    p, q = (np.asarray(a) + rng.normal(scale=0.1, size=SHAPE) for a in hr.height_gradient(truth, disc))
    depth = truth + rng.normal(scale=0.2, size=SHAPE)
    return p, q, depth, rng


def dense_solution(disc, p, q, depth, weight, mask=None):
    """lstsq of ``[D; diag(√w)] h = [g; √w d]`` over the unknown pixels: the rows of ``D`` that count
    (all their samples inside `mask`), the prior rows of the pixels inside."""
    matrix = np.asarray(hr.gradient_matrix(disc, SHAPE))
    inside = np.ones(SHAPE, bool) if mask is None else mask
    valid_x, valid_y = valid_mask(disc, SHAPE, mask)
    rows = np.concatenate([valid_x.ravel(), valid_y.ravel()])
    columns = inside.ravel()
    w = np.broadcast_to(weight, SHAPE).ravel()[columns]
    a = np.vstack([matrix[rows][:, columns], np.diag(np.sqrt(w))])
    b = np.concatenate([np.concatenate([p.ravel(), q.ravel()])[rows], np.sqrt(w) * depth.ravel()[columns]])
    solution = np.full(SHAPE, np.nan)
    solution[inside] = np.linalg.lstsq(a, b, rcond=None)[0]
    return solution


@pytest.mark.parametrize(("scheme", "boundary"), RULES)
@pytest.mark.parametrize(
    ("weights", "method"), [("uniform", "auto"), ("uniform", "cg"), ("per-pixel", "auto"), ("sparse", "auto")]
)
def test_prior_solution_is_the_dense_least_squares(scheme, boundary, weights, method):
    disc = hr.Discretization(scheme, boundary, 3.0)
    p, q, depth, rng = noisy_problem(disc)
    weight = {
        "uniform": 0.3,
        "per-pixel": rng.uniform(0.1, 1.0, size=SHAPE),
        "sparse": np.where(rng.uniform(size=SHAPE) < 0.1, 2.0, 0.0),
    }[weights]
    if weights == "sparse":
        depth = np.where(weight > 0, depth, np.nan)  # the depth is read only where it weighs
    result = hr.reconstruct(hr.normals_from_slopes(p, q, disc), disc, method, prior=(depth, weight))
    reference = dense_solution(disc, p, q, np.nan_to_num(depth), weight)
    np.testing.assert_allclose(np.asarray(result.height), reference, atol=1e-9)
    expected = {
        "uniform": "fft" if boundary == "wrap" else "dct" if (scheme, boundary) == ("one-sided", "free") else "cg"
    }
    assert result.method == (expected.get(weights, "cg") if method == "auto" else "cg")
    assert "depth prior" in result.gauge


@pytest.mark.parametrize(
    ("scheme", "boundary", "method"),
    [
        ("one-sided", "free", "dct"),
        ("one-sided", "wrap", "fft"),
        ("centred", "wrap", "fft"),
        ("centred", "free", "cg"),
    ],
)
@pytest.mark.parametrize("weight", [1e-30, 1e-6, 1e12])
def test_a_weak_or_strong_prior_gives_the_height_in_float32(scheme, boundary, method, weight):
    """Slopes and depth of one height: the optimum is that height at every prior weight. In
    float32 a weak prior once moved the transforms' heights by a tenth of their range (1e-6) or
    by 1e22 (1e-30, DCT), and left CG's offset unrecovered; a strong one stopped CG (1e12)."""
    disc = hr.Discretization(scheme, boundary, 3.0)
    y, x = np.mgrid[: SHAPE[0], : SHAPE[1]]
    truth = 3.0 + 0.4 * np.sin(2 * np.pi * x / SHAPE[1]) * np.cos(2 * np.pi * y / SHAPE[0])
    with jax.enable_x64(False):
        normals = np.asarray(hr.normals_from_height(truth.astype(np.float32), disc))
        result = hr.reconstruct(normals, disc, method, prior=(truth, weight))
        assert result.height.dtype == np.float32 and result.method == method
        np.testing.assert_allclose(np.asarray(result.height), truth, rtol=0, atol=2e-4)


def test_a_masked_map_with_a_prior_is_the_dense_least_squares_inside():
    disc = hr.Discretization("centred", "extrapolate", 2.0)
    p, q, depth, rng = noisy_problem(disc, seed=1)
    y, x = np.mgrid[0 : SHAPE[0], 0 : SHAPE[1]]
    mask = (x - 5) ** 2 + (y - 4) ** 2 < 14
    weight = rng.uniform(0.2, 1.0, size=SHAPE)
    result = hr.reconstruct(hr.normals_from_slopes(p, q, disc), disc, mask=mask, prior=(depth, weight))
    reference = dense_solution(disc, p, q, depth, weight, mask)
    np.testing.assert_allclose(np.asarray(result.height), reference, atol=1e-9)
    assert np.all(np.isnan(np.asarray(result.height)[~mask]))


def test_slopes_in_take_a_prior():
    """`reconstruct_slopes` fits one-sided differences over `spacing` (σ = 1 / spacing)."""
    disc = hr.Discretization("one-sided", "free", 2.0)
    p, q, depth, _ = noisy_problem(disc, seed=3)
    result = hr.reconstruct_slopes(p, q, "one-sided", "free", spacing=0.5, prior=(depth, 0.4))
    np.testing.assert_allclose(np.asarray(result.height), dense_solution(disc, p, q, depth, 0.4), atol=1e-9)


def test_a_sparse_prior_fixes_the_absolute_depth_of_an_8_bit_map():
    """1 % of the pixels carry the depth with noise σ: the heights, with no constant removed, are
    within σ of the truth (least squares alone has mean 0, not the truth's offset)."""
    y, x = np.mgrid[0:64, 0:64] / 10.0
    truth = 3.0 + np.sin(x) * np.cos(0.7 * y)
    disc = hr.Discretization("centred", "wrap", 4.0)
    codes = np.asarray(hr.encode(hr.normals_from_height(truth, disc)))
    rng = np.random.default_rng(5)
    sigma = 0.01 * np.ptp(truth)
    chosen = rng.uniform(size=truth.shape) < 0.01
    depth = np.where(chosen, truth + rng.normal(scale=sigma, size=truth.shape), np.nan)
    result = hr.reconstruct(codes, disc, prior=(depth, np.where(chosen, 1.0, 0.0)))
    error = np.sqrt(np.mean((np.asarray(result.height) - truth) ** 2))
    assert error <= sigma, (error, sigma)
    assert abs(float(np.mean(hr.reconstruct(codes, disc).height))) < 1e-6  # without it: mean 0


@pytest.mark.parametrize("method", ["fft", "cg"])
def test_gradient_with_respect_to_the_prior_depth(method):
    disc = hr.Discretization("one-sided", "wrap", 2.0)
    p, q, depth, rng = noisy_problem(disc, seed=2)
    probe = jnp.asarray(rng.normal(size=SHAPE))

    def loss(d):
        return jnp.sum(
            probe * hr.reconstruct_slopes(p, q, "one-sided", "wrap", method, spacing=0.5, prior=(d, 0.5)).height
        )

    gradient = np.asarray(jax.grad(loss)(jnp.asarray(depth)))
    direction = rng.normal(size=SHAPE)
    step = 1e-6
    numeric = (loss(jnp.asarray(depth + step * direction)) - loss(jnp.asarray(depth - step * direction))) / (2 * step)
    assert float(np.sum(gradient * direction)) == pytest.approx(float(numeric), rel=1e-6)


@pytest.mark.parametrize(
    ("prior", "kwargs", "message"),
    [
        ((np.zeros((3, 3)), 1.0), {}, "depth must have shape"),
        ((np.zeros(SHAPE), -1.0), {}, "positive number"),
        ((np.zeros(SHAPE), np.zeros(SHAPE)), {}, "0 everywhere"),
        ((np.zeros(SHAPE), -np.ones(SHAPE)), {}, ">= 0"),
        ((np.full(SHAPE, np.nan), np.ones(SHAPE)), {}, "not finite where its weight is positive"),
        ((np.zeros(SHAPE), np.ones((2, 2))), {}, "weight must be one number or of shape"),
        ((np.zeros(SHAPE),), {}, "pair"),
        ((np.zeros(SHAPE), 1.0), {"boundary_heights": 0}, "pass one of them"),
        ((np.zeros(SHAPE), 1.0), {"free_constants": [0.0]}, "drop free_constants"),
        ((np.zeros(SHAPE), np.ones(SHAPE)), {"method": "fft"}, "one number for every pixel"),
        ((np.zeros(SHAPE), 1.0), {"method": "telescoping"}, "takes no depth prior"),
    ],
)
def test_bad_priors_are_refused(prior, kwargs, message):
    p = q = np.zeros(SHAPE)
    boundary = "wrap" if kwargs.get("method") == "fft" else "free"
    scheme = "one-sided"
    with pytest.raises(ValueError, match=message):
        hr.reconstruct_slopes(p, q, scheme, boundary, kwargs.pop("method", "auto"), prior=prior, **kwargs)


def test_a_prior_needs_a_difference_scheme():
    normals = np.asarray(hr.normals_from_height(np.zeros(SHAPE), hr.Discretization("sobel", "wrap")))
    with pytest.raises(ValueError, match="one-sided and centred"):
        hr.reconstruct(normals, hr.Discretization("sobel", "wrap"), prior=(np.zeros(SHAPE), 1.0))
