"""Slopes in (`reconstruct_slopes`) and the survey's measure (`rmse`), in float64 against
independent truth: `numpy.gradient`, differences written here by hand, and errors by hand."""

import numpy as np
import pytest

import heightrecon as hr

pytestmark = pytest.mark.usefixtures("x64")


def _surface(shape=(23, 31), seed=0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0 : shape[0], 0 : shape[1]] / 10.0
    return np.sin(1.3 * x + 0.4) * np.cos(0.7 * y) + 0.3 * x * y + 0.01 * rng.normal(size=shape)


def _modulo_mean(a, b, inside=None) -> float:
    inside = np.ones(np.shape(b), bool) if inside is None else inside
    e = np.asarray(a)[inside] - np.asarray(b)[inside]
    return float(np.sqrt(np.mean((e - e.mean()) ** 2)))


def test_numpy_gradient_is_centred_differences_with_eq10():
    h = _surface()
    gy, gx = np.gradient(h, 0.5, 0.25)  # rows spaced 0.5, columns 0.25
    result = hr.reconstruct_slopes(gx, gy, "centred", "extrapolate", spacing=(0.25, 0.5))
    assert _modulo_mean(result.height, h) < 1e-10


def test_one_sided_slopes_by_hand():
    h = _surface()
    gx = np.zeros_like(h)
    gy = np.zeros_like(h)
    gx[:, :-1] = np.diff(h, axis=1) / 2.0  # free boundary: the last column has no equation
    gy[:-1] = np.diff(h, axis=0) / 2.0
    result = hr.reconstruct_slopes(gx, gy, "one-sided", "free", spacing=2.0)
    assert _modulo_mean(result.height, h) < 1e-10
    assert result.method == "dct"


def test_y_up_reads_the_rows_the_other_way():
    h = _surface()
    gy, gx = np.gradient(h)
    result = hr.reconstruct_slopes(gx, -gy, "centred", "extrapolate", y_axis="up")
    assert _modulo_mean(result.height, h) < 1e-10


def test_masked_slopes_may_be_nan_outside():
    h = _surface((30, 30))
    gy, gx = np.gradient(h)
    yy, xx = np.mgrid[0:30, 0:30]
    inside = (yy - 14.5) ** 2 + (xx - 14.5) ** 2 < 12**2
    far = ~np.pad(inside, 1)[:-2, 1:-1] & ~np.pad(inside, 1)[2:, 1:-1] & ~inside
    gx, gy = np.where(far, np.nan, gx), np.where(far, np.nan, gy)
    result = hr.reconstruct_slopes(gx, gy, "one-sided", "free", mask=inside)
    height = np.asarray(result.height)
    assert np.isnan(height[~inside]).all()
    gx1, gy1 = np.zeros_like(h), np.zeros_like(h)
    gx1[:, :-1], gy1[:-1] = np.diff(h, axis=1), np.diff(h, axis=0)
    exact = hr.reconstruct_slopes(
        np.where(far, np.nan, gx1), np.where(far, np.nan, gy1), "one-sided", "free", mask=inside
    )
    assert _modulo_mean(exact.height, h, inside) < 1e-8
    # Centred differences under a mask leave one constant per parity class of each component.
    disc = hr.Discretization("centred", "extrapolate", spacing=1.0)
    assert float(hr.rmse(result.height, h, mask=inside)) > 1e-3  # one-sided fits to centred slopes
    centred = hr.reconstruct_slopes(gx, gy, "centred", "extrapolate", mask=inside)
    assert float(hr.rmse(centred.height, h, mask=inside, remove="null space", disc=disc)) < 1e-8


@pytest.mark.filterwarnings("ignore::heightrecon.CheckerboardWarning")
@pytest.mark.parametrize(
    "given, fix",
    [
        ("swapped", "swap them"),
        ("y reversed", "pass y_axis='up'"),
    ],
)
def test_misread_slopes_warn_and_name_the_fix(given, fix):
    h = _surface((40, 44))
    gy, gx = np.gradient(h)
    fields = {"swapped": (gy, gx), "y reversed": (gx, -gy)}
    with pytest.warns(hr.SlopesWarning, match=rf"\({given}: .*{fix}"):
        hr.reconstruct_slopes(*fields[given], "centred", "extrapolate")


