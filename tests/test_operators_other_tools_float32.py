"""The operators other tools use (issue 16) as users see them: float32, 8-bit and 16-bit codes.

A smooth surface's Sobel map is reconstructed within a fraction of a code's worth of height, with
no stripes or checkerboards on the null lines of Sobel's smoothing (its Nyquist lines), which the
regularizer fills smoothly. Errors are measured against the truth after removing only the mean.
"""

from __future__ import annotations

import numpy as np
import pytest

import heightrecon as hr


def _surface(n=48):
    x = 2 * np.pi * np.arange(n) / n
    return (0.75 * np.sin(x)[None, :] * np.cos(2 * x)[:, None] + 0.5 * np.cos(x)[:, None]).astype(np.float32)


#: Measured (rms error / height range) at 48², scale 4: 8 bits 1.5e-3 (wrap) to 1.6e-3 (free),
#: 16 bits 6e-6 (wrap) to 7e-5 (free); limits are about 2x. `stripes`: the largest row mean of
#: the error's ωx = π part, against its rms. At 16 bits on a free boundary that part (the
#: smoothing's null line, which CG's float32 tolerance leaves partly unconverged) is most of the
#: error, 6e-5 of the range: below the 8-bit error, but not the smooth fill of the wrap-around case.
@pytest.mark.parametrize(
    ("boundary", "bits", "limit", "stripes"),
    [("wrap", 8, 3e-3, 0.5), ("wrap", 16, 2e-5, 0.5), ("free", 8, 3e-3, 0.5), ("free", 16, 2e-4, 1.0)],
)
def test_sobel_round_trip_float32(boundary, bits, limit, stripes):
    truth = _surface()
    disc = hr.Discretization("sobel", boundary, 4.0)
    codes = hr.encode(hr.normals_from_height(truth, disc), bits=bits)
    result = hr.reconstruct(codes, disc)
    assert result.height.dtype == np.float32
    assert bool(result.converged)
    error = np.asarray(result.height) - truth
    error -= error.mean()
    rms = float(np.sqrt(np.mean(error**2)))
    assert rms < limit * np.ptp(truth)
    # No stripes at the Nyquist lines: the error's alternating part is small against its rms.
    alternating = np.abs(np.mean(error * (-1.0) ** np.arange(error.shape[1])[None, :], axis=1)).max()
    assert alternating < stripes * rms + 1e-6


@pytest.mark.parametrize("method", ["fft", "cg"])
def test_a_float_sobel_map_under_wrap_around_keeps_float32s_precision(method):
    """A float map (float32 normals, regularization weight 0 from its quantization step) under
    wrap-around: unregularized, the map's float32 rounding came back amplified near the Nyquist
    lines, 7e-4 (FFT) and 6e-4 (CG) of the range at 96², worse than the 16-bit map; the
    precision floor of the regularizer gives 4e-7 and 9e-7."""
    truth = _surface(96)
    disc = hr.Discretization("sobel", "wrap", 4.0)
    result = hr.reconstruct(hr.normals_from_height(truth, disc), disc, method=method)
    assert result.height.dtype == np.float32
    error = np.asarray(result.height) - truth
    error -= error.mean()
    assert float(np.sqrt(np.mean(error**2))) < 1e-5 * np.ptp(truth)


@pytest.mark.parametrize("scheme", ["prewitt", "scharr"])
def test_prewitt_and_scharr_under_wrap_around_take_the_quantization_weight(scheme):
    """Their symbols vanish to first order at most, so the precision floor that Sobel needs only
    biased them: the author's bricks at 64², 16 bits, 8.2e-5 (Prewitt) and 4.8e-5 (Scharr) of the
    range with it, 1.2e-5 with the quantization step's weight; as a float map, 8e-7 and 1.4e-6."""
    truth = np.asarray(hr.surfaces.bricks((64, 64)), np.float64)
    truth = ((truth - truth.min()) / np.ptp(truth)).astype(np.float32)
    disc = hr.Discretization(scheme, "wrap", 4.0)
    normals = hr.normals_from_height(truth, disc)
    for maps, limit in ((hr.encode(normals, bits=16), 2.5e-5), (normals, 3e-6)):
        result = hr.reconstruct(maps, disc)
        error = np.asarray(result.height, np.float64) - truth
        assert float(np.sqrt(np.mean((error - error.mean()) ** 2))) < limit


@pytest.mark.parametrize("boundary", ["free", "wrap"])
def test_sobel_free_constants_put_back_a_nyquist_line_in_float32(boundary):
    """A surface with a Nyquist line ``0.3 (−1)^c · y`` in it, which no Sobel map can see: given
    its heights at the H + W + 1 (free) or H + W (wrap) root pixels, float32 gives the surface
    back, and the line it carries is the user's, not warned of as an artefact (every warning is
    an error here; its 0.17 exceeds the 0.1 the slopes justify). Measured at 128², 4.1e-3 (free)
    and 8e-6 (wrap) at most; 3.5e-2 and 3.6e-2 before the float map took the precision floor."""
    n = 128
    x = 2 * np.pi * np.arange(n) / n
    line = 0.3 * (-1.0) ** np.arange(n)[None, :] * np.linspace(0, 1, n)[:, None]
    truth = (0.75 * np.sin(x)[None, :] * np.cos(2 * x)[:, None] + 0.5 * np.cos(x)[:, None] + line).astype(np.float32)
    disc = hr.Discretization("sobel", boundary, 4.0)
    ns = hr.null_space(disc, (n, n))
    assert ns.dimension == 2 * n + (boundary == "free")
    rows, cols = np.asarray(ns.root_pixels).T
    result = hr.reconstruct(hr.normals_from_height(truth, disc), disc, free_constants=truth[rows, cols])
    assert result.height.dtype == np.float32
    np.testing.assert_allclose(np.asarray(result.free_constants), truth[rows, cols], atol=1e-5)
    limit = 1e-2 if boundary == "free" else 1e-4
    assert float(np.abs(np.asarray(result.height) - truth).max()) < limit
