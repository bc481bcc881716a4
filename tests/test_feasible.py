"""Heights whose slopes lie in given intervals (`heightrecon._feasible`): the difference pairs
against the seed's ghost-cell differences (`conftest.ghost_gradient`, no code shared), the
relaxation against intervals a known height meets, a negative cycle reported, the cells' bounding
boxes against the cells the encoder draws (float64, and float32 against those), slopes read far
from their cells moved into the boxes first (float32 and float64), and `Consistent`'s last pass
re-encoding every pixel of rounded 8-bit maps that its ADMM loop leaves short, in float32, with
the same heights from an eager call (the pass a second compiled call) as under `jax.jit` (one
program)."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import eq1_normals, ghost_gradient

import heightrecon as hr
from heightrecon._cells import code_cells, reencodes
from heightrecon._feasible import (
    bounding_intervals,
    difference_constraints,
    feasible_heights,
    slope_intervals,
    within_intervals,
)
from heightrecon._gradient import gradient

RULES = [
    (scheme, boundary, y_axis)
    for scheme in ("one-sided", "centred")
    for boundary in ("wrap", "free", "duplicate", "extrapolate")
    for y_axis in ("down", "up")
]


@pytest.mark.parametrize(("scheme", "boundary", "y_axis"), RULES)
def test_every_slope_of_the_forward_model_is_a_multiple_of_its_pair(scheme, boundary, y_axis):
    disc = hr.Discretization(scheme, boundary, (3.0, 2.0), y_axis=y_axis)
    shape = (5, 6)
    h = np.random.default_rng(1).standard_normal(shape)
    p, q = ghost_gradient(h, scheme, boundary, (3.0, 2.0), y_axis, fill=True)
    slopes = np.concatenate([p.ravel(), q.ravel()])
    equation, a, b, c = difference_constraints(disc, shape, None)
    flat = h.ravel()
    np.testing.assert_allclose(c * (flat[a] - flat[b]), slopes[equation], rtol=0, atol=1e-12)
    # The slopes left out are the constants of a duplicated edge: 0 whatever the heights.
    left_out = np.setdiff1d(np.arange(slopes.size), equation)
    np.testing.assert_array_equal(slopes[left_out], 0.0)


@pytest.mark.parametrize(
    ("scheme", "boundary", "y_axis"),
    [
        ("one-sided", "wrap", "down"),
        ("one-sided", "free", "up"),
        ("centred", "duplicate", "down"),
        ("centred", "extrapolate", "up"),
    ],
)
def test_heights_are_moved_into_intervals_that_a_height_meets(scheme, boundary, y_axis):
    disc = hr.Discretization(scheme, boundary, 4.0, y_axis=y_axis)
    shape = (9, 11)
    rng = np.random.default_rng(2)
    truth = rng.standard_normal(shape)
    p, q = ghost_gradient(truth, scheme, boundary, (4.0, 4.0), y_axis, fill=True)
    with jax.enable_x64(True):
        slopes = jnp.concatenate([jnp.asarray(p).ravel(), jnp.asarray(q).ravel()])
        # Intervals around the truth's slopes, of random widths and off-centre.
        width = jnp.asarray(rng.uniform(0.05, 0.3, slopes.shape))
        below = jnp.asarray(rng.uniform(0, 1, slopes.shape)) * width
        low, high = slopes - below, slopes - below + width
        start = truth + 0.2 * rng.standard_normal(shape)
        moved, converged = within_intervals(jnp.asarray(start), low, high, disc, None, max_sweeps=500)
    p, q = ghost_gradient(np.asarray(moved), scheme, boundary, (4.0, 4.0), y_axis, fill=True)
    found = np.concatenate([p.ravel(), q.ravel()])
    assert bool(converged)
    equation = difference_constraints(disc, shape, None)[0]
    assert np.all(found[equation] >= np.asarray(low)[equation] - 1e-12)
    assert np.all(found[equation] <= np.asarray(high)[equation] + 1e-12)
    # A start that meets every interval already is left where it is.
    with jax.enable_x64(True):
        kept, converged = within_intervals(jnp.asarray(truth), low, high, disc, None, max_sweeps=500)
    assert bool(converged)
    np.testing.assert_array_equal(np.asarray(kept), truth)


def test_intervals_no_height_meets_are_a_negative_cycle_and_reported():
    # Around a wrapped row the differences sum to 0: every x slope in [0.1, 0.2] is a negative cycle.
    disc = hr.Discretization("one-sided", "wrap")
    shape = (4, 5)
    size = shape[0] * shape[1]
    low = jnp.concatenate([jnp.full(size, 0.1), jnp.full(size, -1.0)])
    high = jnp.concatenate([jnp.full(size, 0.2), jnp.full(size, 1.0)])
    _, converged = within_intervals(jnp.zeros(shape), low, high, disc, None, max_sweeps=200)
    assert not bool(converged)


@pytest.mark.parametrize(
    ("bits", "rounding", "left_handed"),
    [(8, "truncate", False), (8, "round", True), (16, "round", False), (16, "truncate", True)],
)
def test_a_cells_bounding_box_holds_the_slopes_the_encoder_gives_its_code(bits, rounding, left_handed):
    sign = -1.0 if left_handed else 1.0
    rng = np.random.default_rng(3)
    # Steep and near-level slopes; around each, a dense grid of slopes, a few cells wide.
    centres = np.concatenate([rng.uniform(-2, 2, (12, 2)), rng.uniform(-0.01, 0.01, (4, 2))])
    step = 4 / 2**bits * (1 + np.abs(centres).max(axis=1) ** 2)
    offsets = np.linspace(-1, 1, 121)
    p = centres[:, 0, None, None] + step[:, None, None] * offsets[None, :, None]
    q = centres[:, 1, None, None] + step[:, None, None] * offsets[None, None, :]
    p, q = np.broadcast_arrays(p, q)

    @functools.partial(jax.jit, static_argnums=1)  # one program, not one per operation
    def boxes(codes, dtype):
        return bounding_intervals(code_cells(codes, bits, rounding, dtype, 0.0), sign)

    with jax.enable_x64(True):
        codes = np.asarray(hr.encode(eq1_normals(p, q, sign), bits=bits, rounding=rounding))
        low, high = (np.asarray(x).reshape(2, *p.shape) for x in boxes(jnp.asarray(codes), jnp.float64))
    slack = 1e-12 * (1 + np.abs(np.stack([p, q])))
    assert np.all(low - slack <= np.stack([p, q])) and np.all(np.stack([p, q]) <= high + slack)
    # Exact: the sampled slopes of each centre's code span its box to within a few of the grid's
    # steps (a steep cell is a thin curved sliver, whose tips fall between the samples).
    for k in range(len(centres)):
        same = np.all(codes[k] == codes[k, 60, 60], axis=-1)
        for axis, values in enumerate((p[k], q[k])):
            width = high[axis][k, 60, 60] - low[axis][k, 60, 60]
            assert np.ptp(values[same]) <= width <= np.ptp(values[same]) + 5 * step[k] / 60
    if bits == 8:  # users' precision: the same boxes, to a hundredth of their width
        low32, high32 = (np.asarray(x).reshape(2, *p.shape) for x in boxes(jnp.asarray(codes), jnp.float32))
        assert low32.dtype == np.float32
        assert np.all(np.isfinite(low32)) and np.all(np.isfinite(high32))
        allowed = 0.01 * (high - low)
        assert np.all(np.abs(low32 - low) <= allowed) and np.all(np.abs(high32 - high) <= allowed)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_slopes_read_far_from_their_cells_are_moved_into_the_cells_boxes_first(dtype):
    # A periodic map's codes, and a start whose rows are offset from the truth's: its x slopes are
    # the truth's, its y slopes far off, so the slabs bent at them leave the x slopes no solution.
    disc = hr.Discretization("one-sided", "wrap", 4.0)
    y, x = np.mgrid[:6, :8]
    truth = 0.05 * np.sin(2 * np.pi * x / 8) + 0.03 * np.cos(2 * np.pi * y / 6)
    with jax.enable_x64(True):
        codes = hr.encode(hr.normals_from_height(jnp.asarray(truth), disc), rounding="round")

    @jax.jit  # one program, not one per operation
    def relax(start, codes):
        cells = code_cells(codes, 8, "round", dtype, 0.01, zero_ends=True)
        p, q = gradient(start, disc, fill=True)
        low, high = slope_intervals(p, q, cells, disc.normal_sign)
        _, read_there = within_intervals(start, low, high, disc, None, max_sweeps=100)
        moved, solved = feasible_heights(start, cells, disc, None, max_sweeps=100)
        return read_there, moved, solved, jnp.any(reencodes(start, codes, disc, 8, "round"))

    with jax.enable_x64(dtype == np.float64):
        start = jnp.asarray(truth + 0.2 * np.array([0, 1, 0, -1, 0, 1])[:, None], dtype)
        read_there, moved, solved, start_reencodes = relax(start, codes)
        assert moved.dtype == dtype
        again = np.asarray(hr.encode(hr.normals_from_height(moved, disc), rounding="round"))
        assert not bool(start_reencodes)
    assert not bool(read_there)
    assert bool(solved)
    np.testing.assert_array_equal(again, np.asarray(codes))


def _unit_range(h):
    return (h - h.min()) / (h.max() - h.min())


@pytest.mark.parametrize(
    ("surface", "scheme", "boundary"),
    [(hr.surfaces.cone, "centred", "extrapolate"), (hr.surfaces.sphere_cap, "one-sided", "wrap")],
)
def test_a_rounded_8_bit_map_re_encodes_at_every_pixel_in_float32(surface, scheme, boundary):
    truth = _unit_range(np.asarray(surface((40, 40)), np.float64))
    disc = hr.Discretization(scheme, boundary, 4.0, left_handed=True, y_axis="up")
    with jax.enable_x64(True):
        codes = np.asarray(hr.encode(hr.normals_from_height(truth, disc), rounding="round"))

    def share(method):
        result = hr.reconstruct(codes, disc, method, rounding="round")
        height = np.asarray(result.height)
        assert height.dtype == np.float32
        again = np.asarray(hr.encode(hr.normals_from_height(jnp.asarray(height), disc), rounding="round"))
        found = float(np.mean(np.all(again == codes, axis=-1)))
        assert float(result.reencoded) == pytest.approx(found)
        return found, float(hr.rmse_modulo_null_space(height, truth, disc))

    loop_only, loop_error = share(hr.Consistent(feasibility_sweeps=0, polish_sweeps=0))
    relaxed, relaxed_error = share(hr.Consistent())
    assert loop_only < 0.999  # the ADMM loop stops short after its 50 steps
    assert relaxed == 1.0
    assert relaxed_error <= 1.01 * loop_error
    # Eagerly the loop and the pass are two compiled calls, the second made because the first left
    # the map short; under jax.jit one program holds both, the pass behind a conditional.
    eager = hr.reconstruct(codes, disc, "consistent", rounding="round")
    traced = jax.jit(lambda c: hr.reconstruct(c, disc, "consistent", rounding="round"))(codes)
    assert float(traced.reencoded) == float(eager.reencoded) == 1.0
    np.testing.assert_allclose(np.asarray(traced.height), np.asarray(eager.height), rtol=0, atol=1e-6)
