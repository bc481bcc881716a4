"""The reweighted methods (`Bilateral`, `Robust`): against an independent sparse implementation of
their iterations, on scenes with a depth jump and without, with masks, gradients and bad input."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spl

import heightrecon as hr
from heightrecon import surfaces


def _sparse_reweighting(gx, gy, sample_weights, solves: int, start=None):
    """The iterations written from the model with scipy.sparse: four equations per pixel (its slope
    against the difference ahead and behind, along x and along y), weights ½ first, then
    `sample_weights(ahead, behind, sample)` of the last heights, each step solved exactly. Returns
    the heights after `solves` solves. From `start` heights, the first weights are theirs."""
    height, width = gx.shape
    index = np.arange(height * width).reshape(height, width)

    def difference(axis: int, ahead: bool):
        rows, cols, vals, has = [], [], [], np.zeros(height * width, bool)
        for i in range(height):
            for j in range(width):
                step = 1 if ahead else -1
                ii, jj = (i, j + step) if axis == 1 else (i + step, j)
                if 0 <= ii < height and 0 <= jj < width:
                    a, b = (index[ii, jj], index[i, j]) if ahead else (index[i, j], index[ii, jj])
                    rows += [index[i, j]] * 2
                    cols += [a, b]
                    vals += [1.0, -1.0]
                    has[index[i, j]] = True
        return sp.csr_matrix((vals, (rows, cols)), shape=(height * width,) * 2), has

    (ax_ahead, hx_ahead), (ax_behind, hx_behind) = difference(1, True), difference(1, False)
    (ay_ahead, hy_ahead), (ay_behind, hy_behind) = difference(0, True), difference(0, False)
    a = sp.vstack([ax_ahead, ax_behind, ay_ahead, ay_behind]).tocsr()
    exists = np.concatenate([hx_ahead, hx_behind, hy_ahead, hy_behind])
    b = np.concatenate([gx.ravel(), gx.ravel(), gy.ravel(), gy.ravel()])
    w = np.full(b.size, 0.5)
    if start is not None:
        z = np.asarray(start, np.float64).ravel()
        wx = sample_weights(ax_ahead @ z, ax_behind @ z, gx.ravel())
        wy = sample_weights(ay_ahead @ z, ay_behind @ z, gy.ravel())
        w = np.concatenate([wx[0], wx[1], wy[0], wy[1]])
    mean = np.ones((1, height * width))
    for _ in range(solves):
        weighted = a.T @ sp.diags(np.where(exists, np.maximum(w, 1e-4), 0.0)) @ a
        system = sp.bmat([[weighted, mean.T], [mean, None]]).tocsc()  # mean height 0
        z = spl.spsolve(system, np.concatenate([a.T @ (np.where(exists, np.maximum(w, 1e-4), 0.0) * b), [0.0]]))[:-1]
        wx = sample_weights(ax_ahead @ z, ax_behind @ z, gx.ravel())
        wy = sample_weights(ay_ahead @ z, ay_behind @ z, gy.ravel())
        w = np.concatenate([wx[0], wx[1], wy[0], wy[1]])
    return z.reshape(height, width)


def _bilateral(k):
    def weights(ahead, behind, sample):
        w = 1 / (1 + np.exp(-k * (behind**2 - ahead**2)))
        return w, 1 - w

    return weights


def _cauchy(c):
    def weights(ahead, behind, sample):
        return 0.5 / (1 + ((ahead - sample) / c) ** 2), 0.5 / (1 + ((behind - sample) / c) ** 2)

    return weights


def _huber(c):
    def weights(ahead, behind, sample):
        def one(r):
            return 0.5 * np.minimum(1.0, c / np.maximum(np.abs(r), 1e-300))

        return one(ahead - sample), one(behind - sample)

    return weights


@pytest.mark.parametrize(
    ("method", "reference"),
    [
        (hr.Bilateral(k=2.0, max_steps=4, step_rtol=1e-13, early_step_rtol=None, rtol=1e-14), _bilateral(2.0)),
        (
            hr.Robust(loss="cauchy", scale=0.2, max_steps=4, step_rtol=1e-13, early_step_rtol=None, rtol=1e-14),
            _cauchy(0.2),
        ),
        (
            hr.Robust(loss="huber", scale=0.1, max_steps=4, step_rtol=1e-13, early_step_rtol=None, rtol=1e-14),
            _huber(0.1),
        ),
    ],
    ids=["bilateral", "cauchy", "huber"],
)
def test_the_iterations_are_those_of_a_sparse_implementation(method, reference, x64):
    """``max_steps`` reweightings (in one run) and the last solve: ``max_steps + 2`` weighted
    solves of the sparse model, the first with every weight ½ (float64, 14×13, a ledge)."""
    scene = surfaces.ledge((14, 13), jump=3.0)
    expected = _sparse_reweighting(scene.gx, scene.gy, reference, method.max_steps + 2)
    result = hr.reconstruct_slopes(scene.gx, scene.gy, method=method)
    height = np.asarray(result.height)
    assert int(result.iterations) == method.max_steps
    assert np.max(np.abs((height - height.mean()) - expected)) < 1e-8 * np.ptp(expected)


def test_both_runs_take_their_steps_in_turn(x64):
    """An early and a late run each stopped at ``max_steps``: the first solve, ``2 max_steps``
    reweightings and the last solve are ``2 max_steps + 2`` weighted solves of the sparse model,
    counted as ``2 max_steps`` iterations, and not converged (float64, 14×13, a ledge)."""
    scene = surfaces.ledge((14, 13), jump=3.0)
    method = hr.Robust(max_steps=3, early_step_rtol=1e-13, step_rtol=1e-13, rtol=1e-14)
    expected = _sparse_reweighting(scene.gx, scene.gy, _cauchy(0.2), 2 * method.max_steps + 2)
    result = hr.reconstruct_slopes(scene.gx, scene.gy, method=method)
    height = np.asarray(result.height)
    assert int(result.iterations) == 2 * method.max_steps
    assert not bool(result.converged)
    assert np.max(np.abs((height - height.mean()) - expected)) < 1e-8 * np.ptp(expected)


def test_gradients_match_finite_differences(x64):
    """``jax.grad`` through the fixed point (implicit) against central differences (float64, 9²)."""
    scene = surfaces.ledge((9, 9), jump=3.0)
    method = hr.Robust(rtol=1e-11, step_rtol=1e-12, max_steps=200)
    weights = np.random.default_rng(1).standard_normal((9, 9))

    def loss(gx):
        return jnp.sum(hr.reconstruct_slopes(gx, scene.gy, method=method).height * weights)

    gradient = jax.grad(loss)(jnp.asarray(scene.gx))
    direction = np.random.default_rng(2).standard_normal((9, 9))
    # The step balances the central difference's two errors: its truncation, measured 2e-7 at
    # 1e-4 (so 2e-9 here), and the loop's stopping, which moves the loss by ~1e-12 between the two
    # points (2e-6 at a step of 1e-6 under the suite's compiler flags, at most 2e-7 here).
    eps = 1e-5
    numeric = (loss(scene.gx + eps * direction) - loss(scene.gx - eps * direction)) / (2 * eps)
    assert abs(float(jnp.sum(gradient * direction)) - float(numeric)) < 1e-6 * max(1.0, abs(float(numeric)))


def test_the_two_runs_end_at_a_fixed_point(x64):
    """The loose early run only moves the start: the heights at the end are a fixed point of the
    reweighting, one exact sparse step from their own weights gives them back (float64, 24², a
    ledge)."""
    scene = surfaces.ledge((24, 24))
    method = hr.Robust(step_rtol=1e-12, rtol=1e-11, max_steps=200)
    result = hr.reconstruct_slopes(scene.gx, scene.gy, method=method)
    height = np.asarray(result.height)
    again = _sparse_reweighting(scene.gx, scene.gy, _cauchy(0.2), 1, start=height)
    assert bool(result.converged)
    assert np.max(np.abs((height - height.mean()) - again)) < 1e-8 * scene.jump


def test_bad_settings_and_problems_are_refused():
    scene = surfaces.ledge((16, 16))
    with pytest.raises(ValueError, match="k must be a positive number"):
        hr.Bilateral(k=0.0)
    with pytest.raises(ValueError, match="Unknown loss"):
        hr.Robust(loss="l1")  # pyright: ignore[reportArgumentType]
    with pytest.raises(ValueError, match="scale must be a positive number"):
        hr.Robust(scale=-1.0)
    with pytest.raises(ValueError, match="max_steps must be a positive integer"):
        hr.Bilateral(max_steps=0)
    with pytest.raises(ValueError, match="early_step_rtol must lie in"):
        hr.Robust(early_step_rtol=2.0)
    with pytest.raises(ValueError, match=r"floor must lie in \(0, 1\] or be None"):
        hr.Robust(floor=0.0)
    with pytest.raises(ValueError, match="scheme='one-sided' with boundary='free'"):
        hr.reconstruct_slopes(scene.gx, scene.gy, scheme="centred", method="robust")
    with pytest.raises(ValueError, match="scheme='one-sided' with boundary='free'"):
        hr.reconstruct_slopes(scene.gx, scene.gy, boundary="extrapolate", method="bilateral")
    with pytest.raises(ValueError, match="takes no boundary_heights"):
        hr.reconstruct_slopes(scene.gx, scene.gy, method="robust", boundary_heights=0.0)
    with pytest.raises(ValueError, match="takes no free_constants"):
        hr.reconstruct_slopes(scene.gx, scene.gy, method="robust", free_constants=[0.0])


def test_the_default_floor_falls_as_the_grid_grows():
    """A cut's leak grows with its length times the floor: by default the robust method's floor
    is 1e-4 up to 512 pixels a side and shrinks as 1/n beyond (n the longer side); the bilateral
    weights keep 1e-6 on every grid; a floor given is kept."""
    assert hr.Robust().weight_floor((14, 13)) == 1e-4
    assert hr.Robust().weight_floor((512, 300)) == 1e-4
    assert hr.Robust().weight_floor((700, 1024)) == pytest.approx(5e-5)
    assert hr.Bilateral().weight_floor((14, 13)) == hr.Bilateral().weight_floor((700, 1024)) == 1e-6
    assert hr.Robust(floor=1e-3).weight_floor((2048, 2048)) == 1e-3
    assert hr.Bilateral(floor=1e-3).weight_floor((2048, 2048)) == 1e-3


def test_the_default_early_tolerance_follows_the_preconditioner():
    """By default the early steps are solved to 1e-3 under the transform and to 3e-3 under
    multigrid; a tolerance given, or None (no early steps), is kept under either."""
    assert hr.Robust().early_tolerance(multigrid=False) == 1e-3
    assert hr.Bilateral().early_tolerance(multigrid=True) == 3e-3
    assert hr.Robust(early_step_rtol=1e-2).early_tolerance(multigrid=True) == 1e-2
    assert hr.Robust(early_step_rtol=None).early_tolerance(multigrid=False) is None
    with pytest.raises(ValueError, match="or be 'auto' or None"):
        hr.Robust(early_step_rtol="fast")


def test_float32_slopes_stay_float32_with_float64_enabled(x64):
    """With float64 enabled, float32 slopes are solved in float32 (the loop's state is not)."""
    scene = surfaces.ledge((16, 16))
    result = hr.reconstruct_slopes(scene.gx.astype(np.float32), scene.gy.astype(np.float32), method="bilateral")
    assert result.height.dtype == jnp.float32
    assert np.all(np.isfinite(np.asarray(result.height)))
