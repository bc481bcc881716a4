"""The null space of the operators other tools use, held by its 1-D factors: the closed-form axis
null spaces, the projection, the root pixels and the matching of free constants, and CG's coarse
solve on that space, each against dense matrices (`gradient_matrix`, the second differences of
`conftest`) and `numpy.linalg` on grids up to 24 × 20."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import null_basis, second_difference_rows

import heightrecon as hr
from heightrecon._product_coarse import coarse_solver, shifted_curvature_inverse
from heightrecon._product_null_space import axis_factors, product_null_space
from heightrecon._stencil import smoothing_1d, stencil_1d

pytestmark = pytest.mark.usefixtures("x64")

#: (scheme, boundary, shape, y axis): Sobel's Nyquist lines on both axes, on either one (an odd side),
#: the smoothing's boundary modes of a free rule, and no lines at all.
CASES = (
    ("sobel", "free", (12, 10), "down"),
    ("sobel", "wrap", (12, 10), "up"),
    ("sobel", "wrap", (12, 9), "down"),
    ("sobel", "wrap", (9, 12), "up"),
    ("sobel", "duplicate", (11, 10), "up"),
    ("scharr", "free", (10, 12), "down"),
    ("prewitt", "wrap", (12, 9), "down"),
    ("prewitt", "free", (9, 11), "up"),
    ("spectral", "wrap", (10, 8), "down"),
)


def _ids(case):
    scheme, boundary, (height, width), y_axis = case
    return f"{scheme}-{boundary}-{height}x{width}-{y_axis}"


def _disc(scheme, boundary, y_axis):
    return hr.Discretization(scheme, boundary, (1.5, 0.75), y_axis=y_axis)


def _dense_basis(disc, shape):
    """The truth: the null space of the dense gradient matrix, by SVD."""
    return null_basis(hr.gradient_matrix(disc, shape))


@pytest.mark.parametrize("boundary", ("wrap", "extrapolate", "duplicate", "free"))
@pytest.mark.parametrize("scheme", ("sobel", "scharr", "prewitt"))
@pytest.mark.parametrize("n", (5, 6, 9, 64, 65))
def test_axis_null_spaces_are_the_svd_ones(scheme, boundary, n):
    """N(S), N(M) and their intersection, in closed form, span what the dense SVD finds."""
    disc = hr.Discretization(scheme, boundary)
    s = smoothing_1d(scheme, boundary, n).matrix()
    m = stencil_1d("centred", boundary, n).matrix()
    for factor, matrix in zip(axis_factors(disc, n, False), (s, m, np.vstack([s, m])), strict=True):
        truth = null_basis(matrix)
        assert factor.shape == truth.shape
        np.testing.assert_allclose(factor.T @ factor, np.eye(factor.shape[1]), atol=1e-12)
        np.testing.assert_allclose(factor @ (factor.T @ truth), truth, atol=1e-10)


@pytest.mark.parametrize("case", CASES, ids=_ids)
def test_projection_and_basis_are_the_svd_null_space(case):
    scheme, boundary, shape, y_axis = case
    disc = _disc(scheme, boundary, y_axis)
    truth = _dense_basis(disc, shape)
    ns = product_null_space(disc, shape)
    assert ns.dimension == truth.shape[1]
    basis = ns.basis().reshape(ns.dimension, -1).T
    np.testing.assert_allclose(basis.T @ basis, np.eye(ns.dimension), atol=1e-11)
    np.testing.assert_allclose(basis @ (basis.T @ truth), truth, atol=1e-10)
    h = np.random.default_rng(2).standard_normal((2, *shape))
    expected = (truth @ (truth.T @ h.reshape(2, -1).T)).T.reshape(h.shape)
    np.testing.assert_allclose(jax.jit(ns.project)(jnp.asarray(h)), expected, atol=1e-11)
    energy = jax.jit(ns.projection_energy)(jnp.asarray(h))
    np.testing.assert_allclose(energy, np.sum(expected**2, axis=(1, 2)), rtol=1e-11)


@pytest.mark.parametrize("case", CASES, ids=_ids)
def test_matched_heights_take_the_constants_and_keep_the_slopes(case):
    """`match` adds a null vector (the dense gradient of the change is 0) that puts the given
    heights at the root pixels, which fix it (the truth's basis is invertible there)."""
    scheme, boundary, shape, y_axis = case
    disc = _disc(scheme, boundary, y_axis)
    ns = product_null_space(disc, shape)
    truth = _dense_basis(disc, shape)
    rows, cols = np.asarray(ns.root_pixels).T
    assert len(set(ns.root_pixels)) == ns.dimension
    assert np.linalg.matrix_rank(truth.reshape(*shape, -1)[rows, cols]) == ns.dimension
    rng = np.random.default_rng(5)
    h = rng.standard_normal(shape)
    constants = rng.standard_normal(ns.dimension)
    matched = np.asarray(jax.jit(ns.match)(jnp.asarray(h), jnp.asarray(constants)))
    np.testing.assert_allclose(matched[rows, cols], constants, atol=1e-10)
    np.testing.assert_allclose(hr.gradient_matrix(disc, shape) @ (matched - h).ravel(), 0.0, atol=1e-10)


@pytest.mark.parametrize("periodic", (False, True))
@pytest.mark.parametrize("n", (7, 30))
def test_shifted_curvature_inverse_is_the_dense_inverse(n, periodic):
    k = second_difference_rows(n, periodic)
    expected = np.linalg.inv(k.T @ k + 0.7 * np.eye(n))
    np.testing.assert_allclose(shifted_curvature_inverse(n, periodic, 0.7), expected, atol=1e-12)


@pytest.mark.parametrize("weight", (0.0, 0.3))
@pytest.mark.parametrize("case", CASES, ids=_ids)
def test_coarse_solve_is_the_dense_galerkin_inverse(case, weight):
    """``Q (Qᵀ K Q)⁻¹ Qᵀ r`` with ``K = λ (K_y ⊗ I + I ⊗ K_x) + μ 11ᵀ/N`` (``μ I`` on the null
    space without the regularizer), ``Q`` the SVD null basis and ``K`` assembled densely."""
    scheme, boundary, shape, y_axis = case
    disc = _disc(scheme, boundary, y_axis)
    height, width = shape
    mu = 2.5
    q = _dense_basis(disc, shape)
    if weight:
        ky, kx = (second_difference_rows(n, disc.periodic) for n in shape)
        curvature = np.kron(ky.T @ ky, np.eye(width)) + np.kron(np.eye(height), kx.T @ kx)
        operator = weight * curvature + mu * np.ones((height * width,) * 2) / (height * width)
    else:
        operator = mu * np.eye(height * width)
    r = np.random.default_rng(8).standard_normal((3, *shape))
    galerkin = q.T @ operator @ q
    expected = (q @ np.linalg.solve(galerkin, q.T @ r.reshape(3, -1).T)).T.reshape(r.shape)
    solve = jax.jit(coarse_solver(product_null_space(disc, shape), disc.periodic, weight, mu, jnp.float64))
    np.testing.assert_allclose(solve(jnp.asarray(r)), expected, atol=1e-9 * np.abs(expected).max())


def test_the_nyquist_lines_hold_h_plus_w_modes_and_the_roots_follow_them():
    """Sobel under a free rule, 24 × 20: the lines ``(−1)^r f(c)`` and ``g(r) (−1)^c`` and the
    smoothing's edge mode ``r (−1)^r · c (−1)^c`` with the constant: H + W + 1 constants, a whole
    row and a whole column of root pixels."""
    disc = hr.Discretization("sobel", "free")
    shape = (24, 20)
    ns = product_null_space(disc, shape)
    assert ns.dimension == 24 + 20 + 1 == _dense_basis(disc, shape).shape[1]
    roots = set(ns.root_pixels)
    assert {(0, c) for c in range(20)} <= roots and {(r, 0) for r in range(24)} <= roots


def test_a_basis_too_large_to_hold_is_refused_clearly():
    """Sobel at 1024² has 2049 modes: a basis on the grid would hold 16 GiB."""
    ns = product_null_space(hr.Discretization("sobel", "free"), (1024, 1024))
    with pytest.raises(ValueError, match=r"2049 modes of 1024x1024 pixels \(16\.0 GiB\); use project"):
        ns.basis()


@pytest.mark.parametrize("periodic", (False, True))
def test_a_line_inverse_keeps_its_band_and_low_rank_part(periodic):
    """At 80 samples the inverse of ``KᵀK + 16 I`` keeps 24 offsets each way (its entries beyond
    are below 1e-16 of the largest), and applied with its low-rank part it is the dense matrix."""
    from heightrecon._product_coarse import LineInverse

    n = 80
    k = second_difference_rows(n, periodic)
    dense = np.linalg.inv(k.T @ k + 16 * np.eye(n))
    rng = np.random.default_rng(3)
    left = rng.standard_normal((n, 1))
    inner = np.array([[0.3]])
    line = LineInverse.of(dense, periodic, left, inner)
    assert max(line.offsets) <= 30 < n // 2
    x = rng.standard_normal((3, n))
    np.testing.assert_allclose(line(x), x @ (dense - left @ inner @ left.T).T, rtol=0, atol=1e-14)
    np.testing.assert_allclose(line(jnp.asarray(x), jnp), line(x), rtol=0, atol=1e-14)
