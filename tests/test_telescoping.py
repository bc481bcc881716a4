"""The exact telescoping inverse (Section 3) for every scheme × boundary, against the seed's own
sums (Eq 12–24), its choice of free constants, and dense linear algebra."""

import functools
import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import (
    BOUNDARIES,
    COMBINATIONS,
    MIN_SAMPLES,
    SCHEMES,
    Y_AXES,
    ghost_defined,
    ghost_difference,
    ghost_gradient,
    ghost_matrix,
    null_basis,
    reference_normals,
    seed_frame,
)
from hypothesis import HealthCheck, example, given, settings, strategies as st

import heightrecon as hr

pytestmark = pytest.mark.usefixtures("x64")

SCALE = (1.25, 0.8)


@functools.partial(jax.jit, static_argnums=1)
def _roundtrip(h, disc):
    """Normals of `h` by the forward model, telescoped back: one compiled program (compilation
    dominates the cost of these small cases)."""
    return hr.reconstruct(hr.normals_from_height(h, disc), disc, method="telescoping")


TELESCOPING = hr.Telescoping()


@functools.partial(jax.jit, static_argnums=(1, 2))
def _telescope(normals, disc, method=TELESCOPING, constants=None):
    return hr.reconstruct(normals, disc, method=method, free_constants=constants)


def _disc(combo, scale=SCALE):
    scheme, boundary, y_axis, left = combo
    return hr.Discretization(scheme, boundary, scale, left_handed=left, y_axis=y_axis)


def _roots(disc, shape):
    return hr.null_space(disc, shape).root_pixels


def _outside_null_space(error, scheme, boundary, y_axis, shape):
    """The part of `error` outside the null space of the dense reference gradient (SVD)."""
    z = null_basis(ghost_matrix(scheme, boundary, SCALE, y_axis, shape))
    e = np.asarray(error).ravel()
    return e - z @ (z.T @ e), z.shape[1]


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    combo=st.sampled_from(COMBINATIONS),
    rows=st.integers(0, 6),
    cols=st.integers(0, 6),
    seed=st.integers(0, 2**31 - 1),
)
@example(combo=("centred", "duplicate", "down", False), rows=0, cols=0, seed=1)  # 3 × 3
@example(combo=("one-sided", "free", "up", True), rows=0, cols=0, seed=2)  # 2 × 2
@example(combo=("centred", "wrap", "up", True), rows=2, cols=1, seed=3)  # 5 × 4: parity merge
def test_exact_recovery_random(combo, rows, cols, seed):
    """reconstruct(normals_from_height(h)) == h up to the null space (of the dense SVD, not the
    library's), for random heights, every combination and sizes from the smallest legal."""
    scheme, boundary, y_axis, _ = combo
    shape = (MIN_SAMPLES[scheme] + rows, MIN_SAMPLES[scheme] + cols)
    disc = _disc(combo)
    h = np.random.default_rng(seed).standard_normal(shape)
    result = _roundtrip(jnp.asarray(h), disc)
    assert result.height.dtype == jnp.float64
    outside, nullity = _outside_null_space(result.height - h, scheme, boundary, y_axis, shape)
    assert np.abs(outside).max() < 1e-10
    assert len(result.root_pixels) == nullity
    for res in (result.row_residuals, result.column_residuals):  # noise-free: consistent
        assert np.abs(np.asarray(res)).max(initial=0.0) < 1e-10
    # The seed's gauge: h00 = 0 at the seed's (0, 0), the bottom-left pixel for y up.
    assert float(result.height[-1 if y_axis == "up" else 0, 0]) == 0.0


# --------------------------------------------------------------------------------------------
# Residuals and the forest, on inconsistent (noisy) slopes, for every scheme × boundary.
# --------------------------------------------------------------------------------------------


def _cycles(n, scheme, boundary):
    """Consistency conditions per line: equations minus the rank of the 1-D difference matrix."""
    m = np.stack([ghost_difference_row(n, k, scheme, boundary) for k in range(n)], axis=1)
    return int(ghost_defined(n, scheme, boundary).sum()) - np.linalg.matrix_rank(m)


def ghost_difference_row(n, k, scheme, boundary):
    e = np.zeros(n)
    e[k] = 1.0
    return ghost_difference(e, scheme, boundary, fill=False)