@pytest.mark.filterwarnings("ignore::heightrecon.CheckerboardWarning")
@pytest.mark.parametrize("factor", [0.5, 4.0])
def test_a_component_in_other_units_warns_and_names_the_fix(factor):
    """gy given per a spacing other than gx's (here `factor` times its true value): the reading
    that undoes it, gy × 1/factor, is far more integrable, and the warning names the spacing."""
    h = _surface((40, 44))
    gy, gx = np.gradient(h)
    with pytest.warns(hr.SlopesWarning, match=rf"gy × {1 / factor:g} fits them.*spacing=\(Δx, Δy\)"):
        hr.reconstruct_slopes(gx, factor * gy, "centred", "extrapolate")


def test_slopes_as_given_do_not_warn(recwarn):
    h = _surface((40, 44))
    gy, gx = np.gradient(h)
    hr.reconstruct_slopes(gx, gy, "centred", "extrapolate")
    assert not [w for w in recwarn if issubclass(w.category, hr.SlopesWarning)]


def test_bad_slopes_are_named():
    with pytest.raises(ValueError, match="one shape"):
        hr.reconstruct_slopes(np.zeros((4, 5)), np.zeros((5, 4)))
    with pytest.raises(ValueError, match="gx"):
        hr.reconstruct_slopes(np.full((6, 6), np.nan), np.zeros((6, 6)))
    with pytest.raises(ValueError, match="y_axis"):
        hr.reconstruct_slopes(np.zeros((6, 6)), np.zeros((6, 6)), y_axis="north")


def test_rmse_removes_the_best_constant_over_the_mask():
    rng = np.random.default_rng(2)
    truth, estimate = rng.normal(size=(2, 12, 13))
    inside = rng.random((12, 13)) > 0.3
    estimate = np.where(inside, estimate, np.nan)
    e = estimate[inside] - truth[inside]
    by_hand = np.sqrt(np.mean((e - e.mean()) ** 2))
    np.testing.assert_allclose(float(hr.rmse(estimate, truth, mask=inside)), by_hand, rtol=1e-12)
    np.testing.assert_allclose(float(hr.rmse(estimate + 5.0, truth, mask=inside)), by_hand, rtol=1e-12)


def test_rmse_modulo_the_null_space_removes_every_free_constant():
    disc = hr.Discretization("centred", "free")
    truth = _surface((10, 11))
    parity = (np.arange(10)[:, None] % 2) * 2 + np.arange(11)[None, :] % 2
    shifted = truth + np.array([0.5, -1.0, 2.0, 0.25])[parity]  # one constant per parity class
    assert float(hr.rmse(shifted, truth, remove="null space", disc=disc)) < 1e-12
    assert float(hr.rmse(shifted, truth)) > 0.5  # one constant is not enough
    np.testing.assert_allclose(
        float(hr.rmse(shifted + _surface((10, 11), 3), truth, remove="null space", disc=disc)),
        float(hr.rmse_modulo_null_space(shifted + _surface((10, 11), 3), truth, disc)),
        rtol=1e-12,
    )
    with pytest.raises(ValueError, match="pass disc="):
        hr.rmse(shifted, truth, remove="null space")
    with pytest.raises(ValueError, match="remove must be"):
        hr.rmse(shifted, truth, remove="median")


@pytest.mark.parametrize("scheme, boundary", [("one-sided", "free"), ("centred", "wrap"), ("pixel-centred", "free")])
def test_gradient_through_reconstruct_slopes_matches_finite_differences(scheme, boundary):
    """reconstruct_slopes sits inside optimisation pipelines: d(loss)/d(gx) by JAX against
    central finite differences."""
    import jax
    import jax.numpy as jnp

    rng = np.random.default_rng(5)
    gx, gy = rng.normal(size=(2, 9, 10))
    weights = jnp.asarray(rng.normal(size=(9, 10)))

    def loss(x):
        height = hr.reconstruct_slopes(x, jnp.asarray(gy), scheme, boundary).height
        return jnp.sum(weights * height)

    grad = np.asarray(jax.grad(loss)(jnp.asarray(gx)))
    direction = rng.normal(size=gx.shape)
    step = 1e-6
    numeric = (float(loss(jnp.asarray(gx + step * direction))) - float(loss(jnp.asarray(gx - step * direction)))) / (
        2 * step
    )
    np.testing.assert_allclose(np.sum(grad * direction), numeric, rtol=1e-6)


