"""The forward model: heights → slopes → unit normals (Eq 1, 4, 6), RGB → intensity (Section 2.5),
and the order of accuracy of both difference schemes."""

import functools
import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import COMBINATIONS, apply_each, eq1_normals, ghost_gradient, reference_normals

import heightrecon as hr

pytestmark = pytest.mark.usefixtures("x64")


@functools.partial(jax.jit, static_argnums=1)
def _normals(h, disc):
    return hr.normals_from_height(h, disc)


def seed_normals(p, q, left_handed):
    """Eq 4 / Eq 6 written out: (-σ dx, -σ dy, 1) / sqrt(1 + (σ dx)² + (σ dy)²); +σ if
    left-handed (Section 2.3). `p`, `q` are the scaled differences σ dx, σ dy."""
    return eq1_normals(p, q, 1.0 if left_handed else -1.0)


def test_normals_match_eq4_eq6():
    """Every scheme × boundary × y axis × handedness, against Eq 4 / Eq 6 on the ghost-cell
    slopes; unit length, z > 0."""
    scale = (4.0, 2.5)
    discs = tuple(hr.Discretization(s, b, scale, left_handed=left, y_axis=y) for s, b, y, left in COMBINATIONS)
    h = np.random.default_rng(11).uniform(0, 1, (5, 6))
    for (scheme, boundary, y_axis, left), n in zip(
        COMBINATIONS, apply_each(hr.normals_from_height, jnp.asarray(h), discs), strict=False
    ):
        n = np.asarray(n)
        p, q = ghost_gradient(h, scheme, boundary, scale, y_axis, fill=True)
        np.testing.assert_allclose(
            n, seed_normals(p, q, left), rtol=0, atol=1e-14, err_msg=f"{scheme} {boundary} y {y_axis} left {left}"
        )
        np.testing.assert_allclose(np.linalg.norm(n, axis=-1), 1.0, atol=1e-14)
        assert np.all(n[..., 2] > 0)


def test_normals_written_out_for_the_seed_listing():
    """The seed's listing (Section 2.5) on a small image, with indices as it writes them:
    fDHDX = 4 (h[x+1] - h[x-1]), fDHDY = 4 (h[y+1] - h[y-1]) with y up the image, no minus sign."""
    h = np.random.default_rng(12).uniform(0, 1, (5, 6))
    rows, cols = h.shape
    expected = np.zeros((rows, cols, 3))

    def at(yy, xx):
        return h[rows - 1 - (yy % rows), xx % cols]

    for row in range(rows):
        y = rows - 1 - row  # the listing's y counts from the bottom row
        for x in range(cols):
            dhdx = 4 * (at(y, x + 1) - at(y, x - 1))
            dhdy = 4 * (at(y + 1, x) - at(y - 1, x))
            v = np.array([dhdx, dhdy, 1.0])
            expected[row, x] = v / np.linalg.norm(v)
    n = hr.normals_from_height(h, hr.seed_example())
    np.testing.assert_allclose(n, expected, rtol=0, atol=1e-14)


def test_left_handed_is_the_normal_map_of_minus_h():
    """Section 2.3: using +σ is the same as negating the height field."""
    h = jnp.asarray(np.random.default_rng(13).standard_normal((6, 5)))
    right = hr.Discretization("centred", "duplicate", 3.0)
    left = right.replace(left_handed=True)
    (of_left,) = apply_each(hr.normals_from_height, h, (left,))
    (of_minus,) = apply_each(hr.normals_from_height, -h, (right,))
    np.testing.assert_allclose(of_left, of_minus, atol=1e-15)


def _slopes_and_normals(h, disc):
    return hr.height_gradient(h, disc), hr.normals_from_height(h, disc)


def test_dtype_is_kept():
    """float32 heights give float32 slopes and normals, float64 give float64, even with x64 on,
    for every scheme and boundary (Eq 10's factor 2 once promoted float32 to float64)."""
    discs = tuple(
        hr.Discretization(s, b, 2.0, y_axis="up")
        for s, b in itertools.product(["one-sided", "centred"], ["wrap", "extrapolate", "duplicate", "free"])
    )
    h = np.random.default_rng(14).standard_normal((5, 6))
    for dtype in (jnp.float32, jnp.float64):
        for disc, ((p, q), n) in zip(discs, apply_each(_slopes_and_normals, jnp.asarray(h, dtype), discs), strict=True):
            assert p.dtype == q.dtype == n.dtype == dtype, (disc, dtype)
    # And eagerly, on the rule whose boundary coefficient is not 1.
    p, q = hr.height_gradient(jnp.asarray(h, jnp.float32), hr.Discretization("centred", "extrapolate"))
    assert p.dtype == q.dtype == jnp.float32


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_huge_slopes_give_unit_normals(dtype):
    """Eq 1 where ``p² + q²`` overflows the dtype (slopes above ~1e19 in float32, ~1e154 in
    float64): the normals came out of length 0 (float32 heights of 1e20); beside them, ordinary
    slopes keep the plain formula's values."""
    top = float(np.sqrt(np.finfo(dtype).max))
    p = np.array([[3 * top, -top / 2, 5.0, 0.0, 2 * top]], dtype)
    q = np.array([[top, 4 * top, 1e3, 0.0, -2 * top]], dtype)
    n = np.asarray(hr.normals_from_slopes(p, q, hr.Discretization("centred", "wrap")))
    assert n.dtype == dtype
    # The truth in exact rational steps: scaled by the largest component in float64 or wider.
    wide = np.longdouble
    pw, qw = p.astype(wide), q.astype(wide)
    m = np.maximum(np.maximum(np.abs(pw), np.abs(qw)), 1)
    length = np.sqrt((pw / m) ** 2 + (qw / m) ** 2 + (1 / m) ** 2)
    truth = np.stack([-pw / m / length, -qw / m / length, 1 / m / length], axis=-1)
    np.testing.assert_allclose(n, truth.astype(np.float64), rtol=4 * np.finfo(dtype).eps, atol=0)
    np.testing.assert_allclose(np.linalg.norm(n.astype(np.float64), axis=-1), 1.0, rtol=4 * np.finfo(dtype).eps)
    plain = eq1_normals(p[:, 2:4].astype(np.float64), q[:, 2:4].astype(np.float64), -1.0)
    np.testing.assert_allclose(n[:, 2:4], plain, rtol=np.finfo(dtype).eps)