@pytest.mark.parametrize(
    "scheme, boundary, y_axis",
    [(s, b, Y_AXES[k % 2]) for k, (s, b) in enumerate(itertools.product(SCHEMES, BOUNDARIES))],
)
def test_residuals_are_the_unmet_equations(scheme, boundary, y_axis):
    """On slopes that are no height's gradient, the telescoped height meets every row equation
    but one per consistency condition, and the row residuals are exactly those mismatches; the
    column residuals are the mismatches of the column through each root pixel. Their number
    per line is the number of equations minus the rank (dense)."""
    shape = (6, 7) if scheme == "one-sided" else (7, 6)
    height, width = shape
    disc = hr.Discretization(scheme, boundary, SCALE, y_axis=y_axis)
    rng = np.random.default_rng(21)
    normals = rng.normal(0.0, 0.3, (*shape, 3))
    normals[..., 2] = 1.0
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
    # In the same batch: the map of a random height, with its heights at the root pixels given.
    truth = rng.standard_normal(shape)
    exact_normals = jnp.asarray(reference_normals(truth, scheme, boundary, SCALE, y_axis, False))
    roots = _roots(disc, shape)
    constants = np.stack([np.zeros(len(roots)), [truth[r, c] for r, c in roots]])
    both = _telescope(jnp.stack([jnp.asarray(normals), exact_normals]), disc, hr.Telescoping(), jnp.asarray(constants))
    # With the constants given, reconstruction is exact, not only up to the null space.
    assert np.abs(np.asarray(both.height[1]) - truth).max() < 1e-10
    np.testing.assert_allclose(both.free_constants[1], constants[1], atol=1e-12)
    assert np.abs(np.asarray(both.row_residuals[1])).max(initial=0.0) < 1e-10
    assert np.abs(np.asarray(both.column_residuals[1])).max(initial=0.0) < 1e-10

    h = np.asarray(both.height[0])
    row_res, col_res = np.asarray(both.row_residuals[0]), np.asarray(both.column_residuals[0])
    assert row_res.shape == (height, _cycles(width, scheme, boundary))
    assert col_res.shape == (_cycles(height, scheme, boundary), width)

    p_meas = -normals[..., 0] / normals[..., 2]  # right-handed: p = -N0/N2 (Eq 4/6 solved)
    q_meas = -normals[..., 1] / normals[..., 2]
    p, q = ghost_gradient(h, scheme, boundary, SCALE, y_axis, fill=False)
    mismatch_x = (p_meas - p) / SCALE[0]  # in height units, as the seed's A
    mismatch_x[:, ~ghost_defined(width, scheme, boundary)] = 0.0
    for r in range(height):
        unmet = mismatch_x[r][np.abs(mismatch_x[r]) > 1e-12]
        assert len(unmet) <= row_res.shape[1]
        np.testing.assert_allclose(np.sort(row_res[r][np.abs(row_res[r]) > 1e-12]), np.sort(unmet), atol=1e-12)
    defined_y = ghost_defined(height, scheme, boundary)
    if y_axis == "up":
        defined_y = defined_y[::-1]
    mismatch_y = (q_meas - q) / SCALE[1]
    mismatch_y[~defined_y, :] = 0.0
    for _, c in roots:
        unmet = mismatch_y[:, c][np.abs(mismatch_y[:, c]) > 1e-12]
        assert len(unmet) <= col_res.shape[0]
        np.testing.assert_allclose(np.sort(col_res[:, c][np.abs(col_res[:, c]) > 1e-12]), np.sort(unmet), atol=1e-12)
    if row_res.shape[1]:
        assert np.abs(row_res).max() > 1e-3  # inconsistent data shows up


# --------------------------------------------------------------------------------------------
# The seed's formulas (Sections 3.1 and 3.2), written out.
# --------------------------------------------------------------------------------------------


def seed_AB(normals, disc):
    """The seed's A_{i,j}, B_{i,j} indexed [j, i] (j = y index), for right- or left-handed maps:
    N0/N2 and N1/N2 over σ with the sign of Eq 4/6 undone."""
    sign = 1.0 if disc.left_handed else -1.0
    a = sign * normals[..., 0] / normals[..., 2] / disc.scale[0]
    b = sign * normals[..., 1] / normals[..., 2] / disc.scale[1]
    return seed_frame(a, disc.y_axis), seed_frame(b, disc.y_axis)