def _trapezoid_dense(gx, gy, boundary, y_axis, inside=None) -> np.ndarray:
    """The survey's quadratic functional written by hand: one equation
    ``h[b] - h[a] = (g[a] + g[b]) / 2`` per pair of neighbours ``a → b`` (along x, and along y in
    the direction y grows), the wrap-around pair too under ``"wrap"``, the last pair twice under
    Eq 7 (``"extrapolate"``); only pairs inside `inside` count. Solved by lstsq (minimum norm)."""
    rows_n, cols_n = gx.shape
    inside = np.ones(gx.shape, bool) if inside is None else inside
    index = np.arange(gx.size).reshape(gx.shape)
    rows, rhs = [], []

    def pairs(n):
        out = [(i, i + 1) for i in range(n - 1)]
        if boundary == "wrap":
            out.append((n - 1, 0))
        if boundary == "extrapolate":
            out.append((n - 2, n - 1))
        return out

    for r in range(rows_n):
        for a, b in pairs(cols_n):
            if inside[r, a] and inside[r, b]:
                rows.append((index[r, b], index[r, a]))
                rhs.append((gx[r, a] + gx[r, b]) / 2)
    for c in range(cols_n):
        for a, b in pairs(rows_n):
            if y_axis == "up":  # y grows up the rows: row n-1 is the lowest y
                a, b = rows_n - 1 - a, rows_n - 1 - b
            if inside[a, c] and inside[b, c]:
                rows.append((index[b, c], index[a, c]))
                rhs.append((gy[a, c] + gy[b, c]) / 2)
    matrix = np.zeros((len(rows), gx.size))
    for k, (plus, minus) in enumerate(rows):
        matrix[k, plus] += 1
        matrix[k, minus] -= 1
    solution, *_ = np.linalg.lstsq(matrix, np.asarray(rhs), rcond=None)
    return solution.reshape(gx.shape)


@pytest.mark.parametrize("y_axis", ["down", "up"])
@pytest.mark.parametrize("boundary", ["free", "extrapolate", "wrap"])
def test_pixel_centred_slopes_are_the_trapezoid_functional(boundary, y_axis):
    rng = np.random.default_rng(2)
    gx, gy = rng.normal(size=(2, 9, 11))
    result = hr.reconstruct_slopes(gx, gy, boundary=boundary, y_axis=y_axis)  # pixel-centred by default
    assert _modulo_mean(result.height, _trapezoid_dense(gx, gy, boundary, y_axis)) < 1e-10


def test_pixel_centred_masked_slopes_with_nan_outside():
    rng = np.random.default_rng(4)
    gx, gy = rng.normal(size=(2, 14, 13))
    yy, xx = np.mgrid[0:14, 0:13]
    inside = (yy - 6.5) ** 2 + (xx - 6) ** 2 < 6**2
    result = hr.reconstruct_slopes(np.where(inside, gx, np.nan), np.where(inside, gy, np.nan), mask=inside)
    expected = _trapezoid_dense(gx, gy, "free", "down", inside)
    assert _modulo_mean(result.height, expected, inside) < 1e-10
    assert result.method == "cg"


def test_pixel_centred_is_the_survey_s_hand_averaging():
    """The default call on slopes as given equals one-sided differences on the slopes averaged by
    hand as the survey's users do, ``gx = (q + roll(q, -1, 1)) / 2``."""
    rng = np.random.default_rng(8)
    gx, gy = rng.normal(size=(2, 12, 10))
    averaged = hr.reconstruct_slopes(
        (gx + np.roll(gx, -1, 1)) / 2, (gy + np.roll(gy, -1, 0)) / 2, "one-sided", "free"
    ).height
    np.testing.assert_allclose(np.asarray(hr.reconstruct_slopes(gx, gy).height), np.asarray(averaged), atol=1e-12)


def test_pixel_centred_analytic_slopes_beat_differences_half_a_pixel_off():
    """Analytic slopes sampled at the pixels: the trapezoid rule is second-order accurate, a
    one-sided difference fitted to the slope at its first sample is first-order."""
    y, x = np.mgrid[0:40, 0:48] / 8.0
    h = np.sin(x) * np.cos(0.8 * y)
    gx, gy = np.cos(x) * np.cos(0.8 * y) / 8.0, -0.8 * np.sin(x) * np.sin(0.8 * y) / 8.0  # per pixel
    centred = _modulo_mean(hr.reconstruct_slopes(gx, gy).height, h)
    one_sided = _modulo_mean(hr.reconstruct_slopes(gx, gy, "one-sided").height, h)
    assert centred < 0.05 * one_sided, (centred, one_sided)
