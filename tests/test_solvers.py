"""Least squares (FFT, DCT, CG) against a dense `numpy.linalg.lstsq` of the same objective, exact
recovery of noise-free heights, method selection, solver status, dtypes, 8-bit robustness and the
errors on bad input.

The dense reference solves ``min Σ w |D h − g|² + λ R(h)`` with ``D`` the seed's gradient written
from the ghost samples of Eq 7–11 (`conftest.ghost_matrix`) and ``R`` the squared second
differences written here from their definition. Its minimum-norm solution is the library's gauge
(mean 0 on each connected component of the objective's null space); without the regularizer,
centred differences leave checkerboards in that null space, of which the library returns the
least curved (`least_curvature`), unless they are Fourier modes (wrap-around, no mask). Which equations a mask keeps
is decided here from the matrices alone: a row counts iff all its non-zero columns lie inside the
mask.
"""

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import ghost_matrix

import heightrecon as hr
from heightrecon import surfaces
from heightrecon._spectral import SeparableInverse, fourier_solve, fourier_solve_with_phase_sums, scale_in_place

pytestmark = pytest.mark.usefixtures("x64")

LAMBDA = 0.3  # a regularization weight well away from 0, so R matters in every comparison
TOL = 1e-8


# --------------------------------------------------------------------------------------------
# The dense reference
# --------------------------------------------------------------------------------------------


def second_difference_matrix(n: int, periodic: bool) -> np.ndarray:
    """Rows ``h[i-1] - 2 h[i] + h[i+1]``: every ``i`` (indices mod n) when periodic, else the
    interior ``1 <= i <= n-2`` only."""
    centres = range(n) if periodic else range(1, n - 1)
    rows = []
    for i in centres:
        row = np.zeros(n)
        row[(i - 1) % n] += 1
        row[i] -= 2
        row[(i + 1) % n] += 1
        rows.append(row)
    return np.array(rows).reshape(-1, n)


def curvature_reference(disc, shape) -> np.ndarray:
    """``R(h) = Σ`` squared second differences along rows and along columns, as a dense matrix
    on ``h.ravel()`` (periodic under wrap-around)."""
    height, width = shape
    periodic = disc.boundary == "wrap"
    along_rows = np.kron(np.eye(height), second_difference_matrix(width, periodic))
    along_columns = np.kron(second_difference_matrix(height, periodic), np.eye(width))
    return np.vstack([along_rows, along_columns])


def rows_inside(matrix: np.ndarray, inside: np.ndarray) -> np.ndarray:
    """A row counts iff every column it touches is a pixel inside the mask."""
    touches = matrix != 0
    return ~np.any(touches & ~inside.ravel()[None, :], axis=1)


def reference_slopes(normals, disc):
    """Eq 4/6 solved for the slopes: ``p = ∓N0/N2``, ``q = ∓N1/N2`` (minus sign right-handed)."""
    n = np.asarray(normals, dtype=np.float64)
    sign = 1.0 if disc.left_handed else -1.0
    return sign * n[..., 0] / n[..., 2], sign * n[..., 1] / n[..., 2]


def dense_solution(disc, shape, normals, lam, mask=None, weights=None):
    """Minimum-norm minimizer of ``Σ w |D h − g|² + λ R(h)`` over the pixels inside `mask`
    (zero outside), the weights relative as `reconstruct` takes them: divided by their mean over
    the pixels inside."""
    size = shape[0] * shape[1]
    inside = np.ones(shape, bool) if mask is None else np.asarray(mask, bool)
    d = ghost_matrix(disc.scheme, disc.boundary, disc.scale, disc.y_axis, shape)
    p, q = reference_slopes(normals, disc)
    g = np.concatenate([p.ravel(), q.ravel()])
    w = np.ones(size) if weights is None else np.asarray(weights, np.float64).ravel()
    w = w / np.mean(w[inside.ravel()])
    w = np.concatenate([w, w]) * rows_inside(d, inside)
    blocks, rhs = [np.sqrt(w)[:, None] * d], [np.sqrt(w) * g]
    if lam:
        r = curvature_reference(disc, shape)
        r = r[rows_inside(r, inside)]
        blocks.append(np.sqrt(lam) * r)
        rhs.append(np.zeros(r.shape[0]))
    a, b = np.vstack(blocks), np.concatenate(rhs)
    keep = inside.ravel()
    h = np.zeros(size)
    h[keep] = np.linalg.lstsq(a[:, keep], b, rcond=None)[0]
    if not lam and disc.scheme == "centred" and (mask is not None or disc.boundary != "wrap"):
        r = curvature_reference(disc, shape)
        h[keep] = least_curvature(a[:, keep], r[rows_inside(r, inside)][:, keep], h[keep])
    return h.reshape(shape)


def _null_basis(matrix: np.ndarray) -> np.ndarray:
    """An orthonormal basis of the null space of `matrix`, by its SVD, as columns."""
    _, singular, vt = np.linalg.svd(matrix)
    rank = int(np.sum(singular > 1e-9 * singular[0]))
    return vt[rank:].T


def _pinv_solve(matrix: np.ndarray, rhs: np.ndarray, scale: float) -> np.ndarray:
    """The minimum-norm least-squares solution, singular values below ``1e-9 · scale`` dropped
    (`matrix` may be a product whose every singular value is rounding)."""
    u, singular, vt = np.linalg.svd(matrix, full_matrices=False)
    keep = singular > 1e-9 * scale
    return vt[keep].T @ ((u[:, keep].T @ rhs) / singular[keep])