def decode_truncated_8bit(codes):
    """Bin centres of the seed's truncating 8-bit encoder, written from DESIGN §3."""
    n = (codes.astype(np.float64) + 0.5) / 127.5 - 1
    return np.minimum(n, 1.0)


SEED_DISCS = {
    "one-sided-down": hr.Discretization("one-sided", "wrap", 2.0),
    "one-sided-up-left": hr.Discretization("one-sided", "wrap", (2.0, 3.0), left_handed=True, y_axis="up"),
    "centred-down": hr.Discretization("centred", "wrap", (4.0, 1.5)),
    "seed-example": hr.seed_example(),
}


def _seed_case(name, quantized):
    """Normals of a random height in [0, 1] under `disc` (or their 8-bit truncated codes,
    decoded at the bin centres), and the telescoped height."""
    disc = SEED_DISCS[name]
    shape = (6, 8)
    h = np.random.default_rng(24).uniform(0.0, 1.0, shape) / max(disc.scale)
    normals = reference_normals(h, disc.scheme, disc.boundary, disc.scale, disc.y_axis, disc.left_handed)
    if quantized:
        codes = np.asarray(hr.encode(normals, bits=8, rounding="truncate"))
        normals = decode_truncated_8bit(codes)
    return disc, shape, normals, _telescope(jnp.asarray(normals), disc)


def test_codes_are_decoded_at_the_bin_centres():
    """Handing `reconstruct` the 8-bit codes is the same as handing it their bin centres."""
    disc = SEED_DISCS["seed-example"]
    _, _, normals, expected = _seed_case("seed-example", quantized=True)
    h = np.random.default_rng(24).uniform(0.0, 1.0, (6, 8)) / 4.0
    codes = np.asarray(hr.encode(reference_normals(h, "centred", "wrap", (4.0, 4.0), "up", True)))
    np.testing.assert_array_equal(decode_truncated_8bit(codes), normals)
    result = hr.reconstruct(codes, disc, method="telescoping")
    np.testing.assert_allclose(result.height, expected.height, atol=1e-14)
    np.testing.assert_allclose(result.row_residuals, expected.row_residuals, atol=1e-14)


@pytest.mark.parametrize("quantized", [False, True], ids=["float", "8-bit"])
@pytest.mark.parametrize("name", ["one-sided-down", "one-sided-up-left"])
def test_one_sided_wrap_is_eq12_to_eq16(name, quantized):
    disc, (rows, _cols), normals, result = _seed_case(name, quantized)
    A, B = seed_AB(normals, disc)
    h = seed_frame(np.asarray(result.height), disc.y_axis)  # h[j, i]
    assert h[0, 0] == 0.0  # h00 = 0 unless given
    # Eq 12: the first row is h00 + the running sum of A; Eq 14–15: each row starts from the
    # one before by B, then runs by A.
    np.testing.assert_allclose(h[0, 1:], np.cumsum(A[0, :-1]), atol=1e-12)
    np.testing.assert_allclose(h[1:, 0], h[:-1, 0] + B[:-1, 0], atol=1e-12)
    for j in range(rows):
        np.testing.assert_allclose(h[j, 1:], h[j, 0] + np.cumsum(A[j, :-1]), atol=1e-12)
    # Eq 13, 16: each row's residual is the sum of its A; each column's the sum of its B.
    row_res = seed_frame(np.asarray(result.row_residuals), disc.y_axis)
    np.testing.assert_allclose(row_res[:, 0], A.sum(axis=1), atol=1e-12)
    np.testing.assert_allclose(np.asarray(result.column_residuals)[0], B.sum(axis=0), atol=1e-12)
    if quantized:
        assert np.abs(row_res).max() > 1e-4  # quantization leaves the conditions unmet
    else:
        assert np.abs(row_res).max() < 1e-12