def test_jit_with_static_discretization():
    disc = hr.Discretization("centred", "wrap", 4.0, left_handed=True, y_axis="up")
    h = np.random.default_rng(15).uniform(0, 1, (6, 6))
    traces = []

    def traced(h, disc):
        traces.append(disc)
        return hr.normals_from_height(h, disc)

    jitted = jax.jit(traced, static_argnums=1)
    a = jitted(h, disc)
    b = jitted(h, hr.seed_example().replace(scale=4.0))  # equal, not identical: no retrace
    assert len(traces) == 1
    np.testing.assert_allclose(a, reference_normals(h, "centred", "wrap", (4.0, 4.0), "up", True), atol=1e-15)
    np.testing.assert_array_equal(a, b)
    jitted(h, disc.replace(scale=2.0))  # a different discretization compiles anew
    assert len(traces) == 2


def test_eager_array_functions_compile_one_program_each(lowered_programs):
    """The public array functions called eagerly on a new shape compile one program each (a
    program is counted when it is lowered, whether or not a cache then holds its binary), not
    one per slice and sum: a first call costs one compilation."""
    shape = (9, 13)  # a shape no other test of these functions uses
    rng = np.random.default_rng(3)
    h, truth = (rng.standard_normal(shape) for _ in range(2))
    calls = {
        "height_gradient": lambda disc: hr.height_gradient(h, disc),
        "divergence": lambda disc: hr.divergence(h, truth, disc),
        "normals_from_slopes": lambda disc: hr.normals_from_slopes(h, truth, disc),
        "slopes_from_normals": lambda disc: hr.slopes_from_normals(hr.normals_from_slopes(h, truth, disc), disc),
        "rmse_modulo_null_space": lambda disc: hr.rmse_modulo_null_space(h, truth, disc),
        "rmse": lambda disc: hr.rmse(h, truth, mask=h > -1.5, remove="null space", disc=disc.replace(scheme="centred")),
        "project_out": lambda disc: hr.null_space(disc, shape).project_out(h),
        "normals_from_depth": lambda disc: hr.normals_from_depth(np.exp(h / 10), hr.Camera(50.0, 50.0, 6.0, 4.0)),
    }
    for disc in (hr.Discretization("centred", "extrapolate", 4.0), hr.Discretization("sobel", "free", 4.0)):
        for name, call in calls.items():
            before = lowered_programs()
            jax.block_until_ready(call(disc))
            expected = 2 if name == "slopes_from_normals" else 1  # the normals are made first
            assert lowered_programs() - before <= expected, (name, disc.scheme, lowered_programs() - before)


def test_batched_normals():
    disc = hr.Discretization("one-sided", "free", (1.0, 2.0))
    h = np.random.default_rng(16).standard_normal((2, 4, 5))
    n = _normals(jnp.asarray(h), disc)
    assert n.shape == (2, 4, 5, 3)
    for k in range(2):
        p, q = ghost_gradient(h[k], "one-sided", "free", (1.0, 2.0), "down", fill=True)
        np.testing.assert_allclose(n[k], seed_normals(p, q, False), atol=1e-14)


# --------------------------------------------------------------------------------------------
# Order of accuracy on a smooth periodic surface.
# --------------------------------------------------------------------------------------------

SIZES = (16, 32, 64, 128)


ACCURACY_CASES = tuple(itertools.product(["one-sided", "centred"], ["down", "up"]))