def least_curvature(a: np.ndarray, r: np.ndarray, h: np.ndarray) -> np.ndarray:
    """The least-squares solution of ``a`` with the least curvature ``‖r h‖`` among all of them,
    and of those the one of least norm: `h`, any least-squares solution, moved in the null space
    of ``a`` (the λ → 0 limit of the regularized problem, which `reconstruct` returns for float
    maps whose centred checkerboards are not Fourier modes)."""
    null = _null_basis(a)
    h = h + null @ _pinv_solve(r @ null, -(r @ h), np.linalg.norm(r, 2))
    free = _null_basis(np.vstack([a, r]))
    return h - free @ (free.T @ h)


#: The forward model as one compiled program per (discretization, shape): much cheaper than
#: its many small eager operations.
forward = jax.jit(hr.normals_from_height, static_argnums=1)


def noisy_normals(disc, shape, seed):
    """The normal map of random heights with noise added, so the slopes are not integrable and
    least squares has something to do; z stays positive."""
    rng = np.random.default_rng(seed)
    n = np.asarray(forward(jnp.asarray(rng.normal(size=shape)), disc))
    n = n + 0.02 * rng.normal(size=n.shape)
    n[..., 2] = np.abs(n[..., 2]) + 0.1
    return jnp.asarray(n)


def exact_normals(disc, shape, seed):
    h = np.random.default_rng(seed).normal(size=shape)
    return h, forward(jnp.asarray(h), disc)


def random_mask(shape, seed, keep=0.75):
    mask = np.random.default_rng(seed).random(shape) < keep
    mask[0, 0] = True
    return mask


def random_weights(shape, seed):
    return np.random.default_rng(seed).uniform(0.5, 2.0, shape)


# --------------------------------------------------------------------------------------------
# Cases. Compilation dominates the cost: each (method, discretization, shape, mask, λ) compiles
# once, so the cases are fixed here and shared by the tests below.
# --------------------------------------------------------------------------------------------

SCALE = (1.5, 2.5)

#: Shapes for the fast transforms: even × even, odd × odd, mixed, tiny. Few distinct sizes keep
#: the one-off cost of each size's symbols and eager operations down.
FFT_SHAPES = ((6, 4), (5, 3), (6, 5), (3, 3))
DCT_SHAPES = ((6, 4), (5, 3), (2, 3), (8, 8))

#: One shape per rule for CG: (scheme, boundary, shape, y axis of the unmasked cases).
CG_RULES = (
    ("one-sided", "wrap", (5, 6), "down"),
    ("one-sided", "extrapolate", (6, 5), "up"),
    ("one-sided", "duplicate", (6, 5), "up"),  # the same rule as extrapolate (Eq 7): cache hits
    ("one-sided", "free", (4, 7), "down"),
    ("centred", "wrap", (6, 4), "up"),  # even × even: four free constants
    ("centred", "extrapolate", (5, 5), "down"),
    ("centred", "duplicate", (7, 6), "up"),
    ("centred", "free", (6, 7), "down"),
)

#: The CG comparisons of each rule, (masked, weighted, λ). Every rule is solved unmasked with
#: λ = 0 and masked; the options alternate over the rules so that masks meet weights and both
#: values of λ, and weights meet both values of λ. Masked cases flip the y axis and handedness.
#: One compilation each, so not the full product.
CG_VARIANTS = {
    "one-sided-wrap": ((False, True, 0.0), (True, True, 0.0)),
    "one-sided-extrapolate": ((False, False, 0.0), (True, False, LAMBDA)),
    "one-sided-duplicate": ((False, False, 0.0), (True, False, LAMBDA)),
    "one-sided-free": ((False, True, 0.0), (True, False, 0.0)),
    "centred-wrap": ((False, False, 0.0), (True, True, LAMBDA), (False, False, LAMBDA)),
    "centred-extrapolate": ((False, True, 0.0), (True, False, 0.0)),
    "centred-duplicate": ((False, False, 0.0), (True, True, 0.0)),
    "centred-free": ((False, False, 0.0), (True, True, LAMBDA), (False, True, LAMBDA)),
}


def rule_id(rule):
    return f"{rule[0]}-{rule[1]}"


def split_mask(shape):
    """Column 3 unknown, cutting the grid into two regions, plus one hole."""
    mask = np.ones(shape, bool)
    mask[:, 3] = False
    mask[1, 5] = False
    return mask


def cg_case(rule, variant):
    """(disc, shape, mask, weights, λ, method) of one CG comparison."""
    scheme, boundary, shape, y_axis = rule
    masked, weighted, lam = variant
    flip = masked
    if flip:
        y_axis = "up" if y_axis == "down" else "down"
    disc = hr.Discretization(scheme, boundary, SCALE, y_axis=y_axis, left_handed=flip)
    seed = sum(map(ord, scheme + hr.Discretization(scheme, boundary).boundary))  # aliases alike
    mask = None
    if masked:
        mask = split_mask(shape) if boundary == "free" and scheme == "one-sided" else random_mask(shape, seed)
    weights = random_weights(shape, seed) if weighted else None
    method = hr.CG() if lam == 0 else hr.CG(regularization=lam)  # float maps: default λ is 0
    return disc, shape, mask, weights, lam, method


CG_CASES = tuple((rule, variant) for rule in CG_RULES for variant in CG_VARIANTS[rule_id(rule)])


def cg_case_id(case):
    rule, (masked, weighted, lam) = case
    return f"{rule_id(rule)}-{'mask' if masked else 'full'}-{'w' if weighted else 'nw'}-lam{lam:g}"


def unmasked_cg_case(rule):
    """The rule's unmasked λ = 0 case (its weights, if any, kept)."""
    return cg_case(rule, CG_VARIANTS[rule_id(rule)][0])


def fft_disc(scheme, y_axis, left):
    return hr.Discretization(scheme, "wrap", SCALE, y_axis=y_axis, left_handed=left)