@pytest.mark.parametrize("quantized", [False, True], ids=["float", "8-bit"])
@pytest.mark.parametrize("name", ["centred-down", "seed-example"])
def test_centred_wrap_is_eq17_to_eq24(name, quantized):
    disc, (rows, _cols), normals, result = _seed_case(name, quantized)
    A, B = seed_AB(normals, disc)
    h = seed_frame(np.asarray(result.height), disc.y_axis)
    # The seed's free constants (end of Section 3.2).
    h00 = 0.0
    assert h[0, 0] == h00
    assert h[0, 1] == pytest.approx(h00 + A[0, 0], abs=1e-13)  # h10 = h00 + A00
    assert h[1, 0] == pytest.approx(h00 + B[0, 0], abs=1e-13)  # h01 = h00 + B00
    assert h[1, 1] == pytest.approx(h00 + (A[0, 0] + A[1, 0] + B[0, 0] + B[0, 1]) / 2, abs=1e-13)
    assert len(result.root_pixels) == 4
    # Eq 17, 19 (and 21, 23 for every row): the even and odd cycles.
    for j in range(rows):
        np.testing.assert_allclose(h[j, 2::2], h[j, 0] + np.cumsum(A[j, 1:-1:2]), atol=1e-12)
        np.testing.assert_allclose(h[j, 3::2], h[j, 1] + np.cumsum(A[j, 2:-1:2]), atol=1e-12)
    # Rows j ≥ 2 start from two rows before: h_{0,j} = h_{0,j-2} + B_{0,j-1}, same for i = 1.
    np.testing.assert_allclose(h[2:, 0], h[:-2, 0] + B[1:-1, 0], atol=1e-12)
    np.testing.assert_allclose(h[2:, 1], h[:-2, 1] + B[1:-1, 1], atol=1e-12)
    # Eq 18, 20 (22, 24): the residuals are the sums of A over odd and over even i.
    row_res = seed_frame(np.asarray(result.row_residuals), disc.y_axis)
    assert row_res.shape == (rows, 2)
    expected = np.stack([A[:, 0::2].sum(axis=1), A[:, 1::2].sum(axis=1)], axis=1)
    np.testing.assert_allclose(np.sort(row_res, axis=1), np.sort(expected, axis=1), atol=1e-12)
    col_res = np.asarray(result.column_residuals)
    col_expected = np.stack([B[0::2].sum(axis=0), B[1::2].sum(axis=0)], axis=0)
    np.testing.assert_allclose(np.sort(col_res, axis=0), np.sort(col_expected, axis=0), atol=1e-12)
    if quantized:
        assert np.abs(row_res).max() > 1e-4
    else:
        assert np.abs(row_res).max() < 1e-12


def test_h00_and_user_constants():
    """h00 is a parameter of the method; given constants land on the root pixels."""
    disc = hr.Discretization("centred", "wrap", 2.0, y_axis="up")
    h = np.random.default_rng(22).standard_normal((6, 6))
    normals = jnp.asarray(reference_normals(h, "centred", "wrap", (2.0, 2.0), "up", False))
    shifted = _telescope(normals, disc, hr.Telescoping(h00=2.5))
    assert float(shifted.height[-1, 0]) == 2.5  # h_{0,0}: y up, so the bottom-left pixel
    assert "2.5" in shifted.gauge
    roots = _roots(disc, (6, 6))
    assert sorted(roots) == sorted([(5, 0), (5, 1), (4, 0), (4, 1)])  # h00, h10, h01, h11
    constants = np.array([h[r, c] for r, c in roots])
    # Given constants, batched with the maps: exact, and shifted with the constants.
    both = _telescope(
        jnp.stack([normals, normals]), disc, hr.Telescoping(), jnp.asarray(np.stack([constants, constants + 1]))
    )
    np.testing.assert_allclose(both.height[0], h, atol=1e-12)
    np.testing.assert_allclose(both.height[1], h + 1, atol=1e-12)


@pytest.mark.parametrize("cols", [5, 7])
def test_odd_centred_wrap_merges_the_parity_cycles(cols):
    """On an odd width the even and odd cycles of Section 3.2 are one: one constant and one
    condition per row along x (Eq 18 and Eq 20 merge into the sum of all A)."""
    disc = hr.Discretization("centred", "wrap", 1.0)
    shape = (6, cols)
    assert hr.null_space(disc, shape).dimension == 2  # x: 1 (odd), y: 2 (even)
    rng = np.random.default_rng(23)
    normals = rng.normal(0.0, 0.2, (*shape, 3))
    normals[..., 2] = 1.0
    result = _telescope(jnp.asarray(normals), disc)
    A = -normals[..., 0] / normals[..., 2]
    assert result.row_residuals.shape == (6, 1)
    # The single x cycle visits every sample twice (i, i+2, ..., wrapping): its condition is
    # the sum of all A over the row.
    np.testing.assert_allclose(result.row_residuals[:, 0], A.sum(axis=1), atol=1e-12)
