"""Heights given on the boundary (a Dirichlet boundary, issue 22 item 3), in float64.

The reference is the dense least-squares problem assembled from the ghost-cell stencil of
`conftest` (no heightrecon code): the ring's columns of the gradient matrix move to the right-hand
side and `numpy.linalg.lstsq` solves for the inner heights (its minimum-norm solution is the gauge
of a parity class no boundary pixel joins: mean 0).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import ghost_gradient, ghost_matrix

import heightrecon as hr

pytestmark = pytest.mark.usefixtures("x64")


def _ring(shape) -> np.ndarray:
    ring = np.ones(shape, bool)
    ring[1:-1, 1:-1] = False
    return ring


def _dense_solution(scheme, boundary, scale, y_axis, p, q, given, weights=None) -> np.ndarray:
    """``argmin ‖W^½ (D h − g)‖`` over the inner heights, the ring fixed to `given`, by lstsq."""
    shape = p.shape
    matrix = ghost_matrix(scheme, boundary, scale, y_axis, shape)
    ring = _ring(shape).ravel()
    rhs = np.concatenate([p.ravel(), q.ravel()]) - matrix[:, ring] @ given.ravel()[ring]
    inner = matrix[:, ~ring]
    if weights is not None:
        root = np.sqrt(np.concatenate([weights.ravel(), weights.ravel()]))
        inner, rhs = root[:, None] * inner, root * rhs
    solution, *_ = np.linalg.lstsq(inner, rhs, rcond=None)
    height = given.astype(np.float64).copy()
    height[~ring.reshape(shape)] = solution
    return height


# Odd × odd (where centred rules leave a parity class no boundary pixel joins) with y down, even
# × even with y up.
@pytest.mark.parametrize("shape, y_axis", [((7, 9), "down"), ((6, 8), "up")], ids=["7x9-down", "6x8-up"])
@pytest.mark.parametrize("boundary", ["free", "extrapolate", "duplicate"])
@pytest.mark.parametrize("scheme", ["one-sided", "centred"])
def test_matches_dense_least_squares(scheme, boundary, y_axis, shape):
    """Random slopes (no height fits them) and random boundary heights: the inner heights are the
    dense least-squares ones, the ring is the given heights exactly."""
    rng = np.random.default_rng(7)
    disc = hr.Discretization(scheme, boundary, (2.0, 3.0), y_axis=y_axis)
    p, q = rng.normal(size=(2, *shape))
    given = rng.normal(size=shape)
    result = hr.reconstruct(hr.normals_from_slopes(p, q, disc), disc, boundary_heights=given)
    expected = _dense_solution(scheme, boundary, disc.scale, y_axis, p, q, given)
    assert result.method == ("dst" if (scheme, boundary) == ("one-sided", "free") else "cg")
    np.testing.assert_allclose(np.asarray(result.height), expected, atol=1e-10)
    ring = _ring(shape)
    np.testing.assert_array_equal(np.asarray(result.height)[ring], given[ring])
    assert result.free_constants.shape == (0,) and result.root_pixels == ()
    assert "Dirichlet" in result.gauge


def test_weighted_cg_matches_dense_least_squares():
    rng = np.random.default_rng(3)
    disc = hr.Discretization("centred", "extrapolate", 1.5)
    p, q = rng.normal(size=(2, 8, 7))
    weights = rng.uniform(0.5, 2.0, size=(8, 7))
    given = rng.normal(size=(8, 7))
    result = hr.reconstruct(hr.normals_from_slopes(p, q, disc), disc, weights=weights, boundary_heights=given)
    expected = _dense_solution("centred", "extrapolate", disc.scale, "down", p, q, given, weights)
    np.testing.assert_allclose(np.asarray(result.height), expected, atol=1e-10)


def test_cg_agrees_with_dst_where_both_apply():
    rng = np.random.default_rng(5)
    disc = hr.Discretization("one-sided", "free", 2.0)
    normals = hr.normals_from_slopes(*rng.normal(size=(2, 9, 10)), disc)
    given = rng.normal(size=(9, 10))
    by_dst = hr.reconstruct(normals, disc, "dst", boundary_heights=given)
    by_cg = hr.reconstruct(normals, disc, "cg", boundary_heights=given)
    assert by_cg.iterations <= 1  # the preconditioner is the exact inverse
    np.testing.assert_allclose(np.asarray(by_cg.height), np.asarray(by_dst.height), atol=1e-10)


def test_a_height_is_recovered_from_its_slopes_and_boundary():
    """No free constant: the height itself, not only up to the null space."""
    y, x = np.mgrid[0:24, 0:31] / 23.0
    height = np.sin(2.1 * x + 0.3) * np.cos(1.7 * y) + x * y
    for scheme in ("one-sided", "centred"):
        disc = hr.Discretization(scheme, "free", 3.0)
        normals = hr.normals_from_height(jnp.asarray(height), disc)
        result = hr.reconstruct(normals, disc, boundary_heights=height)
        np.testing.assert_allclose(np.asarray(result.height), height, atol=1e-11)


def test_survey_setting_zero_boundary_from_slopes():
    """``reconstruct_slopes(..., boundary_heights=0)``: a height that vanishes on the boundary,
    from its one-sided slopes, is recovered exactly; a batch is one call."""
    y, x = np.mgrid[0:20, 0:26]
    height = np.sin(np.pi * x / 25) * np.sin(np.pi * y / 19) * (1 + 0.3 * np.cos(x / 4.0))
    p, q = ghost_gradient(height, "one-sided", "free", (1.0, 1.0), "down", fill=True)
    result = hr.reconstruct_slopes(p, q, "one-sided", "free", boundary_heights=0.0)
    np.testing.assert_allclose(np.asarray(result.height), height, atol=1e-12)
    batch = hr.reconstruct_slopes(np.stack([p, 2 * p]), np.stack([q, 2 * q]), "one-sided", "free", boundary_heights=0)
    np.testing.assert_allclose(np.asarray(batch.height), np.stack([height, 2 * height]), atol=1e-12)


@pytest.mark.parametrize("method", ["dst", "cg"])
def test_gradient_with_respect_to_boundary_heights_matches_finite_differences(method):
    rng = np.random.default_rng(11)
    disc = hr.Discretization("one-sided", "free", 2.0)
    normals = hr.normals_from_slopes(*rng.normal(size=(2, 7, 8)), disc)
    target = rng.normal(size=(7, 8))

    def loss(given):
        return jnp.sum((hr.reconstruct(normals, disc, method, boundary_heights=given).height - target) ** 2)

    given = jnp.asarray(rng.normal(size=(7, 8)))
    direction = jnp.asarray(rng.normal(size=(7, 8)))
    step = 1e-6
    numeric = (loss(given + step * direction) - loss(given - step * direction)) / (2 * step)
    analytic = jnp.vdot(jax.grad(loss)(given), direction)
    np.testing.assert_allclose(float(analytic), float(numeric), rtol=1e-6)


@pytest.mark.parametrize(
    "kwargs, disc, words",
    [
        ({"boundary_heights": 0.0}, hr.Discretization("one-sided", "wrap"), "wrap-around"),
        ({"boundary_heights": 0.0, "mask": np.ones((6, 6), bool)}, hr.Discretization("one-sided", "free"), "no mask"),
        ({"boundary_heights": 0.0, "free_constants": [0.0]}, hr.Discretization("one-sided", "free"), "free_constants"),
        ({"boundary_heights": 0.0}, hr.Discretization("sobel", "free"), "scheme='sobel'"),
        ({"boundary_heights": np.zeros((5, 6))}, hr.Discretization("one-sided", "free"), "shape (6, 6)"),
        ({"boundary_heights": 0.0, "method": "fft"}, hr.Discretization("one-sided", "extrapolate"), "method 'fft'"),
        ({"boundary_heights": 0.0, "method": "dct"}, hr.Discretization("one-sided", "free"), "method='dst'"),
        ({"boundary_heights": 0.0, "method": "telescoping"}, hr.Discretization("one-sided", "free"), "no boundary"),
        ({"boundary_heights": 0.0, "method": "dst"}, hr.Discretization("centred", "free"), "method='cg'"),
        ({"method": "dst"}, hr.Discretization("one-sided", "free"), "pass boundary_heights"),
    ],
)
def test_bad_settings_say_what_to_do(kwargs, disc, words):
    normals = hr.normals_from_height(jnp.zeros((6, 6)), disc)
    with pytest.raises(ValueError, match=words.replace("(", r"\(").replace(")", r"\)")):
        hr.reconstruct(normals, disc, **kwargs)


def test_bad_boundary_values_are_refused_but_inner_values_are_not_read():
    disc = hr.Discretization("one-sided", "free")
    normals = hr.normals_from_height(jnp.zeros((6, 6)), disc)
    given = np.zeros((6, 6))
    given[2:4, 2:4] = np.nan  # inner pixels: not read
    assert np.isfinite(np.asarray(hr.reconstruct(normals, disc, boundary_heights=given).height)).all()
    given[0, 3] = np.inf
    with pytest.raises(ValueError, match="boundary_heights contains 1 non-finite"):
        hr.reconstruct(normals, disc, boundary_heights=given)
    with pytest.raises(ValueError, match="at least 3 samples"):
        hr.reconstruct(hr.normals_from_height(jnp.zeros((2, 6)), disc), disc, boundary_heights=0.0)