def dct_disc(y_axis, left):
    return hr.Discretization("one-sided", "free", SCALE, y_axis=y_axis, left_handed=left)


def fft_method(lam):
    return hr.FFT() if lam == 0 else hr.FFT(regularization=lam)


# --------------------------------------------------------------------------------------------
# Every method against the dense least-squares solution
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "rule",
    [
        (scheme, boundary)
        for scheme in ("one-sided", "centred")
        for boundary in ("wrap", "extrapolate", "duplicate", "free")
    ],
    ids=lambda rule: "-".join(rule),
)
def test_normal_operator_matches_dense_matrix(rule):
    """The one-pass operator CG uses is ``Dᵀ W D + λ Rᵀ R`` over the equations inside the mask,
    assembled densely from the ghost-sample matrix and the curvature reference: every rule, both
    y axes, with and without a mask and weights, on odd, even and tiny grids."""
    from heightrecon._objective import objective_operator

    scheme, boundary = rule
    smallest = (3, 4) if scheme == "centred" else (2, 3)
    for shape, y_axis, masked, weighted in (
        ((5, 6), "up", True, True),
        ((6, 4), "down", True, False),
        (smallest, "down", False, True),
        ((4, 7), "up", False, False),
    ):
        disc = hr.Discretization(scheme, boundary, SCALE, y_axis=y_axis)
        size = shape[0] * shape[1]
        inside = random_mask(shape, seed=size) if masked else np.ones(shape, bool)
        weights = random_weights(shape, seed=size) if weighted else None
        d = ghost_matrix(scheme, boundary, disc.scale, y_axis, shape)
        r = curvature_reference(disc, shape)
        w = np.ones(size) if weights is None else weights.ravel()
        w = np.concatenate([w, w]) * rows_inside(d, inside)
        expected = d.T @ (w[:, None] * d) + LAMBDA * r.T @ (rows_inside(r, inside)[:, None] * r)

        # The library decides what counts on its own: the equations whose samples are all inside.
        operator = objective_operator(
            disc, shape, mask=inside if masked else None, weights=(weights, weights), weight=LAMBDA
        )
        apply = jax.jit(jax.vmap(operator))
        columns = apply(jnp.eye(size).reshape(size, *shape)).reshape(size, size).T
        np.testing.assert_allclose(np.asarray(columns), expected, rtol=0, atol=1e-11, err_msg=str(shape))


def test_circulant_taps_only_for_wrap_around():
    from heightrecon._gradient import axis_stencils
    from heightrecon._objective import circulant_taps

    for scheme in ("one-sided", "centred"):
        for boundary in ("wrap", "extrapolate", "duplicate", "free"):
            st_x, st_y = axis_stencils(hr.Discretization(scheme, boundary), (5, 6))
            for st in (st_x, st_y):
                assert (circulant_taps(st) is not None) == (boundary == "wrap")


@pytest.mark.parametrize("lam", (0.0, LAMBDA))
@pytest.mark.parametrize("shape", FFT_SHAPES, ids=str)
@pytest.mark.parametrize("scheme", ("one-sided", "centred"))
def test_fft_matches_dense_least_squares(scheme, shape, lam):
    # y axis and handedness alternate over shapes and λ: each shape meets both.
    flip = (FFT_SHAPES.index(shape) + (lam > 0)) % 2 == 1
    disc = fft_disc(scheme, "up" if flip else "down", flip)
    normals = noisy_normals(disc, shape, seed=shape[0] * 10 + shape[1])
    expected = dense_solution(disc, shape, normals, lam)
    result = hr.reconstruct(normals, disc, fft_method(lam))
    assert result.method == "fft"
    np.testing.assert_allclose(np.asarray(result.height), expected, rtol=0, atol=TOL)


@pytest.mark.parametrize("y_axis", ("down", "up"))
@pytest.mark.parametrize("shape", DCT_SHAPES, ids=str)
def test_dct_matches_dense_least_squares(shape, y_axis):
    disc = dct_disc(y_axis, y_axis == "up")
    normals = noisy_normals(disc, shape, seed=shape[0] * 10 + shape[1])
    expected = dense_solution(disc, shape, normals, 0.0)
    result = hr.reconstruct(normals, disc, hr.DCT())
    assert result.method == "dct"
    np.testing.assert_allclose(np.asarray(result.height), expected, rtol=0, atol=TOL)


@pytest.mark.parametrize("case", CG_CASES, ids=cg_case_id)
def test_cg_matches_dense_least_squares(case):
    disc, shape, mask, weights, lam, method = cg_case(*case)
    normals = noisy_normals(disc, shape, seed=7)
    expected = dense_solution(disc, shape, normals, lam, mask, weights)
    result = hr.reconstruct(normals, disc, method, mask=mask, weights=weights)
    assert result.method == "cg"
    assert bool(result.converged)
    height = np.asarray(result.height)
    if mask is None:
        np.testing.assert_allclose(height, expected, rtol=0, atol=TOL)
        return
    assert np.all(np.isnan(height[~mask])), "pixels outside the mask must be NaN by default"
    np.testing.assert_allclose(height[mask], expected[mask], rtol=0, atol=TOL)
    if disc.scheme == "one-sided" and disc.boundary == "free" and lam == 0:
        # One-sided free differences: the two sides of the cut are the two regions, each of
        # mean height 0.
        for side in (height[:, :3], height[:, 4:]):
            assert abs(np.nanmean(side)) < 1e-10


def test_cg_ignores_weights_outside_the_mask():
    """A zero (or any) weight where the mask is False is allowed and changes nothing."""
    disc, shape, mask, weights, lam, method = cg_case(*CG_CASES[1])  # one-sided wrap, masked
    assert mask is not None and weights is not None
    normals = noisy_normals(disc, shape, seed=7)
    expected = dense_solution(disc, shape, normals, lam, mask, weights)
    for outside in (0.0, 100.0):
        w = np.where(mask, weights, outside)
        result = hr.reconstruct(normals, disc, method, mask=mask, weights=w)
        np.testing.assert_allclose(np.asarray(result.height)[mask], expected[mask], rtol=0, atol=TOL)


