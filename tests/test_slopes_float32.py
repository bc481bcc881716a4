"""`reconstruct_slopes` at the dtype users run (float32): the heights as the user sees them."""

import numpy as np

import heightrecon as hr


def test_float32_slopes_give_float32_heights_close_to_the_truth():
    y, x = np.mgrid[0:64, 0:60] / 20.0
    h = (np.sin(x) * np.cos(1.5 * y)).astype(np.float32)
    gy, gx = np.gradient(h)
    result = hr.reconstruct_slopes(gx, gy, "centred", "extrapolate")
    assert result.height.dtype == np.float32
    assert float(hr.rmse(result.height, h)) < 1e-4 * float(np.ptp(h))


def test_float32_pixel_centred_analytic_slopes_give_the_truth():
    """The default rule on analytic slopes sampled at the pixels, masked, in float32: the heights
    as the user sees them (only the mean removed, inside the mask) are the surface's."""
    y, x = np.mgrid[0:48, 0:56] / 8.0
    h = np.sin(x) * np.cos(0.8 * y)
    gx = (np.cos(x) * np.cos(0.8 * y) / 8.0).astype(np.float32)
    gy = (-0.8 * np.sin(x) * np.sin(0.8 * y) / 8.0).astype(np.float32)
    rows, cols = np.indices(h.shape)
    inside = (rows - 24) ** 2 + (cols - 28) ** 2 < 20**2
    result = hr.reconstruct_slopes(np.where(inside, gx, np.nan), np.where(inside, gy, np.nan), mask=inside)
    assert result.height.dtype == np.float32
    # The trapezoid rule's own error at 8 pixels per radian: 3.0e-4 of the range, in float64 too.
    assert float(hr.rmse(result.height, h, mask=inside)) < 6e-4 * float(np.ptp(h[inside]))


def test_unknown_scheme_names_the_pixel_centred_rule():
    import pytest

    with pytest.raises(ValueError, match="scheme='pixel-centred'"):
        hr.reconstruct_slopes(np.zeros((6, 6)), np.zeros((6, 6)), "trapezium")
