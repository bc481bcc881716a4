"""The measures of a result (`gradient_residual`, `checkerboard_limit`) of plain problems, which
are summed from the map a block of rows at a time: against the same sums by hand (numpy, the
ghost-cell stencil of `conftest`), in float64, with blocks of a few rows so that the boundary
rules fall inside, across and at the ends of blocks. The residual is measured on request only,
and the limit of larger maps from rows drawn at random."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import ghost_defined, ghost_gradient

import heightrecon as hr
from heightrecon import _solution

pytestmark = pytest.mark.usefixtures("x64")


def _by_hand(height, normals, disc):
    """``(rms(D h − g) over the equations, mean|p|/σx + mean|q|/σy)`` with numpy."""
    n = np.asarray(normals, np.float64)
    sign = disc.normal_sign  # Eq 4, 6: p = s σ dx h
    p, q = sign * n[..., 0] / n[..., 2], sign * n[..., 1] / n[..., 2]
    fitted_p, fitted_q = ghost_gradient(height, disc.scheme, disc.boundary, disc.scale, disc.y_axis, fill=False)
    rows_n, cols_n = height.shape[-2:]
    valid_p = np.broadcast_to(ghost_defined(cols_n, disc.scheme, disc.boundary)[None, :], (rows_n, cols_n))
    valid_q = ghost_defined(rows_n, disc.scheme, disc.boundary)
    if disc.y_axis == "up":
        valid_q = valid_q[::-1]
    valid_q = np.broadcast_to(valid_q[:, None], (rows_n, cols_n))
    squares = np.sum(np.where(valid_p, fitted_p - p, 0) ** 2, axis=(-2, -1)) + np.sum(
        np.where(valid_q, fitted_q - q, 0) ** 2, axis=(-2, -1)
    )
    residual = np.sqrt(squares / (valid_p.sum() + valid_q.sum()))
    sx, sy = disc.scale
    limit = np.sum(np.where(valid_p, np.abs(p), 0), axis=(-2, -1)) / (sx * valid_p.sum()) + np.sum(
        np.where(valid_q, np.abs(q), 0), axis=(-2, -1)
    ) / (sy * valid_q.sum())
    return residual, limit


# Every rule once; y up and codes on half of them, y down and float normals on the other half.
CASES = [
    ("one-sided", "wrap", "down", False),
    ("one-sided", "extrapolate", "up", True),
    ("one-sided", "free", "down", True),
    ("centred", "wrap", "up", True),
    ("centred", "extrapolate", "down", False),
    ("centred", "duplicate", "up", False),
    ("centred", "free", "down", True),
]


@pytest.mark.parametrize("scheme, boundary, y_axis, codes", CASES, ids=["-".join(map(str, c)) for c in CASES])
def test_block_sums_match_the_sums_by_hand(monkeypatch, scheme, boundary, y_axis, codes):
    monkeypatch.setattr(_solution, "BLOCK_PIXELS", 3 * 10)  # blocks of 3 rows: the last one partial
    rng = np.random.default_rng(1)
    disc = hr.Discretization(scheme, boundary, (2.0, 3.0), y_axis=y_axis)
    shape = (14, 10)
    normals = hr.normals_from_slopes(*rng.normal(size=(2, *shape)) * 0.3, disc)  # no height fits them
    maps = np.asarray(hr.encode(normals)) if codes else np.asarray(normals)
    result = hr.reconstruct(maps, disc, residual=True)
    read = np.asarray(hr.decode(maps)) if codes else maps
    assert result.height.ndim == 2
    residual, limit = _by_hand(np.asarray(result.height), read, disc)
    np.testing.assert_allclose(np.asarray(result.gradient_residual), residual, rtol=1e-10, atol=1e-14)
    assert float(result.gradient_residual) > 0.1  # a residual worth comparing
    if hr.null_space(disc, shape).dimension > 1:  # else there is no checkerboard to limit
        np.testing.assert_allclose(np.asarray(result.checkerboard_limit), limit, rtol=1e-10)
    else:
        np.testing.assert_array_equal(np.asarray(result.checkerboard_limit), 0)


def test_block_sums_of_a_stack_are_each_map_s(monkeypatch):
    monkeypatch.setattr(_solution, "BLOCK_PIXELS", 4 * 9)
    rng = np.random.default_rng(2)
    disc = hr.Discretization("centred", "wrap", 2.0)
    normals = np.asarray(hr.normals_from_slopes(*rng.normal(size=(2, 3, 10, 9)) * 0.3, disc))
    stack = hr.reconstruct(normals, disc, residual=True)
    for k in range(3):
        residual, limit = _by_hand(np.asarray(stack.height[k]), normals[k], disc)
        np.testing.assert_allclose(float(stack.gradient_residual[k]), residual, rtol=1e-10)
        np.testing.assert_allclose(float(stack.checkerboard_limit[k]), limit, rtol=1e-10)


def test_block_sums_in_float32_are_the_float64_sums():
    """At the default precision, from 8-bit codes as users pass them: the measures are the numpy
    float64 sums of the same heights and decoded codes, to float32 rounding."""
    import jax

    rng = np.random.default_rng(6)
    disc = hr.Discretization("centred", "wrap", 4.0)
    with jax.enable_x64(False):
        normals = hr.normals_from_slopes(*rng.normal(size=(2, 12, 10)).astype(np.float32) * 0.3, disc)
        codes = np.asarray(hr.encode(normals))
        result = hr.reconstruct(codes, disc, residual=True)
        assert result.height.dtype == np.float32
    residual, limit = _by_hand(np.asarray(result.height, np.float64), np.asarray(hr.decode(codes)), disc)
    np.testing.assert_allclose(float(result.gradient_residual), residual, rtol=1e-5)
    np.testing.assert_allclose(float(result.checkerboard_limit), limit, rtol=1e-5)


def test_the_residual_is_measured_on_request_only():
    rng = np.random.default_rng(3)
    disc = hr.Discretization("one-sided", "free", 2.0)
    normals = np.asarray(hr.normals_from_slopes(*rng.normal(size=(2, 9, 8)) * 0.3, disc))
    assert hr.reconstruct(normals, disc).gradient_residual is None
    result = hr.reconstruct(normals, disc, residual=True)
    residual, _ = _by_hand(np.asarray(result.height), normals, disc)
    np.testing.assert_allclose(float(result.gradient_residual), residual, rtol=1e-10)
    with pytest.raises(ValueError, match="residual must be True or False"):
        hr.reconstruct(normals, disc, residual="yes")


def test_the_residual_of_slopes_is_over_the_slopes_the_solve_fits():
    """One-sided slopes on a free boundary: ``rms(D h − g)`` over the defined equations, with ``D``
    the dense stencil matrix and ``h`` from `numpy.linalg.lstsq`."""
    rng = np.random.default_rng(4)
    gx, gy = rng.normal(size=(2, 7, 6))
    result = hr.reconstruct_slopes(gx, gy, "one-sided", "free", residual=True)
    assert hr.reconstruct_slopes(gx, gy, "one-sided", "free").gradient_residual is None
    rows, cols = gx.shape
    dx = np.diff(np.eye(cols), axis=0)  # h[j+1] − h[j], the cols − 1 defined equations of a row
    dy = np.diff(np.eye(rows), axis=0)
    matrix = np.vstack([np.kron(np.eye(rows), dx), np.kron(dy, np.eye(cols))])
    slopes = np.concatenate([gx[:, :-1].ravel(), gy[:-1, :].ravel()])
    height = np.linalg.lstsq(matrix, slopes, rcond=None)[0]
    expected = np.sqrt(np.mean((matrix @ height - slopes) ** 2))
    np.testing.assert_allclose(float(result.gradient_residual), expected, rtol=1e-9)


@pytest.mark.parametrize("texture", ["noise", "stripes"])
def test_the_limit_of_a_larger_map_is_a_sample_s_estimate(monkeypatch, texture):
    """Above `LIMIT_SAMPLE` pixels the limit averages a random sample of pixels: within 10 % of the
    mean over every equation (the sample's standard error: 4 % on the stripes, 1 % on noise), also
    on stripes of period 8 rows, which every 8th row would read as flat or as all edges."""
    monkeypatch.setattr(_solution, "LIMIT_SAMPLE", 4096)
    rng = np.random.default_rng(5)
    disc = hr.Discretization("centred", "wrap", 2.0)
    shape = (128, 128)
    if texture == "noise":
        slopes = rng.normal(size=(2, *shape)) * 0.3
    else:
        edges = (np.arange(shape[0]) % 8 == 0)[:, None] * np.ones(shape)
        slopes = np.stack([0.05 * rng.normal(size=shape), 2.0 * edges + 0.05 * rng.normal(size=shape)])
    normals = np.asarray(hr.normals_from_slopes(*slopes, disc))
    result = hr.reconstruct(normals, disc)
    _, limit = _by_hand(np.asarray(result.height), normals, disc)
    np.testing.assert_allclose(float(result.checkerboard_limit), limit, rtol=0.1)
    assert float(result.checkerboard_limit) != pytest.approx(limit, rel=1e-6)  # a sample, not the whole


def test_the_sampled_limit_in_float32_is_the_float64_mean(monkeypatch):
    """The sampled limit at the default precision, from 8-bit codes: within 5 % of the numpy float64
    mean over every equation (the sample's standard error here is about 1 %)."""
    import jax

    monkeypatch.setattr(_solution, "LIMIT_SAMPLE", 2048)
    rng = np.random.default_rng(8)
    disc = hr.Discretization("centred", "wrap", 4.0)
    with jax.enable_x64(False):
        normals = hr.normals_from_slopes(*rng.normal(size=(2, 96, 80)).astype(np.float32) * 0.3, disc)
        codes = np.asarray(hr.encode(normals))
        result = hr.reconstruct(codes, disc)
        assert result.checkerboard_limit.dtype == np.float32
    _, limit = _by_hand(np.asarray(result.height, np.float64), np.asarray(hr.decode(codes)), disc)
    np.testing.assert_allclose(float(result.checkerboard_limit), limit, rtol=0.05)