def test_a_fragmented_mask_is_solved_without_the_transform_preconditioner():
    """Under a mask of scattered pixels (60 % kept at random, 61 regions on 40²) the unmasked
    problem is no near neighbour: CG leaves the transform preconditioner out (256²: it had not
    converged in 2,000 steps, against 292 without), and the solve is still the dense minimum-norm
    least squares, each region at mean 0. A compact mask keeps the transform."""
    from heightrecon._solvers.cg import _fragmented

    disc = hr.Discretization("one-sided", "free", SCALE)
    shape = (40, 40)
    mask = np.random.default_rng(1).random(shape) < 0.6
    y, x = np.mgrid[: shape[0], : shape[1]]
    disk = (y - 19.5) ** 2 + (x - 19.5) ** 2 < 18**2
    assert _fragmented(mask) and not _fragmented(disk) and not _fragmented(None)
    normals = noisy_normals(disc, shape, seed=7)
    result = hr.reconstruct(normals, disc, "cg", mask=mask)
    assert bool(result.converged)
    expected = dense_solution(disc, shape, normals, 0.0, mask)
    np.testing.assert_allclose(np.asarray(result.height)[mask], expected[mask], rtol=0, atol=TOL)
    with jax.enable_x64(False):  # as users run it
        result = hr.reconstruct(normals.astype(np.float32), disc, "cg", mask=mask)
        assert result.height.dtype == np.float32 and bool(result.converged)
        error = np.max(np.abs(np.asarray(result.height)[mask] - expected[mask]))
        assert error <= 1e-4 * np.ptp(expected[mask])  # measured 4e-5 of the range (CG's float32 rtol 1e-6)


def test_a_float_centred_map_under_a_mask_of_many_regions_keeps_the_minimum_norm_and_says_so():
    """Under a mask of 144 blocks of 3 x 3 the centred null space has 576 components, more than the
    least-curvature choice takes (`MAX_COARSE_MODES`): the heights stay the dense minimum-norm
    least squares, and the gauge says so (it said 'mean height 0 on each connected region')."""
    from heightrecon._least_curvature import MAX_COARSE_MODES

    disc = hr.Discretization("centred", "free", SCALE)
    shape = (60, 60)
    rows, columns = np.indices(shape)
    mask = (rows % 5 < 3) & (columns % 5 < 3)
    normals = noisy_normals(disc, shape, seed=3)
    result = hr.reconstruct(normals, disc, "cg", mask=mask)
    assert MAX_COARSE_MODES < 4 * 144
    assert result.gauge == "minimum norm: mean 0 on each null-space component (576 of them)"
    np.testing.assert_allclose(
        np.asarray(result.height)[mask], _minimum_norm(disc, shape, normals, mask)[mask], rtol=0, atol=TOL
    )


def _minimum_norm(disc, shape, normals, mask):
    """The dense minimum-norm least squares over the pixels inside `mask`, NaN outside."""
    d = ghost_matrix(disc.scheme, disc.boundary, disc.scale, disc.y_axis, shape)
    p, q = reference_slopes(normals, disc)
    rows = rows_inside(d, mask)
    h = np.full(shape[0] * shape[1], np.nan)
    keep = mask.ravel()
    h[keep] = np.linalg.lstsq(d[rows][:, keep], np.concatenate([p.ravel(), q.ravel()])[rows], rcond=None)[0]
    return h.reshape(shape)


@pytest.mark.parametrize("scale", [1e-6, 1e6])
def test_weights_are_relative(scale):
    """Weights weigh the equations against each other only, while the regularizer keeps its
    strength: scaled by any number they give the dense solution of the weights as they are, and
    uniform weights of any value are no weights. (A uniform 1e-4 once smoothed a map nearly flat
    and 1e12 overflowed float32.)"""
    case = next(c for c in CG_CASES if cg_case_id(c) == "centred-free-full-w-lam0.3")
    disc, shape, _, weights, lam, method = cg_case(*case)
    normals = noisy_normals(disc, shape, seed=7)
    expected = dense_solution(disc, shape, normals, lam, None, weights)
    scaled = hr.reconstruct(normals, disc, method, weights=scale * weights)
    np.testing.assert_allclose(np.asarray(scaled.height), expected, rtol=0, atol=TOL)
    uniform = hr.reconstruct(normals, disc, method, weights=np.full(shape, scale))
    np.testing.assert_allclose(np.asarray(uniform.height), dense_solution(disc, shape, normals, lam), rtol=0, atol=TOL)
    with jax.enable_x64(False):  # as users run it: the extremes neither underflow nor overflow
        for extreme in (1e-30, 1e30):
            height = hr.reconstruct(normals.astype(np.float32), disc, method, weights=np.full(shape, extreme)).height
            assert height.dtype == np.float32
            np.testing.assert_allclose(np.asarray(height), dense_solution(disc, shape, normals, lam), atol=1e-4)


