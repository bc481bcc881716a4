"""Heights given on the boundary at the dtype users run (float32): an 8-bit map and its true
boundary give float32 heights that are the float64 solution of the same codes, and the truth as
the user sees it (no constant removed)."""

import jax
import numpy as np
import pytest

import heightrecon as hr


@pytest.mark.parametrize("scheme", ["one-sided", "centred"])
def test_8_bit_map_with_its_boundary_gives_the_truth_in_float32(scheme):
    y, x = np.mgrid[0:40, 0:48] / 12.0
    truth = np.sin(x + 0.4) * np.cos(1.3 * y) + 0.2 * x
    disc = hr.Discretization(scheme, "free", 4.0)
    with jax.enable_x64(True):
        codes = np.asarray(hr.encode(hr.normals_from_height(truth, disc)))
        reference = np.asarray(hr.reconstruct(codes, disc, boundary_heights=truth).height)
    result = hr.reconstruct(codes, disc, boundary_heights=truth.astype(np.float32))
    height = np.asarray(result.height)
    assert height.dtype == np.float32 and bool(result.converged)
    # The DST solve is direct (float32 rounding: 1.4e-7 of the range measured); CG stops at a
    # relative residual of 1e-5 in float32 (1.7e-5 of the range measured).
    tolerance = 1e-6 if scheme == "one-sided" else 1e-4
    np.testing.assert_allclose(height, reference, atol=tolerance * np.ptp(truth))
    # 8-bit slopes: 1.8e-4 (one-sided) and 2.2e-4 (centred) of the range measured, no constant removed.
    error = np.sqrt(np.mean((height - truth) ** 2))
    assert error < 5e-4 * np.ptp(truth), error
