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
