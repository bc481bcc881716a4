"""The multigrid preconditioner of `CG` (`preconditioner="multigrid"`): its probed stencil against
the dense operator, its V-cycle symmetric positive definite, and solves preconditioned by it
against the dense least squares, with cut weights, masks and a prior."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import test_reweighted

import heightrecon as hr
from heightrecon import _multigrid as multigrid
from heightrecon._gradient import valid_mask
from heightrecon._objective import objective_operator

pytestmark = pytest.mark.usefixtures("x64")

#: One coarse level above the dense one (19 × 17 → 10 × 9).
SHAPE = (19, 17)


def _cut_weights(rng, shape):
    """Weights near 1, cut to 1e-4 along part of a column and a row (a cliff's weights)."""
    height, width = shape
    wp, wq = rng.uniform(0.5, 1.5, shape), rng.uniform(0.5, 1.5, shape)
    wp[: height // 2, width // 2] = 1e-4
    wq[2 * height // 3, : width // 3] = 1e-4
    return wp, wq


def _dense_operator(operator, shape):
    """The matrix of `operator`, column by column (its action on each unit vector)."""
    size = shape[0] * shape[1]
    columns = jax.jit(jax.vmap(operator))(jnp.eye(size).reshape(size, *shape))
    return np.asarray(columns).reshape(size, size).T


def _dense_solution(disc, p, q, wp, wq, mask, prior):
    """lstsq of ``[√W D; diag(√w)] h = [√W g; √w d]`` over the pixels inside `mask`: the rows of
    ``D`` whose samples are all inside, weighted (relative weights, as `reconstruct` takes them:
    divided by their mean over the pixels inside); the prior's rows (none without a prior)."""
    wp, wq = wp / np.mean(wp[mask]), wq / np.mean(wq[mask])
    matrix = np.asarray(hr.gradient_matrix(disc, SHAPE))
    valid_x, valid_y = valid_mask(disc, SHAPE, mask)
    rows = np.concatenate([valid_x.ravel(), valid_y.ravel()])
    weights = np.sqrt(np.concatenate([wp.ravel(), wq.ravel()])[rows])
    columns = mask.ravel()
    blocks = [weights[:, None] * matrix[rows][:, columns]]
    rhs = [weights * np.concatenate([p.ravel(), q.ravel()])[rows]]
    if prior is not None:
        depth, weight = prior
        blocks.append(np.diag(np.sqrt(weight.ravel()[columns])))
        rhs.append(np.sqrt(weight.ravel()[columns]) * depth.ravel()[columns])
    solution = np.full(SHAPE, np.nan)
    solution[mask] = np.linalg.lstsq(np.vstack(blocks), np.concatenate(rhs), rcond=None)[0]
    if prior is None:
        solution -= np.mean(solution[mask])  # the gauge: mean height 0 on the one region
    return solution


def test_the_probed_stencil_is_the_operator():
    # The extrapolating rule's edge rows repeat the difference next to them: a stencil the
    # weights alone do not give.
    disc = hr.Discretization("one-sided", "extrapolate", (2.0, 3.0))
    rng = np.random.default_rng(0)
    shape = (9, 11)
    mask = np.ones(shape, bool)
    mask[3:5, 4:7] = False
    weights = tuple(jnp.asarray(w) for w in _cut_weights(rng, shape))
    normal = objective_operator(disc, shape, mask=mask, weights=weights)
    prior = jnp.asarray(rng.uniform(0, 1, shape))

    def operator(h):
        return jnp.where(mask, normal(h) + prior * h, h)

    @jax.jit  # as the solves build it, traced: eagerly each small operation would compile on its own
    def matrix():
        stencil = multigrid.probed_stencil(operator, shape, jnp.float64, multigrid.FIVE_POINTS)
        return multigrid._dense(multigrid.Level.of(*multigrid.laplacian_parts(stencil)))

    np.testing.assert_allclose(np.asarray(matrix()), _dense_operator(operator, shape), atol=1e-12)


@pytest.mark.parametrize(("boundary", "y_axis"), [("free", "down"), ("extrapolate", "up")])
def test_the_conductances_read_off_the_tables_are_the_operator(boundary, y_axis):
    """The cycle CG builds without probing (`multigrid_cycle`): its finest level's matrix is the
    weighted normal operator's, applied column by column, with a mask (the identity outside),
    per-equation weights, a prior, both boundaries (the extrapolating rule's edge rows repeat
    the difference beside them) and y up the image (the tables reversed)."""
    from heightrecon._problem import Problem, StaticMask
    from heightrecon._solvers.cg import multigrid_cycle

    disc = hr.Discretization("one-sided", boundary, (2.0, 3.0), y_axis=y_axis)
    rng = np.random.default_rng(3)
    mask = np.ones(SHAPE, bool)
    mask[3:7, 4:9] = False
    weights = tuple(jnp.asarray(w) for w in _cut_weights(rng, SHAPE))
    prior = jnp.asarray(rng.uniform(0, 1, SHAPE))
    normal = objective_operator(disc, SHAPE, mask=mask, weights=weights)

    def operator(h):
        return jnp.where(mask, normal(h) + prior * h, h)

    zeros = jnp.zeros(SHAPE)
    problem = Problem(zeros, zeros, *weights, None, StaticMask(mask), 0.0, disc, prior_depth=zeros, prior_weight=prior)
    gauge = (jnp.ones((1, *SHAPE)), jnp.asarray([1.0]))
    finest = jax.jit(lambda: multigrid._dense(multigrid_cycle(problem, operator, gauge=gauge).levels[0]))()
    dense = _dense_operator(operator, SHAPE)
    np.testing.assert_allclose(np.asarray(finest), dense, atol=1e-12 * np.abs(dense).max())


def test_the_v_cycle_is_symmetric_positive_definite():
    disc = hr.Discretization("one-sided", "free", 1.0)
    rng = np.random.default_rng(1)
    shape = (17, 19)  # one level above the dense one (9 × 10)
    weights = tuple(jnp.asarray(w) for w in _cut_weights(rng, shape))
    operator = objective_operator(disc, shape, weights=weights)
    size = shape[0] * shape[1]
    cycle = eqx.filter_jit(multigrid.VCycle.build)(
        operator, shape, jnp.float64, gauge=(jnp.ones((1, *shape)), jnp.asarray([1.0 / size]))
    )
    assert len(cycle.levels) == 1
    m = _dense_operator(cycle, shape)
    np.testing.assert_allclose(m, m.T, atol=1e-12 * np.abs(m).max())
    assert np.linalg.eigvalsh((m + m.T) / 2).min() > 0


@pytest.mark.parametrize("case", ["masked", "prior"])
def test_a_multigrid_solve_is_the_dense_least_squares(case):
    disc = hr.Discretization("one-sided", "free", 1.0)
    rng = np.random.default_rng(2)
    p, q = rng.normal(size=SHAPE), rng.normal(size=SHAPE)
    mask = np.ones(SHAPE, bool)
    if case == "masked":
        mask[6:11, 4:9] = False
    prior = None
    if case == "prior":
        prior = (rng.normal(size=SHAPE), np.where(rng.uniform(size=SHAPE) < 0.05, 1.0, 0.0))
    weights, _ = _cut_weights(rng, SHAPE)  # per pixel, so each cut reaches both axes' equations
    result = hr.reconstruct_slopes(
        p,
        q,
        "one-sided",
        method=hr.CG(preconditioner="multigrid"),
        mask=mask if case == "masked" else None,
        weights=weights,
        prior=prior,
    )
    reference = _dense_solution(disc, p, q, weights, weights, mask, prior)
    np.testing.assert_allclose(np.where(mask, result.height, np.nan), reference, atol=1e-8)
    assert bool(result.converged)
    assert int(result.iterations) <= 30


def test_the_reweighted_iterations_are_those_of_a_sparse_implementation():
    """`Robust` with the multigrid preconditioner: ``max_steps + 2`` weighted solves of the
    sparse model (`test_reweighted`), on a grid with a coarse level (float64, 20×17, a ledge)."""
    scene = hr.surfaces.ledge((20, 17), jump=3.0)
    cg = hr.CG(throw=False, preconditioner="multigrid")
    method = hr.Robust(least_squares=cg, max_steps=3, step_rtol=1e-13, early_step_rtol=None, rtol=1e-14)
    expected = test_reweighted._sparse_reweighting(scene.gx, scene.gy, test_reweighted._cauchy(0.2), 5)
    height = np.asarray(hr.reconstruct_slopes(scene.gx, scene.gy, method=method).height)
    assert np.max(np.abs((height - height.mean()) - expected)) < 1e-8 * np.ptp(expected)


def test_auto_takes_multigrid_for_large_weighted_one_sided_solves():
    from heightrecon._problem import Problem
    from heightrecon._solvers.cg import MULTIGRID_PIXELS

    def problem(side, boundary="free", weighted=True):
        zeros = jnp.zeros((side, side))
        weights = jnp.ones((side, side)) if weighted else None
        disc = hr.Discretization("one-sided", boundary, 1.0)
        return Problem(zeros, zeros, weights, weights, None, None, 0.0, disc)

    auto = hr.Robust().least_squares
    assert auto.preconditioner == "auto"
    side = int(np.sqrt(MULTIGRID_PIXELS))
    assert auto.uses_multigrid(problem(side))
    assert not auto.uses_multigrid(problem(side // 2))  # a small grid: the transform
    assert not auto.uses_multigrid(problem(side, weighted=False))  # uniform weights: the transform
    assert not auto.uses_multigrid(problem(side, boundary="wrap"))  # not served: the transform
    assert hr.CG(preconditioner="multigrid").uses_multigrid(problem(16))
    assert not hr.CG().uses_multigrid(problem(side))


@pytest.mark.parametrize(
    ("scheme", "boundary", "regularization", "words"),
    [
        ("one-sided", "wrap", None, "without wrap-around"),
        ("centred", "free", None, "one-sided differences"),
        ("one-sided", "free", 1e-3, "no curvature regularizer"),
    ],
)
def test_problems_it_does_not_serve_are_refused(scheme, boundary, regularization, words):
    disc = hr.Discretization(scheme, boundary, 1.0)
    normals = hr.normals_from_height(np.zeros((16, 16)), disc)
    with pytest.raises(ValueError, match=words):
        hr.reconstruct(normals, disc, hr.CG(preconditioner="multigrid", regularization=regularization))
    with pytest.raises(ValueError, match="Unknown preconditioner"):
        hr.CG(preconditioner="jacobi")  # pyright: ignore[reportArgumentType]


def _interpolation_matrix(east: np.ndarray, south: np.ndarray) -> np.ndarray:
    """``P`` from its definition (`multigrid.Level`), point by point: a coarse point is the fine
    point of even row and column; a point between two of them is their mean weighted by its
    conductances to them; a point between four, the mean of its four neighbours (each between
    two) weighted by its conductances to them. A neighbour beyond the grid has conductance 0."""
    height, width = east.shape
    coarse_width = (width + 1) // 2
    coarse_size = ((height + 1) // 2) * coarse_width

    def conductance(i0, j0, i1, j1):
        if not (0 <= i1 < height and 0 <= j1 < width):
            return 0.0
        if i0 == i1:
            return float(east[i0, min(j0, j1)])
        return float(south[min(i0, i1), j0])

    rows: dict[tuple[int, int], np.ndarray] = {}
    for parity in ((0, 0), (0, 1), (1, 0), (1, 1)):
        for i in range(parity[0], height, 2):
            for j in range(parity[1], width, 2):
                row = np.zeros(coarse_size)
                if parity == (0, 0):
                    row[(i // 2) * coarse_width + j // 2] = 1
                else:
                    if parity == (0, 1):
                        neighbours = [(i, j - 1), (i, j + 1)]
                    elif parity == (1, 0):
                        neighbours = [(i - 1, j), (i + 1, j)]
                    else:
                        neighbours = [(i, j - 1), (i, j + 1), (i - 1, j), (i + 1, j)]
                    weights = np.array([conductance(i, j, a, b) for a, b in neighbours])
                    if weights.sum() > 0:
                        for (a, b), w in zip(neighbours, weights / weights.sum(), strict=True):
                            if w > 0:
                                row += w * rows[(a, b)]
                rows[(i, j)] = row
    return np.stack([rows[(i, j)] for i in range(height) for j in range(width)])


@pytest.mark.parametrize("shape", [(8, 7), (7, 8), (6, 6), (5, 9)])
def test_the_interpolation_is_its_definition_and_the_restriction_its_transpose(shape):
    """`Level.prolong` against ``P`` built point by point from its definition, on grids of even
    and odd sides, with a cut; `Level.restrict` against ``Pᵀ``, on a batch of grids."""
    rng = np.random.default_rng(7)
    height, width = shape
    east, south = rng.uniform(0.2, 1.0, shape), rng.uniform(0.2, 1.0, shape)
    east[:, -1], south[-1, :] = 0, 0
    east[1, : width // 2] = 1e-4  # a cut
    level = eqx.filter_jit(multigrid.Level.of)(jnp.asarray(east), jnp.asarray(south), None)
    coarse_height, coarse_width = level.coarse_shape
    size = coarse_height * coarse_width
    columns = eqx.filter_jit(multigrid.Level.prolong)(level, jnp.eye(size).reshape(size, coarse_height, coarse_width))
    prolonged = np.asarray(columns).reshape(size, height * width).T
    expected = _interpolation_matrix(east, south)
    np.testing.assert_allclose(prolonged, expected, rtol=1e-12, atol=1e-15)
    fine = rng.standard_normal((3, height, width))
    restricted = np.asarray(eqx.filter_jit(multigrid.Level.restrict)(level, jnp.asarray(fine))).reshape(3, size)
    np.testing.assert_allclose(restricted, fine.reshape(3, -1) @ expected, rtol=1e-12, atol=1e-13)