@functools.cache
def _slope_errors():
    """Max error of the discrete slopes of H = sin(2πx) cos(2πy) against H_x, H_y on the periodic
    grid x = i/n, y = j/n (Δ = 1/n, wrap-around), for each n and each (scheme, y axis)."""
    errors = {case: [] for case in ACCURACY_CASES}
    for n in SIZES:
        x = np.arange(n) / n
        X, Y = {}, {}
        for y_axis in ("down", "up"):
            rows = np.arange(n)
            y = (rows if y_axis == "down" else n - 1 - rows) / n  # y of each image row
            X[y_axis], Y[y_axis] = np.meshgrid(x, y)
        discs = tuple(
            hr.Discretization(scheme, "wrap", spacing=1.0 / n, y_axis=y_axis) for scheme, y_axis in ACCURACY_CASES
        )
        # The same samples H(x, y) in both frames: y up stores the rows in the other order.
        H = np.sin(2 * np.pi * X["down"]) * np.cos(2 * np.pi * Y["down"])
        H_up = np.sin(2 * np.pi * X["up"]) * np.cos(2 * np.pi * Y["up"])
        for (scheme, y_axis), disc in zip(ACCURACY_CASES, discs, strict=True):
            grid = H if y_axis == "down" else H_up
            ((p, q),) = apply_each(hr.height_gradient, jnp.asarray(grid, jnp.float64), (disc,))
            assert p.dtype == jnp.float64
            Xa, Ya = X[y_axis], Y[y_axis]
            Hx = 2 * np.pi * np.cos(2 * np.pi * Xa) * np.cos(2 * np.pi * Ya)
            Hy = -2 * np.pi * np.sin(2 * np.pi * Xa) * np.sin(2 * np.pi * Ya)
            errors[(scheme, y_axis)].append(max(np.abs(np.asarray(p) - Hx).max(), np.abs(np.asarray(q) - Hy).max()))
    return {case: np.asarray(e) for case, e in errors.items()}


@pytest.mark.parametrize("scheme, order", [("one-sided", 1.0), ("centred", 2.0)])
@pytest.mark.parametrize("y_axis", ["down", "up"])
def test_order_of_accuracy(scheme, order, y_axis):
    """Error falls as h¹ (one-sided) and h² (centred): the slope of log error against log Δ."""
    errors = _slope_errors()[(scheme, y_axis)]
    slope, _ = np.polyfit(np.log(1.0 / np.asarray(SIZES)), np.log(errors), 1)
    assert slope == pytest.approx(order, abs=0.15), (errors, slope)
    assert np.all(np.diff(errors) < 0)


def test_spacing_gives_scale():
    """σ = 1/Δ for one-sided and 1/(2Δ) for centred differences: with spacing Δ the slope of the
    plane h = a x + b y is exact for both schemes (interior)."""
    n = 8
    dx, dy = 0.25, 0.5
    a, b = 0.7, -1.3
    cols, rows = np.meshgrid(np.arange(n), np.arange(n))
    h = a * dx * cols + b * dy * rows  # y down: y = row · Δy
    discs = tuple(
        hr.Discretization(scheme, boundary, spacing=(dx, dy))
        for scheme in ("one-sided", "centred")
        for boundary in ("extrapolate", "duplicate", "free")
    )
    assert discs[0].scale == (1 / dx, 1 / dy) and discs[3].scale == (1 / (2 * dx), 1 / (2 * dy))
    for p, q in apply_each(hr.height_gradient, jnp.asarray(h), discs):
        np.testing.assert_allclose(p, a, atol=1e-12)
        np.testing.assert_allclose(q, b, atol=1e-12)


# --------------------------------------------------------------------------------------------
# Intensity (Section 2.5).
# --------------------------------------------------------------------------------------------


def test_intensity_weights_and_mu():
    rng = np.random.default_rng(17)
    weights = np.array([0.2125, 0.7154, 0.0721])
    rgb8 = rng.integers(0, 256, (4, 5, 3), dtype=np.uint8)
    np.testing.assert_allclose(hr.intensity(rgb8), rgb8.astype(float) @ weights / 255, rtol=1e-15)
    rgb16 = rng.integers(0, 65536, (4, 5, 4), dtype=np.uint16)  # alpha ignored
    np.testing.assert_allclose(hr.intensity(rgb16), rgb16[..., :3].astype(float) @ weights / 65535, rtol=1e-15)
    rgb12 = rng.integers(0, 4096, (3, 3, 3)).astype(np.int32)
    np.testing.assert_allclose(hr.intensity(rgb12, bits=12), rgb12 @ weights / 4095, rtol=1e-15)
    rgbf = rng.uniform(0, 1, (3, 4, 3))
    np.testing.assert_allclose(hr.intensity(rgbf), rgbf @ weights, rtol=1e-15)
    white = np.full((1, 1, 3), 255, np.uint8)
    assert float(hr.intensity(white)[0, 0]) == pytest.approx(1.0, abs=1e-12)


def test_intensity_dtype():
    rgb8 = np.zeros((2, 2, 3), np.uint8)
    assert hr.intensity(rgb8).dtype == jnp.float64  # the default float dtype (x64 here)
    assert hr.intensity(np.zeros((2, 2, 3), np.float32)).dtype == jnp.float32
    with jax.enable_x64(False):
        assert hr.intensity(rgb8).dtype == jnp.float32
