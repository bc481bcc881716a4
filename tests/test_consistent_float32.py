"""`Consistent` at the dtype users run (float32): an 8-bit map's heights re-encode to its codes in
float32 arithmetic, and stay at least squares' accuracy against the truth as the user sees it."""

import jax.numpy as jnp
import numpy as np
import pytest

import heightrecon as hr


@pytest.mark.parametrize(
    ("scheme", "boundary"), [("centred", "wrap"), ("one-sided", "extrapolate"), ("sobel", "free"), ("spectral", "wrap")]
)
def test_an_8_bit_map_re_encodes_in_float32(scheme, boundary):
    y, x = np.mgrid[0:40, 0:48] / 8.0
    truth = (0.5 * np.sin(x + 0.4) * np.cos(1.3 * y)).astype(np.float32)
    disc = hr.Discretization(scheme, boundary, 4.0, left_handed=True, y_axis="up")
    codes = np.asarray(hr.encode(hr.normals_from_height(truth, disc)))
    least_squares = hr.reconstruct(codes, disc)
    result = hr.reconstruct(codes, disc, "consistent")
    height = np.asarray(result.height)
    assert height.dtype == np.float32
    again = np.asarray(hr.encode(hr.normals_from_height(jnp.asarray(height), disc)))
    share = float(np.mean(np.all(again == codes, axis=-1)))
    assert share >= 0.995 and float(result.reencoded) == pytest.approx(share)

    def error(h):
        h = np.asarray(h, np.float64)
        return np.sqrt(np.mean((h - h.mean() - (truth - truth.mean())) ** 2))

    assert error(height) <= 1.25 * error(least_squares.height)


def test_a_map_whose_projection_searches_by_runs_re_encodes_in_float32():
    """From 2^16 pixels the projection searches the circle only on the runs that need it
    (`heightrecon._cells.at_pixels`): a rounded 8-bit map of that size still re-encodes, and
    stays at least squares' accuracy against the truth as the user sees it (measured: 99.97 %
    re-encoded, least squares 96.5 %; 0.99 times its error; 50 steps and the last pass)."""
    from heightrecon._cells import _SPARSE_PIXELS

    y, x = np.mgrid[0:256, 0:256] / 40.0
    assert x.size >= _SPARSE_PIXELS
    truth = (0.5 * np.sin(x + 0.4) * np.cos(1.3 * y)).astype(np.float32)
    disc = hr.Discretization("centred", "wrap", 4.0, left_handed=True, y_axis="up")
    codes = np.asarray(hr.encode(hr.normals_from_height(truth, disc), rounding="round"))
    result = hr.reconstruct(codes, disc, "consistent", rounding="round")
    again = np.asarray(hr.encode(hr.normals_from_height(result.height, disc), rounding="round"))
    assert float(np.mean(np.all(again == codes, axis=-1))) >= 0.999
    least_squares = hr.reconstruct(codes, disc, rounding="round")
    error = float(hr.rmse_modulo_null_space(result.height, truth, disc))
    assert error <= 1.1 * float(hr.rmse_modulo_null_space(least_squares.height, truth, disc))


def test_16_bit_maps_in_float32_are_refused_with_the_fix():
    """float32 resolves N2 < 1 only from slopes of about 1e-3, a third of a 16-bit cell near
    level: the cells cannot be met in that precision (bumps came out 2-80× worse than least
    squares), so the method asks for float64."""
    disc = hr.Discretization("centred", "wrap", 4.0)
    codes = np.full((8, 8, 3), 32767, np.uint16)
    codes[..., 2] = 65535
    with pytest.raises(ValueError, match="jax_enable_x64"):
        hr.reconstruct(codes, disc, "consistent")


def test_a_noisy_8_bit_map_gets_least_squares_in_float32():
    """As in float64 (`test_consistent.py`): noise makes the codes no height's, and the heights are
    least squares', within 1 % of its error against the truth."""
    disc = hr.Discretization("centred", "extrapolate", 4.0)
    truth = np.asarray(hr.surfaces.bricks((64, 64), rows=4, columns=2), np.float32)
    normals = np.asarray(hr.normals_from_height(truth, disc))
    normals = normals + np.random.default_rng(0).normal(scale=0.03, size=normals.shape).astype(np.float32)
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
    codes = np.asarray(hr.encode(normals, rounding="round"))
    result = hr.reconstruct(codes, disc, hr.Consistent(max_steps=20), rounding="round")
    assert result.height.dtype == np.float32 and not bool(result.converged)
    least_squares = hr.reconstruct(codes, disc, rounding="round")
    error = float(hr.rmse_modulo_null_space(result.height, truth, disc))
    assert error <= 1.01 * float(hr.rmse_modulo_null_space(least_squares.height, truth, disc))