def test_fft_tends_to_minimum_norm_solution_as_lambda_vanishes():
    """Centred wrap-around: as λ → 0 the regularized FFT solution tends to the minimum-norm
    least-squares solution of ``D`` alone, with error O(λ)."""
    disc, shape = fft_disc("centred", "up", True), FFT_SHAPES[0]
    normals = noisy_normals(disc, shape, seed=11)
    d = ghost_matrix(disc.scheme, disc.boundary, disc.scale, disc.y_axis, shape)
    p, q = reference_slopes(normals, disc)
    minimum_norm = np.linalg.lstsq(d, np.concatenate([p.ravel(), q.ravel()]), rcond=None)[0]
    minimum_norm = minimum_norm.reshape(shape)
    lambdas = (1e-1, 1e-2, 1e-3, 1e-4, 1e-5, 1e-6)
    errors = []
    for lam in lambdas:
        h = np.asarray(hr.reconstruct(normals, disc, hr.FFT(regularization=lam)).height)
        errors.append(np.abs(h - minimum_norm).max())
    errors = np.array(errors)
    print("\nmax |h_λ - h_min-norm| for λ =", lambdas, ":", errors)
    assert np.all(np.diff(errors) < 0), errors
    # Each Fourier coefficient errs by λ r b / (s (s + λ r)): first order in λ, so each decade
    # divides the error by a bit more than 10, tending to exactly 10. Rounding of the right-hand
    # side on the four null frequencies (exactly 0 in exact arithmetic) is amplified by 1/(λ r)
    # there: about 2e-11 at λ = 1e-6, 3e-5 of that error, so the strict bound stops at 1e-5.
    ratios = errors[1:] / errors[:-1]
    assert np.all(ratios[:-1] > 0.1 * (1 - 1e-6)) and np.all(ratios < 0.2), ratios
    np.testing.assert_allclose(ratios[-2:], 0.1, rtol=1e-2)
    assert errors[-1] < 1e-5 * np.abs(minimum_norm).max()


# --------------------------------------------------------------------------------------------
# Exact recovery of noise-free heights
# --------------------------------------------------------------------------------------------


def _exact_cases():
    for scheme in ("one-sided", "centred"):
        for shape in FFT_SHAPES:
            yield "fft", fft_disc(scheme, "down", False), shape, None, True
    for shape in DCT_SHAPES:
        yield "dct", dct_disc("up", True), shape, None, True
    for rule in CG_RULES:
        if rule[:2] == ("one-sided", "duplicate"):
            continue  # the same rule as extrapolate
        disc, shape, _, weights, _, _ = unmasked_cg_case(rule)
        # Free constants through CG for the rules with several (or boundary-dependent) ones.
        pin = rule[:2] in (("centred", "duplicate"), ("centred", "free"))
        yield "cg", disc, shape, weights, pin


EXACT_CASES = tuple(_exact_cases())


def _exact_id(case):
    method, disc, shape, weights, _ = case
    return f"{method}-{disc.scheme}-{disc.boundary}-{shape[0]}x{shape[1]}{'-weighted' if weights is not None else ''}"


@pytest.mark.parametrize("case", EXACT_CASES, ids=_exact_id)
def test_exact_recovery(case):
    name, disc, shape, weights, pin = case
    truth, normals = exact_normals(disc, shape, seed=shape[0] + 3 * shape[1])
    method = {"fft": hr.FFT(), "dct": hr.DCT(), "cg": hr.CG()}[name]
    result = hr.reconstruct(normals, disc, method, weights=weights, residual=True)
    assert result.method == name
    assert float(hr.rmse_modulo_null_space(result.height, truth, disc)) < 1e-10
    # The error lies in the null space: projecting it out leaves nothing.
    error = hr.null_space(disc, shape).project_out(result.height - truth)
    assert float(jnp.max(jnp.abs(error))) < 1e-10
    assert float(result.gradient_residual) < 1e-10
    if not pin:
        return
    roots = hr.null_space(disc, shape).root_pixels
    constants = np.array([truth[r, c] for r, c in roots])
    pinned = hr.reconstruct(normals, disc, method, weights=weights, free_constants=constants)
    np.testing.assert_allclose(np.asarray(pinned.height), truth, rtol=0, atol=1e-10)
    np.testing.assert_allclose(np.asarray(pinned.free_constants), constants, rtol=0, atol=1e-12)
    assert pinned.root_pixels == roots


# --------------------------------------------------------------------------------------------
# Method selection
# --------------------------------------------------------------------------------------------


def test_auto_picks_the_matching_method():
    shape = FFT_SHAPES[0]
    for scheme in ("one-sided", "centred"):
        disc = fft_disc(scheme, "down", False)
        assert hr.reconstruct(noisy_normals(disc, shape, 0), disc).method == "fft"
    disc = dct_disc("down", False)
    assert hr.reconstruct(noisy_normals(disc, DCT_SHAPES[0], 0), disc, "auto").method == "dct"
    # Everything else is CG: the other rules, and wrap-around with a mask or weights.
    for rule in (CG_RULES[1], CG_RULES[7]):  # one-sided extrapolate, centred free
        disc, shape, *_ = unmasked_cg_case(rule)
        assert hr.reconstruct(noisy_normals(disc, shape, 0), disc).method == "cg"
    disc, shape, _, weights, _, _ = unmasked_cg_case(CG_RULES[0])  # one-sided wrap, weighted
    assert hr.reconstruct(noisy_normals(disc, shape, 0), disc, weights=weights).method == "cg"
    disc, shape, mask, weights, _, _ = cg_case(*CG_CASES[1])  # one-sided wrap, masked, weighted
    assert hr.reconstruct(noisy_normals(disc, shape, 0), disc, mask=mask, weights=weights).method == "cg"


