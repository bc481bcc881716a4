"""The reweighted methods in float32, as users run them: depth jumps kept, smooth surfaces no
worse than least squares, masks, and normal maps read as samples at the pixels."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import heightrecon as hr
from heightrecon import surfaces


def _made(estimate, truth, mask=None) -> float:
    """Mean absolute depth error after the best (median) offset."""
    d = np.asarray(estimate, np.float64) - truth
    d = d if mask is None else d[mask]
    return float(np.mean(np.abs(d - np.median(d))))


def _jump(estimate, scene) -> float:
    r0, c0, r1, c1 = scene.across
    e = np.asarray(estimate, np.float64)
    return float(np.median(e[r1, c1] - e[r0, c0]) - np.median(scene.height[r1, c1] - scene.height[r0, c0]))


def _noisy(scene, noise: float, seed: int = 0):
    rng = np.random.default_rng(seed)
    gx = scene.gx + noise * rng.standard_normal(scene.gx.shape)
    gy = scene.gy + noise * rng.standard_normal(scene.gy.shape)
    if scene.mask is not None:  # outside the mask the slopes are unknown
        gx, gy = np.where(scene.mask, gx, np.nan), np.where(scene.mask, gy, np.nan)
    return gx.astype(np.float32), gy.astype(np.float32)


@pytest.mark.parametrize("noise", [0.0, 0.05])
def test_a_jump_is_kept_in_float32(noise):
    """On a ledge whose cliff the surface connects around (96², float32, slope noise 0 and 0.05):
    the robust method's error is at most 0.2 of least squares' and the jump within 5 % (measured
    0.03–0.05 and 1–3 %), where least squares loses nearly all of it."""
    scene = surfaces.ledge((96, 96))
    gx, gy = _noisy(scene, noise)
    plain = hr.reconstruct_slopes(gx, gy)
    kept = hr.reconstruct_slopes(gx, gy, method="robust")
    assert kept.height.dtype == jnp.float32
    assert bool(kept.converged)
    assert _made(kept.height, scene.height) <= 0.2 * _made(plain.height, scene.height)
    assert abs(_jump(kept.height, scene)) <= 0.05 * scene.jump
    assert abs(_jump(plain.height, scene)) > 0.5 * scene.jump


def test_the_bilateral_weights_keep_a_clean_ledge():
    """The bilateral weights with their defaults on the clean ledge (192², float32): at most 0.2
    of least squares' error, and at most a quarter of its jump error (least squares smooths 95 % of
    the jump away).

    Where this method ends turns on the last bits of its arithmetic: over eight draws of the
    ledge's slopes, each moved by about 16 units in the last place (`Bilateral`'s docstring,
    `benchmarks/rounding_sensitivity.py`), it gave 0.013 to 0.159 of least squares' error and a
    jump error of 0.4 % to 11.6 %, four of them stopped at `max_steps`; on these very slopes, 0.5 %
    with the default compiler settings and 10.8 % (in 86 steps, converged) with XLA's code split
    otherwise. So the bounds are ones every draw meets, and neither the jump error of one bit
    pattern nor its convergence is asserted."""
    scene = surfaces.ledge((192, 192))
    gx, gy = _noisy(scene, 0.0)
    plain = hr.reconstruct_slopes(gx, gy)
    kept = hr.reconstruct_slopes(gx, gy, method="bilateral")
    assert _made(kept.height, scene.height) <= 0.2 * _made(plain.height, scene.height)
    assert abs(_jump(kept.height, scene)) <= 0.25 * abs(_jump(plain.height, scene))


def test_a_masked_spiral_keeps_its_jump():
    """A spiral ramp around a masked hole (80², float32): NaN outside the mask, and the error at
    most 0.2 of least squares' (measured 0.07)."""
    scene = surfaces.spiral((80, 80))
    gx, gy = _noisy(scene, 0.0)
    plain = hr.reconstruct_slopes(gx, gy, mask=scene.mask)
    kept = hr.reconstruct_slopes(gx, gy, mask=scene.mask, method=hr.Robust())
    height = np.asarray(kept.height)
    assert np.all(np.isnan(height[~scene.mask])) and np.all(np.isfinite(height[scene.mask]))
    assert _made(height, scene.height, scene.mask) <= 0.2 * _made(plain.height, scene.height, scene.mask)


@pytest.mark.parametrize("method", ["robust", "bilateral"])
def test_a_smooth_noisy_surface_is_no_worse_than_least_squares(method):
    """Without a jump (the hill alone, 96², float32, slope noise 0.05) each method is within 1.06×
    of least squares (measured: robust 1.00, bilateral 1.05)."""
    scene = surfaces.ledge((96, 96), jump=0.0)
    gx, gy = _noisy(scene, 0.05, seed=1)
    plain = _made(hr.reconstruct_slopes(gx, gy).height, scene.height)
    assert _made(hr.reconstruct_slopes(gx, gy, method=method).height, scene.height) <= 1.06 * plain


