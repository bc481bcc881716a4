"""Single-height moves (`heightrecon._polish`): the tables and classes against the slopes a height
moves in the seed's ghost-cell differences (`conftest.ghost_gradient`, no code shared), the
moves against re-encoding through the forward model (float32 and float64, with a mask), and
`Consistent` giving back every byte of a map whose last pass stops short, and of a Sobel map,
whose operator has no pass (float32 and float64)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import disk_mask, ghost_gradient

import heightrecon as hr
from heightrecon._cells import code_cells, counted_pixels
from heightrecon._polish import height_classes, polish
from heightrecon._problem import Problem
from heightrecon._solvers import consistent as consistent_module


def _moved_by_each_height(scheme, boundary, y_axis, shape):
    """Each height's change of the flat ``(p, q)`` slopes per unit of it (exact: they are linear),
    in the ghost-cell differences, or for a smoothed operator in the forward model (tested against
    `scipy.ndimage` in `test_operators_other_tools`), in float64."""
    disc = hr.Discretization(scheme, boundary, (3.0, 2.0), y_axis=y_axis)

    def slopes(h):
        if scheme in ("one-sided", "centred"):
            return ghost_gradient(h, scheme, boundary, (3.0, 2.0), y_axis, fill=True)
        with jax.enable_x64(True):
            return tuple(np.asarray(x) for x in hr.height_gradient(jnp.asarray(h), disc))

    base = np.random.default_rng(0).standard_normal(shape)
    p0, q0 = slopes(base)
    changes = []
    for v in range(base.size):
        h = base.copy()
        h.flat[v] += 1.0
        p, q = slopes(h)
        change = np.concatenate([(p - p0).ravel(), (q - q0).ravel()])
        changes.append(np.where(np.abs(change) > 1e-9, change, 0.0))
    return np.array(changes)


@pytest.mark.parametrize("scheme", ["one-sided", "centred", "sobel", "scharr", "prewitt"])
@pytest.mark.parametrize("boundary", ["wrap", "free", "duplicate", "extrapolate"])
@pytest.mark.parametrize(("shape", "y_axis"), [((7, 6), "down"), ((5, 9), "up"), ((8, 8), "down")])
def test_the_tables_are_the_forward_models_and_no_pixel_reads_two_heights_of_a_class(scheme, boundary, shape, y_axis):
    disc = hr.Discretization(scheme, boundary, (3.0, 2.0), y_axis=y_axis)
    classes = height_classes(disc, shape)
    size = shape[0] * shape[1]
    changes = _moved_by_each_height(scheme, boundary, y_axis, shape)
    # The equations table: every slope a height moves, by the amount it moves it.
    table = np.zeros_like(changes)
    for v in range(size):
        np.add.at(table[v], classes.equations[v], classes.coefficients[v])
    np.testing.assert_allclose(table, changes, rtol=0, atol=1e-12)
    assert (classes.coefficients != 0).sum() == (changes != 0).sum()  # each slope once in a row
    # The pixels whose codes read each height: those whose p or q it moves.
    readers = [set(np.flatnonzero((changes[v, :size] != 0) | (changes[v, size:] != 0)).tolist()) for v in range(size)]
    assert [set(row[row < size].tolist()) for row in classes.readers] == readers
    for k in range(classes.classes):
        read = [p for v in np.flatnonzero(classes.colour == k) for p in readers[v]]
        assert len(read) == len(set(read))
    # Each pixel's member of each class: the one height of the class that it reads, if any.
    for p in range(size):
        read_by_p = {v for v in range(size) if p in readers[v]}
        members = classes.member[p][classes.member[p] < size]
        assert set(members.tolist()) == read_by_p
        assert all(classes.colour[v] == k for k, v in enumerate(classes.member[p]) if v < size)
    # A smoothed operator's heights clash within two samples: 25 classes at most, on tiny wrapped
    # grids where the seams join every height to most others (9–14 on the larger maps measured).
    assert classes.classes <= {"one-sided": 5, "centred": 8}.get(scheme, 25)


def _map(dtype, shape=(12, 10)):
    disc = hr.Discretization("one-sided", "wrap", 4.0, left_handed=True)
    y, x = np.mgrid[: shape[0], : shape[1]]
    truth = 0.04 * np.sin(2 * np.pi * x / shape[1]) * np.cos(2 * np.pi * y / shape[0])
    with jax.enable_x64(True):
        codes = hr.encode(hr.normals_from_height(jnp.asarray(truth), disc), rounding="round")
    return disc, truth, np.asarray(codes)


def _given_back(h, codes, disc):
    """Where heights `h` re-encode to `codes`, through the forward model in `h`'s precision."""
    with jax.enable_x64(h.dtype == np.float64):
        again = np.asarray(hr.encode(hr.normals_from_height(jnp.asarray(h), disc), rounding="round"))
    return np.all(again == codes, axis=-1)