def test_impossible_method_names_the_one_that_fits():
    shape = (6, 4)
    cases = (
        (hr.Discretization("one-sided", "extrapolate"), "fft", "'cg'"),
        (hr.Discretization("centred", "free"), "fft", "'cg'"),
        (hr.Discretization("one-sided", "free"), "fft", "'dct'"),
        (hr.Discretization("centred", "wrap"), "dct", "'fft'"),
        (hr.Discretization("centred", "free"), "dct", "'cg'"),
        (hr.Discretization("one-sided", "wrap"), "dct", "'fft'"),
    )
    for disc, method, fits in cases:
        normals = noisy_normals(disc, shape, 0)
        with pytest.raises(ValueError, match=re.escape(f"use method={fits}")):
            hr.reconstruct(normals, disc, method)
    for method, boundary in (("fft", "wrap"), ("dct", "free")):
        disc = hr.Discretization("one-sided", boundary)
        normals = noisy_normals(disc, shape, 0)
        with pytest.raises(ValueError, match=re.escape("use method='cg'")):
            hr.reconstruct(normals, disc, method, mask=np.ones(shape, bool))
        with pytest.raises(ValueError, match=re.escape("use method='cg'")):
            hr.reconstruct(normals, disc, method, weights=np.ones(shape))
    with pytest.raises(ValueError, match=re.escape("Unknown method 'poisson'. Use 'auto' or one of")):
        hr.reconstruct(normals, disc, "poisson")


# --------------------------------------------------------------------------------------------
# Solver status
# --------------------------------------------------------------------------------------------


def test_cg_reports_convergence():
    disc, shape, mask, weights, _lam, method = cg_case(*CG_CASES[1])  # masked and weighted
    normals = noisy_normals(disc, shape, seed=7)
    result = hr.reconstruct(normals, disc, method, mask=mask, weights=weights)
    assert bool(result.converged)
    assert int(result.iterations) > 1
    assert 0 <= float(result.solver_residual) < 1e-9

    with pytest.raises(hr.NotConvergedError, match="Raise max_steps"):
        hr.reconstruct(normals, disc, hr.CG(max_steps=1), mask=mask, weights=weights)
    assert issubclass(hr.NotConvergedError, ValueError)
    stopped = hr.reconstruct(normals, disc, hr.CG(max_steps=1, throw=False), mask=mask, weights=weights)
    assert not bool(stopped.converged)
    assert int(stopped.iterations) == 1
    assert float(stopped.solver_residual) > 1e-6


def test_direct_methods_report_converged():
    disc = fft_disc("one-sided", "down", False)
    result = hr.reconstruct(noisy_normals(disc, FFT_SHAPES[0], 0), disc, hr.FFT())
    assert bool(result.converged) and int(result.iterations) == 0
    assert float(result.solver_residual) == 0


# --------------------------------------------------------------------------------------------
# dtypes
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("dtype", (jnp.float32, jnp.float64), ids=("float32", "float64"))
def test_dtype_is_kept(dtype):
    wrap = fft_disc("centred", "down", False)
    cases = (
        (hr.Telescoping(), wrap, FFT_SHAPES[0]),
        (hr.FFT(), wrap, FFT_SHAPES[0]),
        (hr.FFT(regularization=LAMBDA), wrap, FFT_SHAPES[0]),
        (hr.DCT(), dct_disc("down", False), DCT_SHAPES[0]),
        (hr.CG(), *unmasked_cg_case(CG_RULES[6])[:2]),  # centred duplicate
    )
    for method, disc, shape in cases:
        truth, normals = exact_normals(disc, shape, seed=1)
        result = hr.reconstruct(normals.astype(dtype), disc, method)
        assert result.height.dtype == dtype, method
        assert result.free_constants.dtype == dtype, method
        if method.name != "fft" or not method.regularization:
            tol = 1e-4 if dtype == jnp.float32 else 1e-10
            assert float(hr.rmse_modulo_null_space(result.height, truth, disc)) < tol, method


# --------------------------------------------------------------------------------------------
# 8-bit robustness
# --------------------------------------------------------------------------------------------


def test_least_squares_beats_telescoping_on_8_bit_maps():
    """Telescoping accumulates quantization noise along each sum; least squares averages it.
    The issue's target, at least 5× on a smooth analytic surface, at 512² (measured about 7× for
    one-sided and 15× for centred differences)."""
    shape = (512, 512)
    truth = np.asarray(surfaces.sinusoid(shape, frequencies=(2, 3), amplitude=0.5))
    lines = []
    for scheme in ("one-sided", "centred"):
        disc = hr.Discretization(scheme, "wrap", 4.0, left_handed=True, y_axis="up")
        codes = hr.encode(forward(jnp.asarray(truth), disc), bits=8, rounding="truncate")
        codes = np.asarray(codes)
        telescoped = hr.reconstruct(codes, disc, "telescoping", rounding="truncate")
        squares = hr.reconstruct(codes, disc, "auto", rounding="truncate")
        assert squares.method == "fft"
        rmse_t = float(hr.rmse_modulo_null_space(telescoped.height, truth, disc))
        rmse_ls = float(hr.rmse_modulo_null_space(squares.height, truth, disc))
        lines.append(f"{scheme}: telescoping {rmse_t:.2e}, least squares {rmse_ls:.2e}, ratio {rmse_t / rmse_ls:.1f}")
        assert rmse_t > 5 * rmse_ls, lines[-1]
    print("\n8-bit 512² sinusoid, RMSE modulo null space: " + "; ".join(lines))


# --------------------------------------------------------------------------------------------
# Bad input
# --------------------------------------------------------------------------------------------


