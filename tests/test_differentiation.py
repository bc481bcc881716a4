"""Differentiating through `reconstruct`: `jax.grad` and `jax.jvp` against central finite
differences for every method (telescoping, fft, dct, cg), gradients with respect to the CG
weights, and `jax.jit` / `jax.vmap` against plain calls and Python loops."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import heightrecon as hr

pytestmark = pytest.mark.usefixtures("x64")

SHAPE = (5, 6)
#: Step of the central differences: large enough that the CG solves (rtol 1e-12) add little noise
#: to the difference quotients (about 1e-12 / EPS); the fourth-order stencil keeps the truncation
#: error (O(EPS⁴)) far below that.
EPS = 1e-4
#: CG's implicit gradient is as accurate as its solve: tight tolerance.
CG_TIGHT = hr.CG(rtol=1e-12)


forward = jax.jit(hr.normals_from_height, static_argnums=1)


def noisy_normals(disc, shape, seed, batch=()):
    """Normal maps of random heights plus noise (non-integrable slopes), z kept well above 0 so
    that small perturbations cannot make it vanish."""
    rng = np.random.default_rng(seed)
    h = jnp.asarray(rng.normal(size=batch + shape))
    n = np.asarray(forward(h, disc))
    n = n + 0.02 * rng.normal(size=n.shape)
    n[..., 2] = np.abs(n[..., 2]) + 0.2
    return jnp.asarray(n)


#: (id, method, disc, reconstruct keywords): every method, a few rules, the CG options.
CASES = (
    ("telescoping-centred-wrap", hr.Telescoping(), hr.Discretization("centred", "wrap", 1.5, y_axis="up"), {}),
    ("telescoping-one-sided-free", hr.Telescoping(), hr.Discretization("one-sided", "free", (1.5, 0.7)), {}),
    ("fft-one-sided", hr.FFT(), hr.Discretization("one-sided", "wrap", (1.5, 0.7)), {}),
    (
        "fft-centred-lambda",
        hr.FFT(regularization=0.3),
        hr.Discretization("centred", "wrap", 2.0, left_handed=True, y_axis="up"),
        {},
    ),
    ("dct", hr.DCT(), hr.Discretization("one-sided", "free", (1.5, 0.7), y_axis="up"), {}),
    (
        "cg-centred-duplicate-weights",
        CG_TIGHT,
        hr.Discretization("centred", "duplicate", 1.5),
        {"weights": np.random.default_rng(5).uniform(0.5, 2, SHAPE)},
    ),
    (
        "cg-one-sided-extrapolate-mask-lambda",
        hr.CG(rtol=1e-12, regularization=0.3, outside=0.0),
        hr.Discretization("one-sided", "extrapolate", (1.5, 0.7), y_axis="up"),
        {"mask": np.random.default_rng(6).random(SHAPE) < 0.8},
    ),
)
IDS = [case[0] for case in CASES]
# Each CG case compiles anew for every transformation; the cheaper transforms cover every case.
CG_WEIGHTED, CG_MASKED = CASES[-2], CASES[-1]
NOT_CG = [case for case in CASES if not case[0].startswith("cg")]


def _some(cases, *extra):
    chosen = list(cases) + list(extra)
    return pytest.mark.parametrize("case", chosen, ids=[case[0] for case in chosen])


def _height_fn(method, disc, kwargs):
    return lambda n: hr.reconstruct(n, disc, method, **kwargs).height


def central_difference(f, x, v, eps=EPS):
    """``d/dt f(x + t v)`` at 0 by the fourth-order central difference
    ``(8 (f(x+ε) - f(x-ε)) - (f(x+2ε) - f(x-2ε))) / (12 ε)``."""
    near = f(x + eps * v) - f(x - eps * v)
    far = f(x + 2 * eps * v) - f(x - 2 * eps * v)
    return (8 * near - far) / (12 * eps)


def _directions(shape, count, seed):
    rng = np.random.default_rng(seed)
    return [jnp.asarray(rng.normal(size=shape)) for _ in range(count)]


def _relative_error(a, b):
    return float(jnp.max(jnp.abs(a - b)) / jnp.maximum(jnp.max(jnp.abs(b)), 1e-12))


@pytest.mark.parametrize("case", CASES, ids=IDS)
def test_grad_against_finite_differences(case):
    _, method, disc, kwargs = case
    normals = noisy_normals(disc, SHAPE, seed=1)
    fixed = jnp.asarray(np.random.default_rng(2).normal(size=SHAPE))
    height = _height_fn(method, disc, kwargs)

    def objective(n):
        return jnp.sum(jnp.sin(height(n)) * fixed)

    grad = jax.grad(objective)(normals)
    assert grad.shape == normals.shape and grad.dtype == jnp.float64
    assert bool(jnp.all(jnp.isfinite(grad)))
    for v in _directions(normals.shape, 3, seed=3):
        fd = central_difference(objective, normals, v)
        ad = jnp.vdot(grad, v)
        assert abs(float(fd - ad)) <= 1e-6 * abs(float(ad)) + 1e-10, (float(fd), float(ad))


@_some(NOT_CG, CG_MASKED)
def test_jvp_against_finite_differences(case):
    _, method, disc, kwargs = case
    normals = noisy_normals(disc, SHAPE, seed=4)
    height = _height_fn(method, disc, kwargs)
    for v in _directions(normals.shape, 2, seed=5):
        primal, tangent = jax.jvp(height, (normals,), (v,))
        np.testing.assert_allclose(np.asarray(primal), np.asarray(height(normals)), rtol=0, atol=1e-9)
        fd = central_difference(height, normals, v)
        assert _relative_error(tangent, fd) < 1e-6


@pytest.mark.parametrize(
    "disc, method, kwargs",
    (
        (hr.Discretization("centred", "duplicate", 1.5), CG_TIGHT, {}),
        # Wrap-around: the one-pass operator, its weights shifted inside the traced function.
        (
            hr.Discretization("centred", "wrap", (1.5, 0.7), y_axis="up"),
            hr.CG(rtol=1e-12, regularization=0.3, outside=0.0),
            {"mask": np.random.default_rng(6).random(SHAPE) < 0.8},
        ),
    ),
    ids=("duplicate", "wrap-mask-lambda"),
)
def test_cg_grad_with_respect_to_weights(disc, method, kwargs):
    normals = noisy_normals(disc, SHAPE, seed=1)
    weights = jnp.asarray(np.random.default_rng(5).uniform(0.5, 2, SHAPE))
    fixed = jnp.asarray(np.random.default_rng(2).normal(size=SHAPE))

    def objective(w):
        return jnp.sum(jnp.sin(hr.reconstruct(normals, disc, method, weights=w, **kwargs).height) * fixed)

    grad = jax.grad(objective)(weights)
    assert bool(jnp.all(jnp.isfinite(grad))) and float(jnp.max(jnp.abs(grad))) > 0
    for v in _directions(SHAPE, 3, seed=8):
        fd = central_difference(objective, weights, v)
        ad = jnp.vdot(grad, v)
        assert abs(float(fd - ad)) <= 1e-6 * abs(float(ad)) + 1e-10, (float(fd), float(ad))


def test_masked_cg_outside_value():
    """`CG(outside=0.0)` puts 0 outside the mask (the default is NaN)."""
    _, method, disc, kwargs = CASES[-1]
    mask = kwargs["mask"]
    height = np.asarray(hr.reconstruct(noisy_normals(disc, SHAPE, seed=1), disc, method, mask=mask).height)
    assert np.all(height[~mask] == 0) and np.all(np.isfinite(height))


@_some(NOT_CG, CG_WEIGHTED)
def test_jit_matches_eager(case):
    """`reconstruct` inside `jax.jit`, the discretization (and mask) closed over."""
    _, method, disc, kwargs = case
    normals = noisy_normals(disc, SHAPE, seed=9)
    height = _height_fn(method, disc, kwargs)
    compiled = jax.jit(height)
    np.testing.assert_allclose(np.asarray(compiled(normals)), np.asarray(height(normals)), rtol=0, atol=1e-10)
    # A second call with new values reuses the compiled function and stays right.
    other = noisy_normals(disc, SHAPE, seed=10)
    np.testing.assert_allclose(np.asarray(compiled(other)), np.asarray(height(other)), rtol=0, atol=1e-10)


@_some(NOT_CG, CG_MASKED)
def test_vmap_matches_python_loop(case):
    _, method, disc, kwargs = case
    batch = noisy_normals(disc, SHAPE, seed=11, batch=(3,))
    height = _height_fn(method, disc, kwargs)
    mapped = jax.vmap(height)(batch)
    looped = jnp.stack([height(n) for n in batch])
    assert mapped.shape == (3, *SHAPE)
    np.testing.assert_allclose(np.asarray(mapped), np.asarray(looped), rtol=0, atol=1e-9)


def test_vmap_over_cg_weights():
    disc = hr.Discretization("centred", "duplicate", 1.5)
    normals = noisy_normals(disc, SHAPE, seed=1)
    weights = jnp.asarray(np.random.default_rng(12).uniform(0.5, 2, (3, *SHAPE)))

    def height(w):
        return hr.reconstruct(normals, disc, CG_TIGHT, weights=w).height

    mapped = jax.vmap(height)(weights)
    looped = jnp.stack([height(w) for w in weights])
    np.testing.assert_allclose(np.asarray(mapped), np.asarray(looped), rtol=0, atol=1e-9)