def _moved(start, codes, disc, mask, max_sweeps):
    """`polish` of `start` in its precision, with its cells, in one compiled program."""

    @jax.jit
    def run(start, codes):
        cells = code_cells(codes, 8, "round", start.dtype, 1e-3, zero_ends=True)
        return polish(start, codes, cells, disc, mask, 8, "round", max_sweeps=max_sweeps)

    with jax.enable_x64(start.dtype == np.float64):
        moved = np.asarray(run(jnp.asarray(start), jnp.asarray(codes)))
    assert moved.dtype == start.dtype
    return moved


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_isolated_heights_moved_off_are_moved_back_into_their_codes(dtype):
    disc, truth, codes = _map(dtype)
    start = truth.copy()
    start[2, 3] += 0.01  # several code steps of the slopes of its three pixels
    start[7, 6] -= 0.008
    start = start.astype(dtype)
    moved = _moved(start, codes, disc, None, max_sweeps=5)
    assert _given_back(start, codes, disc).sum() <= codes.shape[0] * codes.shape[1] - 6
    assert _given_back(moved, codes, disc).all()
    # Only the two heights moved off are moved.
    changed = np.argwhere(moved != start)
    assert {tuple(c) for c in changed.tolist()} <= {(2, 3), (7, 6)}


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_moves_never_give_back_fewer_codes_and_keep_heights_outside_a_mask(dtype):
    disc, truth, codes = _map(dtype, (16, 16))
    rng = np.random.default_rng(3)
    start = truth + 0.004 * rng.standard_normal(truth.shape)
    mask = disk_mask(truth.shape, 6.5)
    start[~mask] = 0.0
    counted = counted_pixels(disc, truth.shape, mask)
    assert counted is not None
    start = start.astype(dtype)
    moved = _moved(start, codes, disc, mask, max_sweeps=10)
    before = _given_back(start, codes, disc)
    after = _given_back(moved, codes, disc)
    assert (after & counted).sum() > (before & counted).sum()
    np.testing.assert_array_equal(moved[~mask], 0.0)


def test_consistent_gives_back_every_byte_where_its_last_pass_stops_short():
    truth = np.asarray(hr.surfaces.sphere_cap((40, 40)), np.float64)
    truth = (truth - truth.min()) / (truth.max() - truth.min())
    disc = hr.Discretization("centred", "free", 4.0, left_handed=True, y_axis="up")
    with jax.enable_x64(True):
        codes = np.asarray(hr.encode(hr.normals_from_height(truth, disc)))

    def run(method):
        result = hr.reconstruct(codes, disc, method)
        height = np.asarray(result.height)
        assert height.dtype == np.float32
        again = np.asarray(hr.encode(hr.normals_from_height(jnp.asarray(height), disc)))
        found = float(np.mean(np.all(again == codes, axis=-1)))
        assert float(result.reencoded) == pytest.approx(found)
        return found, float(hr.rmse_modulo_null_space(height, truth, disc))

    # Every pixel asked for, in few steps: the loop and the last pass stop short of some.
    without, error_without = run(hr.Consistent(fraction=1.0, max_steps=10, polish_sweeps=0))
    found, error = run(hr.Consistent(fraction=1.0, max_steps=10))
    assert without < 0.99
    assert found == 1.0
    assert error <= 1.01 * error_without
    # Eagerly the loop, the pass and the moves are three compiled calls, each made because the one
    # before left the map short; under jax.jit one program holds them, behind conditionals.
    method = hr.Consistent(fraction=1.0, max_steps=10)
    eager = hr.reconstruct(codes, disc, method)
    traced = jax.jit(lambda c: hr.reconstruct(c, disc, method))(codes)
    assert float(traced.reencoded) == float(eager.reencoded) == 1.0
    np.testing.assert_allclose(np.asarray(traced.height), np.asarray(eager.height), rtol=0, atol=1e-6)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_consistent_moves_the_heights_of_a_smoothed_operators_map_to_every_byte(dtype):
    # Sobel's operator has no last pass (its slopes read six heights): the moves follow the loop.
    # In float64 too the loop leaves this map short, so the moves run in both precisions.
    truth = np.asarray(hr.surfaces.sphere_cap((40, 40)), np.float64)
    truth = (truth - truth.min()) / (truth.max() - truth.min())
    disc = hr.Discretization("sobel", "wrap", 4.0, left_handed=True, y_axis="up")
    with jax.enable_x64(True):
        codes = np.asarray(hr.encode(hr.normals_from_height(truth, disc), rounding="round"))

    def run(method):
        with jax.enable_x64(dtype == np.float64):  # re-encoded in the precision the user runs
            result = hr.reconstruct(codes, disc, method, rounding="round")
            height = np.asarray(result.height)
            again = np.asarray(hr.encode(hr.normals_from_height(jnp.asarray(height), disc), rounding="round"))
        assert height.dtype == dtype
        found = float(np.mean(np.all(again == codes, axis=-1)))
        assert float(result.reencoded) == pytest.approx(found)
        return found, float(hr.rmse_modulo_null_space(height, truth, disc))

    without, error_without = run(hr.Consistent(max_steps=10, polish_sweeps=0))
    found, error = run(hr.Consistent(max_steps=10))
    assert without < 0.99
    assert found == 1.0
    assert error <= 1.01 * error_without


@pytest.mark.parametrize(
    ("scheme", "size", "limit", "moves"),
    [
        ("centred", 40, 40 * 40, True),
        ("centred", 40, 40 * 40 - 1, False),
        ("sobel", 40, 40 * 40, True),
        ("spectral", 40, 10**9, False),
    ],
)
def test_the_moves_run_on_local_operators_up_to_the_size_limit(monkeypatch, scheme, size, limit, moves):
    disc = hr.Discretization(scheme, "wrap", 4.0)
    outline = Problem.outline((size, size), jnp.float32, disc, storage=(8, "round"))
    monkeypatch.setattr(consistent_module, "POLISH_PIXELS", limit)
    assert hr.Consistent()._polishes(outline) is moves
    assert hr.Consistent(polish_sweeps=0)._polishes(outline) is False