def test_bad_input_messages():
    disc, shape = hr.Discretization("centred", "wrap"), (6, 4)
    normals = noisy_normals(disc, shape, 0)
    with pytest.raises(ValueError, match=re.escape("mask must have shape (6, 4) like the map")):
        hr.reconstruct(normals, disc, "cg", mask=np.ones((4, 6), bool))
    with pytest.raises(ValueError, match="mask must be a boolean array; got dtype int"):
        hr.reconstruct(normals, disc, "cg", mask=np.ones(shape, int))
    with pytest.raises(ValueError, match="mask selects no pixel; pass a mask with some True values"):
        hr.reconstruct(normals, disc, "cg", mask=np.zeros(shape, bool))
    weights = np.ones(shape)
    weights[2, 1] = -0.5
    with pytest.raises(ValueError, match=re.escape("weights must be non-negative; clip them with numpy.clip")):
        hr.reconstruct(normals, disc, "cg", weights=weights)
    weights[2, 1] = 0.0
    with pytest.raises(ValueError, match="weights must be positive inside the mask; exclude pixels with mask=False"):
        hr.reconstruct(normals, disc, "cg", weights=weights)
    mask = np.ones(shape, bool)
    with pytest.raises(ValueError, match="weights must be positive inside the mask"):
        hr.reconstruct(normals, disc, "cg", weights=weights, mask=mask)
    with pytest.raises(ValueError, match=re.escape("weights must have shape (6, 4) like the map")):
        hr.reconstruct(normals, disc, "cg", weights=np.ones((6, 5)))
    roots = hr.null_space(disc, shape).root_pixels
    assert len(roots) == 4
    for method in ("fft", "cg", "telescoping"):
        with pytest.raises(
            ValueError, match=re.escape(f"free_constants must hold 4 value(s), the heights at the root pixels {roots}")
        ):
            hr.reconstruct(normals, disc, method, free_constants=np.zeros(3))
    with pytest.raises(ValueError, match="with a mask, drop free_constants and shift each region"):
        hr.reconstruct(normals, disc, "cg", mask=mask, free_constants=np.zeros(4))
    with pytest.raises(ValueError, match="regularization must be a non-negative number"):
        hr.FFT(regularization=-1.0)
    with pytest.raises(ValueError, match="max_steps must be a positive integer"):
        hr.CG(max_steps=0)


@pytest.mark.parametrize("scheme, boundary", [("centred", "extrapolate"), ("centred", "duplicate")])
def test_cg_preconditioner_keeps_float32_solves_short(scheme, boundary):
    """An 8-bit float32 map of a smooth surface, 96 × 96: the preconditioned CG meets its float32
    tolerance in a few dozen steps on centred rules (a preconditioner blind to the centred
    near-checkerboard modes needed hundreds, or never converged on large grids)."""
    disc = hr.Discretization(scheme, boundary, 4.0, left_handed=True, y_axis="up")
    y, x = np.mgrid[0:96, 0:96] / 96
    h = 0.3 * np.sin(2 * np.pi * 3 * x) * np.cos(2 * np.pi * 2 * y)
    codes = hr.encode(forward(jnp.asarray(h), disc), bits=8)
    normals = hr.decode(codes, bits=8)
    result = hr.reconstruct(normals.astype(jnp.float32), disc, hr.CG(), bits=8)
    assert result.height.dtype == jnp.float32
    assert bool(result.converged)
    assert int(result.iterations) <= 60
    # As accurate as the float64 solve of the same map (the 8-bit error dominates both).
    error32 = float(hr.rmse_modulo_null_space(result.height.astype(jnp.float64), jnp.asarray(h), disc))
    error64 = float(
        hr.rmse_modulo_null_space(hr.reconstruct(normals, disc, hr.CG(), bits=8).height, jnp.asarray(h), disc)
    )
    assert error32 <= 1.05 * error64


@pytest.mark.parametrize("shape", [(1, 4), (6, 8), (7, 9), (3, 4, 5), (2, 4, 6)])
def test_dct_transform_matches_scipy(shape):
    """`dct2` equals SciPy's DCT-II (its cosine sums, a quarter of scipy's unnormalized values)
    over the last two axes, and `idct2` inverts it, on odd, even, one-wide and batched (odd and even) shapes."""
    import scipy.fft

    from heightrecon._spectral import dct2, idct2

    x = np.random.default_rng(sum(shape)).normal(size=shape)
    expected = scipy.fft.dctn(x, type=2, axes=(-2, -1)) / 4
    # Compiled, as the solvers run them: eagerly each of their many small operations compiles.
    got = np.asarray(jax.jit(dct2)(jnp.asarray(x)))
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-13)
    np.testing.assert_allclose(np.asarray(jax.jit(idct2)(jnp.asarray(expected))), x, rtol=0, atol=1e-13)


@pytest.mark.parametrize("shape", [(1, 4), (6, 8), (7, 9), (5, 6), (2, 3, 5), (2, 4, 6)])
def test_cosine_diagonal_solve_matches_scipy(shape):
    """`diagonal_solve` is ``idct(Λ · dct(x))`` with SciPy's DCT-II pair, for a random diagonal
    ``Λ`` read at index arrays, on odd, even, one-wide and batched (odd and even) shapes."""
    import scipy.fft

    from heightrecon._spectral import diagonal_solve

    rng = np.random.default_rng(sum(shape) + 1)
    x = rng.normal(size=shape)
    lam = rng.normal(size=shape[-2:])
    expected = scipy.fft.idctn(lam * scipy.fft.dctn(x, type=2, axes=(-2, -1)), type=2, axes=(-2, -1))
    got = jax.jit(lambda x: diagonal_solve(x, lambda rows, cols: jnp.asarray(lam[np.ix_(rows, cols)])))(jnp.asarray(x))
    np.testing.assert_allclose(np.asarray(got), expected, rtol=0, atol=1e-12)


