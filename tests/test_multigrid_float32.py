"""The multigrid preconditioner in float32, as users run it: a solve with cut weights against the
dense least squares (float64), and the robust method keeping a jump on a noisy ledge."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import test_multigrid
import test_reweighted_float32

import heightrecon as hr
from heightrecon import surfaces


def test_a_float32_solve_with_cuts_is_the_dense_least_squares():
    """Cut weights (1e-4) and a mask, float32 slopes: the heights as the user gets them against
    the float64 dense solution, within 5e-5 of the height range (measured 9e-6)."""
    shape = test_multigrid.SHAPE
    rng = np.random.default_rng(4)
    p, q = rng.normal(size=shape), rng.normal(size=shape)
    weights, _ = test_multigrid._cut_weights(rng, shape)
    mask = np.ones(shape, bool)
    mask[6:11, 4:9] = False
    result = hr.reconstruct_slopes(
        p.astype(np.float32),
        q.astype(np.float32),
        "one-sided",
        method=hr.CG(preconditioner="multigrid"),
        mask=mask,
        weights=weights.astype(np.float32),
    )
    assert result.height.dtype == jnp.float32
    assert bool(result.converged)
    disc = hr.Discretization("one-sided", "free", 1.0)
    reference = test_multigrid._dense_solution(disc, p, q, weights, weights, mask, None)
    error = np.max(np.abs(np.asarray(result.height, np.float64) - reference)[mask])
    assert error < 5e-5 * np.ptp(reference[mask])


def test_the_robust_method_keeps_a_jump_with_multigrid_in_float32():
    """The ledge of `test_reweighted_float32` (64², two coarse levels; slope noise 0.05) with
    every solve preconditioned by multigrid: error at most 0.2 of least squares', the jump within
    5 % (measured 0.06 and 3.8 %)."""
    scene = surfaces.ledge((64, 64))
    gx, gy = test_reweighted_float32._noisy(scene, 0.05)
    plain = hr.reconstruct_slopes(gx, gy)
    method = hr.Robust(least_squares=hr.CG(throw=False, preconditioner="multigrid"))
    kept = hr.reconstruct_slopes(gx, gy, method=method)
    assert kept.height.dtype == jnp.float32
    assert bool(kept.converged)
    made = test_reweighted_float32._made
    assert made(kept.height, scene.height) <= 0.2 * made(plain.height, scene.height)
    assert abs(test_reweighted_float32._jump(kept.height, scene)) <= 0.05 * scene.jump