def test_normal_maps_are_read_as_samples_at_the_pixels():
    """`reconstruct` of the normals of the slopes (one-sided, free) gives the heights
    `reconstruct_slopes` gives from the slopes themselves, mask included: the method reads the
    slopes at both pixels of a difference, whatever the rule assigns them to."""
    scene = surfaces.spiral((40, 36))
    disc = hr.Discretization("one-sided", "free", 1.0)
    gx, gy = np.where(scene.mask, scene.gx, 0.0), np.where(scene.mask, scene.gy, 0.0)
    normals = hr.normals_from_slopes(jnp.asarray(gx), jnp.asarray(gy), disc)
    from_map = hr.reconstruct(normals, disc, "robust", mask=scene.mask).height
    from_slopes = hr.reconstruct_slopes(gx, gy, method="robust", mask=scene.mask).height
    inside = scene.mask
    assert np.max(np.abs(np.asarray(from_map)[inside] - np.asarray(from_slopes)[inside])) < 1e-4 * scene.jump


def test_a_sparse_prior_gives_the_heights_themselves():
    """A depth prior at 1 % of the pixels enters every reweighting step: the robust method's
    heights, offset included (no constant removed), are those of the ledge to within 1 % of the
    jump on average (float32, 96²; 0.4 % measured, least squares with the same prior 16 %)."""
    scene = surfaces.ledge((96, 96))
    gx, gy = _noisy(scene, 0.0)
    known = np.random.default_rng(3).uniform(size=scene.height.shape) < 0.01
    depth = np.where(known, scene.height + 10.0, np.nan)
    result = hr.reconstruct_slopes(gx, gy, method="robust", prior=(depth, np.where(known, 1e-3, 0.0)))
    assert "depth prior" in result.gauge
    assert float(np.mean(np.abs(np.asarray(result.height, np.float64) - (scene.height + 10.0)))) < 0.01 * scene.jump


def test_a_batch_under_vmap_is_solved_map_by_map():
    """``jax.vmap`` over two maps that take different numbers of steps (a ledge and a spiral,
    24², float32): the loop runs until both are done, and the one done first is left as it ended.
    Each map's heights, steps and convergence in the mixed batch are those it gets in a batch of
    its own (the same compiled program, so the same arithmetic, bit for bit), where the loop stops
    with it.

    The single unbatched call is a different program, and its rounding differs: this method's
    reweighting moves the heights of these maps by up to 2e-3 of the largest, and the spiral's
    steps by one, when only the compiler's code splitting changes (even in float64), so the
    batch is compared with it only to within 1e-2 of the largest height."""
    scenes = surfaces.ledge((24, 24)), surfaces.spiral((24, 24))
    gx = jnp.stack([jnp.asarray(s.gx, jnp.float32) for s in scenes])
    gy = jnp.stack([jnp.asarray(s.gy, jnp.float32) for s in scenes])

    def robust(gx, gy):
        return hr.reconstruct_slopes(gx, gy, method="robust")

    batched = jax.vmap(robust)(gx, gy)
    alone = [jax.vmap(robust)(jnp.stack([gx[i]] * 2), jnp.stack([gy[i]] * 2)) for i in range(2)]
    assert int(batched.iterations[0]) != int(batched.iterations[1])
    for i, own in enumerate(alone):
        assert int(batched.iterations[i]) == int(own.iterations[i])
        assert bool(batched.converged[i]) and bool(own.converged[i])
        np.testing.assert_array_equal(np.asarray(batched.height[i]), np.asarray(own.height[i]))
        single = np.asarray(robust(gx[i], gy[i]).height)
        scale = float(np.max(np.abs(single)))
        assert float(np.max(np.abs(np.asarray(batched.height[i]) - single))) <= 1e-2 * scale
    # The stack without vmap is refused in the method's own name (once as "method 'cg'").
    with pytest.raises(ValueError, match=r"method 'robust' solves one map at a time .* Use jax.vmap"):
        robust(gx, gy)


def test_a_float32_call_after_a_float64_one_of_the_same_size():
    """A float64 call (``jax_enable_x64``) leaves nothing a float32 one on the same grid trips on:
    the loop's index tables are its own int32 copies, not the cached stencil's (which JAX converts
    once, in the mode of their first use; before, the float32 call failed to lower)."""
    scene = surfaces.ledge((11, 11), jump=3.0)
    with jax.enable_x64(True):
        hr.reconstruct_slopes(scene.gx, scene.gy, method="robust")
    gx, gy = scene.gx.astype(np.float32), scene.gy.astype(np.float32)
    assert hr.reconstruct_slopes(gx, gy, method="robust").height.dtype == jnp.float32