@pytest.mark.parametrize("boundary", ["wrap", "free"])
def test_cg_converges_on_unregularized_float32_centred_maps(boundary):
    """A float (unquantized, so λ = 0) float32 map under centred differences with a disk mask:
    the near-checkerboard modes set float32's rounding floor, and the default tolerance for
    them is one CG can meet; the heights match the float64 solve to float32 accuracy."""
    disc = hr.Discretization("centred", boundary, 4.0)
    size = 64
    h = jnp.asarray(surfaces.peaks((size, size)))
    normals = forward(h, disc)
    y, x = np.mgrid[0:size, 0:size] - (size - 1) / 2
    mask = x**2 + y**2 < (0.45 * size) ** 2
    result = hr.reconstruct(normals.astype(jnp.float32), disc, hr.CG(), mask=mask)
    assert bool(result.converged) and int(result.iterations) <= 100
    reference = hr.reconstruct(normals, disc, hr.CG(), mask=mask)
    spread = float(jnp.nanmax(reference.height) - jnp.nanmin(reference.height))
    gap = np.nanmax(np.abs(np.asarray(result.height, np.float64) - np.asarray(reference.height)))
    assert gap < 3e-4 * spread


def test_scale_in_place_is_the_elementwise_product():
    """The in-place spectrum scaling equals ``spectrum * inverse`` on a batch, under jit, with the
    inverse written out in NumPy (0 where both parts vanish), and its gradient is that of the
    product."""
    rng = np.random.default_rng(3)
    spectrum = rng.standard_normal((2, 5, 4)) + 1j * rng.standard_normal((2, 5, 4))
    x_part = np.array([0.0, 1e-20, 0.5, 2.0])  # 1e-20 is a zero up to rounding
    y_part = np.array([0.0, 1.5, 0.25, 3.0, 1e-19])
    inverse = SeparableInverse.pseudo_inverse(x_part, y_part)
    symbol = y_part[:, None] + x_part[None, :]
    factor = np.zeros_like(symbol)
    null = (y_part[:, None] <= 1e-12 * 5) & (x_part[None, :] <= 1e-12 * 5)
    factor[~null] = 1 / symbol[~null]
    assert null.sum() == 4
    np.testing.assert_allclose(inverse.at(slice(None), slice(None), jnp.float64), factor, rtol=1e-15, atol=0)
    out = jax.jit(lambda s: scale_in_place(s, inverse))(jnp.asarray(spectrum))
    np.testing.assert_allclose(out, spectrum * factor, rtol=1e-15, atol=0)
    weights = rng.standard_normal((2, 5, 4))
    grad = jax.grad(lambda s: jnp.sum(weights * jnp.real(scale_in_place(s, inverse))))(jnp.asarray(spectrum.real))
    np.testing.assert_allclose(grad, weights * factor, rtol=1e-15, atol=0)


@pytest.mark.parametrize("shape", [(12, 10), (12, 11), (11, 12), (11, 9)])
def test_phase_sums_read_off_the_spectrum_are_the_sums_of_the_heights(shape):
    """`fourier_solve_with_phase_sums` on a batch of random right-hand sides and a random positive
    symbol: the heights are `fourier_solve`'s, and the sums over each phase ``(i mod a, j mod b)``
    (``a = 2`` along an axis of even length, else 1) are those of the heights, summed in NumPy."""
    rng = np.random.default_rng(4)
    rhs = rng.standard_normal((2, *shape))
    inverse = SeparableInverse.pseudo_inverse(rng.uniform(0.5, 2.0, shape[1] // 2 + 1), rng.uniform(0.5, 2.0, shape[0]))
    a, b = (2 if n % 2 == 0 else 1 for n in shape)
    h, phases = fourier_solve_with_phase_sums(jnp.asarray(rhs), inverse, shape, (a, b))
    np.testing.assert_allclose(h, fourier_solve(jnp.asarray(rhs), inverse, shape), rtol=0, atol=1e-15)
    expected = [np.asarray(h)[:, i::a, j::b].sum(axis=(-2, -1)) for i in range(a) for j in range(b)]
    np.testing.assert_allclose(phases, np.stack(expected, axis=-1), rtol=0, atol=1e-12)
    assert np.ptp(np.asarray(phases)) > 0.1 or a * b == 1  # the classes do differ


def test_definite_inverse_puts_the_largest_value_on_the_null_space():
    """The preconditioner's inverse: the pseudo-inverse on the range, and on the null space the
    largest value of the range (brute force over the grid)."""
    x_part = np.array([0.0, 0.7, 0.1, 2.0])
    y_part = np.array([1e-18, 0.3, 0.05])
    pseudo = SeparableInverse.pseudo_inverse(x_part, y_part)
    definite = pseudo.definite()
    symbol = y_part[:, None] + x_part[None, :]
    range_values = 1 / symbol[symbol > 1e-12]
    expected = np.where(symbol > 1e-12, 1 / np.maximum(symbol, 1e-300), range_values.max())
    np.testing.assert_allclose(definite.at(slice(None), slice(None), jnp.float64), expected, rtol=1e-15, atol=0)
    assert definite.null_value == pytest.approx(1 / 0.05, rel=1e-15)


def test_a_warm_start_or_a_per_solve_tolerance_is_refused_where_cg_cannot_take_it():
    """`CG.solve` takes `start` and `rtol` for one-sided and centred differences without boundary
    heights (the reweighted loop's solves): a smoothed operator's solve and a Dirichlet solve
    refuse them by name instead of ignoring them."""
    from heightrecon._problem import Problem

    p = q = jnp.zeros((6, 5), jnp.float32)
    start = jnp.ones((6, 5), jnp.float32)
    sobel = Problem(p, q, None, None, None, None, 0.0, hr.Discretization("sobel", "extrapolate"))
    one_sided = hr.Discretization("one-sided", "free")
    dirichlet = Problem(p, q, None, None, None, None, 0.0, one_sided, boundary_heights=start)
    for problem in (sobel, dirichlet):
        for keywords in ({"start": start}, {"rtol": jnp.asarray(1e-3, jnp.float32)}):
            with pytest.raises(ValueError, match="a warm start or a per-solve rtol is taken for one-sided"):
                hr.CG().solve(problem, **keywords)
