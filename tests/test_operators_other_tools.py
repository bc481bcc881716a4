"""The operators other tools use (issue 16): Sobel, Scharr, Prewitt and the spectral derivative.

Each is checked, in float64, against an independent implementation of its forward model
(`scipy.ndimage`, a hand-padded numpy correlation, `numpy.fft`), its dense matrix against the
matrix-free ``D`` and ``Dᵀ``, its null space against the SVD of that matrix, and its least squares
(FFT under wrap-around, CG otherwise) against the minimum-norm `numpy.linalg.lstsq`. The float32
behaviour users see is in `test_operators_other_tools_float32.py`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.ndimage
from conftest import disk_mask, masked_lstsq

import heightrecon as hr
from heightrecon._gradient import divergence, gradient, valid_mask
from heightrecon._solvers.cg import masked_smoothing_weight

pytestmark = pytest.mark.usefixtures("x64")

SMOOTHED = ("sobel", "scharr", "prewitt")
BOUNDARIES = ("wrap", "extrapolate", "duplicate", "free")
#: Every new (scheme, boundary).
CASES = (*((s, b) for s in SMOOTHED for b in BOUNDARIES), ("spectral", "wrap"))
TAPS = {"sobel": (1, 2, 1), "scharr": (3, 10, 3), "prewitt": (1, 1, 1)}


def _ids(case):
    return "-".join(case)


def _height(shape, seed=0):
    return np.random.default_rng(seed).standard_normal(shape)


def _raw_slopes(h, disc):
    p, q = hr.height_gradient(h, disc)
    sx, sy = disc.scale
    return np.asarray(p) / sx, np.asarray(q) / sy


def _ghost_pad(h, boundary):
    """`h` padded by one ghost sample on every side, axis by axis, by the seed's rules."""
    if boundary == "wrap":
        return np.pad(h, 1, mode="wrap")
    out = h
    for axis in (0, 1):
        out = np.moveaxis(out, axis, 0)
        if boundary == "extrapolate":  # Eq 10
            low, high = 2 * out[0] - out[1], 2 * out[-1] - out[-2]
        else:  # Eq 9
            low, high = out[0] + out[1] - out[2], out[-1] + out[-2] - out[-3]
        out = np.moveaxis(np.concatenate([low[None], out, high[None]]), 0, axis)
    return out


def _correlate_reference(h, scheme, boundary):
    """Raw x and y slopes: ``[-1, 0, 1]`` along the axis and the normalised taps across, on the
    ghost-padded grid (numpy only)."""
    taps = np.asarray(TAPS[scheme], float)
    kernel = np.outer(taps / taps.sum(), [-1.0, 0.0, 1.0])  # rows: y taps; columns: x difference
    padded = _ghost_pad(h, boundary)
    p = scipy.ndimage.correlate(padded, kernel, mode="constant")[1:-1, 1:-1]
    q = scipy.ndimage.correlate(padded, kernel.T, mode="constant")[1:-1, 1:-1]
    return p, q


@pytest.mark.parametrize("scheme", ["sobel", "prewitt"])
def test_wrap_forward_matches_scipy_filter(scheme):
    h = _height((9, 12))
    disc = hr.Discretization(scheme, "wrap")
    p, q = _raw_slopes(h, disc)
    filt = getattr(scipy.ndimage, scheme)
    norm = sum(TAPS[scheme])
    np.testing.assert_allclose(p, filt(h, axis=1, mode="wrap") / norm, atol=1e-13)
    np.testing.assert_allclose(q, filt(h, axis=0, mode="wrap") / norm, atol=1e-13)


def test_scharr_matches_scipy_correlate():
    h = _height((8, 10), 1)
    disc = hr.Discretization("scharr", "wrap")
    p, q = _raw_slopes(h, disc)
    kernel = np.outer([3, 10, 3], [-1, 0, 1]) / 16
    np.testing.assert_allclose(p, scipy.ndimage.correlate(h, kernel, mode="wrap"), atol=1e-13)
    np.testing.assert_allclose(q, scipy.ndimage.correlate(h, kernel.T, mode="wrap"), atol=1e-13)


@pytest.mark.parametrize("scheme", SMOOTHED)
@pytest.mark.parametrize("boundary", ["extrapolate", "duplicate", "free"])
def test_other_boundaries_forward(scheme, boundary):
    h = _height((7, 9), 2)
    disc = hr.Discretization(scheme, boundary)
    p, q = _raw_slopes(h, disc)
    # The interior, where no ghost is read, is the plain filter.
    filt = getattr(scipy.ndimage, scheme, None)
    if filt is not None:
        norm = sum(TAPS[scheme])
        np.testing.assert_allclose(p[1:-1, 1:-1], filt(h, axis=1)[1:-1, 1:-1] / norm, atol=1e-13)
    if boundary == "free":
        # The forward model copies the neighbouring slope where the taps miss a sample.
        ref_p, ref_q = _correlate_reference(h, scheme, "extrapolate")
        inner = (slice(1, -1), slice(1, -1))
        np.testing.assert_allclose(p[inner], ref_p[inner], atol=1e-13)
        np.testing.assert_allclose(p[0], p[1], atol=0)
        np.testing.assert_allclose(p[:, 0], p[:, 1], atol=0)
        np.testing.assert_allclose(q[-1], q[-2], atol=0)
        return
    ref_p, ref_q = _correlate_reference(h, scheme, boundary)
    np.testing.assert_allclose(p, ref_p, atol=1e-13)
    np.testing.assert_allclose(q, ref_q, atol=1e-13)


def test_taps_010_would_be_centred():
    """The smoothed operators keep the centred difference's scale: σ times h[e+1] - h[e-1]."""
    h = _height((6, 7), 3)
    sobel = hr.Discretization("sobel", "wrap", 2.0)
    centred = hr.Discretization("centred", "wrap", 2.0)
    p_s, _ = hr.height_gradient(h, sobel)
    p_c, _ = hr.height_gradient(h, centred)
    smoothed = 0.25 * np.roll(p_c, 1, 0) + 0.5 * np.asarray(p_c) + 0.25 * np.roll(p_c, -1, 0)
    np.testing.assert_allclose(p_s, smoothed, atol=1e-13)
    assert sobel.spacing == centred.spacing
    assert hr.Discretization("spectral", "wrap", spacing=0.5).scale == (2.0, 2.0)


@pytest.mark.parametrize("shape", [(8, 10), (7, 9)])
def test_spectral_matches_numpy_fft(shape):
    h = _height(shape, 4)
    disc = hr.Discretization("spectral", "wrap", (1.5, 0.5))
    p, q = hr.height_gradient(h, disc)

    def derivative(x, axis):
        n = x.shape[axis]
        omega = 2 * np.pi * np.fft.fftfreq(n)
        if n % 2 == 0:
            omega[n // 2] = 0.0
        shape_ = [1, 1]
        shape_[axis] = n
        return np.real(np.fft.ifft(1j * omega.reshape(shape_) * np.fft.fft(x, axis=axis), axis=axis))

    np.testing.assert_allclose(p, 1.5 * derivative(h, 1), atol=1e-12)
    np.testing.assert_allclose(q, 0.5 * derivative(h, 0), atol=1e-12)
    # Exact on a band-limited periodic surface.
    x = 2 * np.pi * np.arange(shape[1]) / shape[1]
    wave = np.broadcast_to(np.sin(2 * x), shape)
    p, _ = hr.height_gradient(wave, hr.Discretization("spectral", "wrap"))
    np.testing.assert_allclose(p, np.broadcast_to(2 * np.cos(2 * x) * 2 * np.pi / shape[1], shape), atol=1e-12)


def test_spectral_needs_wrap():
    for boundary in ("extrapolate", "duplicate", "free"):
        with pytest.raises(ValueError, match="wrap"):
            hr.Discretization("spectral", boundary)


@pytest.mark.parametrize("y_axis", ["down", "up"])
@pytest.mark.parametrize("case", CASES, ids=_ids)
def test_dense_matrix_matches_matrix_free(case, y_axis):
    scheme, boundary = case
    shape = (6, 7)
    disc = hr.Discretization(scheme, boundary, (1.5, 0.75), y_axis=y_axis)
    d = hr.gradient_matrix(disc, shape)
    rng = np.random.default_rng(5)
    h = rng.standard_normal(shape)
    p, q = gradient(jnp.asarray(h), disc)
    np.testing.assert_allclose(np.concatenate([np.ravel(p), np.ravel(q)]), d @ h.ravel(), atol=1e-12)
    g = rng.standard_normal(2 * h.size)
    back = divergence(jnp.asarray(g[: h.size].reshape(shape)), jnp.asarray(g[h.size :].reshape(shape)), disc)
    np.testing.assert_allclose(np.ravel(back), d.T @ g, atol=1e-12)


#: Null-space dimensions on a 6 x 6 grid, from the SVD (checked below); Sobel's Nyquist lines
#: (H + W modes under wrap-around) dominate.
EXPECTED_DIMENSION_6X6 = {
    ("sobel", "wrap"): 12,
    ("sobel", "extrapolate"): 1,
    ("sobel", "duplicate"): 12,
    ("sobel", "free"): 13,
    ("scharr", "wrap"): 4,
    ("scharr", "extrapolate"): 1,
    ("scharr", "duplicate"): 4,
    ("scharr", "free"): 8,
    ("prewitt", "wrap"): 8,
    ("prewitt", "extrapolate"): 1,
    ("prewitt", "duplicate"): 4,
    ("prewitt", "free"): 8,
    ("spectral", "wrap"): 4,
}


@pytest.mark.parametrize("shape", [(6, 6), (7, 8)])
@pytest.mark.parametrize("case", CASES, ids=_ids)
def test_null_space_matches_svd(case, shape):
    scheme, boundary = case
    disc = hr.Discretization(scheme, boundary, (1.5, 0.75), y_axis="up")
    d = hr.gradient_matrix(disc, shape)
    singular = np.linalg.svd(d, compute_uv=False)
    expected = shape[0] * shape[1] - int(np.sum(singular > 1e-9 * singular[0]))
    ns = hr.null_space(disc, shape)
    assert ns.dimension == expected
    if shape == (6, 6):
        assert ns.dimension == EXPECTED_DIMENSION_6X6[case]
    basis = ns.basis().reshape(ns.dimension, -1)
    np.testing.assert_allclose(basis @ basis.T, np.eye(ns.dimension), atol=1e-10)
    np.testing.assert_allclose(d @ basis.T, 0, atol=1e-10)
    # The heights at the root pixels fix the null-space component.
    rows, cols = np.asarray(ns.root_pixels).T
    assert np.linalg.matrix_rank(basis.reshape(ns.dimension, *shape)[:, rows, cols]) == ns.dimension


#: (scheme, boundary, method): every method and boundary once (each case compiles a solve).
LEAST_SQUARES = (
    ("sobel", "wrap", "fft"),
    ("spectral", "wrap", "fft"),
    ("prewitt", "wrap", "cg"),
    ("sobel", "free", "cg"),
    ("scharr", "duplicate", "cg"),
)


@pytest.mark.parametrize("case", LEAST_SQUARES, ids=_ids)
def test_least_squares_matches_lstsq(case):
    scheme, boundary, method = case
    shape = (8, 7)
    disc = hr.Discretization(scheme, boundary, (1.5, 0.75), left_handed=True)
    d = hr.gradient_matrix(disc, shape)
    rng = np.random.default_rng(6)
    g = d @ rng.standard_normal(d.shape[1]) + 0.05 * rng.standard_normal(d.shape[0])
    reference = np.linalg.lstsq(d, g, rcond=None)[0].reshape(shape)
    p, q = g[: d.shape[1]].reshape(shape), g[d.shape[1] :].reshape(shape)
    normals = hr.normals_from_slopes(jnp.asarray(p), jnp.asarray(q), disc)
    assert hr.choose_method(_outline(normals, disc)).name == ("fft" if boundary == "wrap" else "cg")
    result = hr.reconstruct(normals, disc, method=method)
    # Minimum norm: equal to lstsq outright, not only modulo the null space.
    np.testing.assert_allclose(result.height, reference, atol=1e-9)
    assert float(hr.rmse_modulo_null_space(result.height, reference, disc)) < 1e-10


def _outline(normals, disc):
    return hr.Problem.outline(normals.shape[:-1], normals.dtype, disc)


def test_free_constants_make_it_exact():
    scheme, boundary = "sobel", "free"
    shape = (8, 8)
    disc = hr.Discretization(scheme, boundary, 2.0)
    h = _height(shape, 7)
    normals = hr.normals_from_height(h, disc)
    ns = hr.null_space(disc, shape)
    rows, cols = np.asarray(ns.root_pixels).T
    result = hr.reconstruct(normals, disc, free_constants=h[rows, cols])
    np.testing.assert_allclose(result.height, h, atol=1e-8)
    np.testing.assert_allclose(result.free_constants, h[rows, cols], atol=1e-9)


@pytest.mark.parametrize("scheme", [*SMOOTHED, "spectral"])
def test_telescoping_is_refused(scheme):
    disc = hr.Discretization(scheme, "wrap")
    normals = hr.normals_from_height(_height((6, 6)), disc)
    with pytest.raises(ValueError, match=r"one-sided and centred.*method='fft' or 'cg'"):
        hr.reconstruct(normals, disc, method="telescoping")
    with pytest.raises(ValueError, match=r"method='cg'"):
        hr.reconstruct(normals, hr.Discretization(scheme if scheme != "spectral" else "sobel", "free"), "telescoping")


@pytest.mark.parametrize("y_axis", ["down", "up"])
@pytest.mark.parametrize("boundary", BOUNDARIES)
@pytest.mark.parametrize("scheme", SMOOTHED)
def test_masked_equations_are_the_rows_that_read_only_the_inside(scheme, boundary, y_axis):
    """`valid_mask` under a mask: exactly the rows of the dense matrix that the rule defines and
    whose nonzero coefficients all fall inside (a disc that touches the grid's left edge)."""
    shape = (12, 11)
    disc = hr.Discretization(scheme, boundary, (1.5, 0.75), y_axis=y_axis)
    mask = disk_mask(shape, 4.6)
    mask[2:9, :2] = True
    d = hr.gradient_matrix(disc, shape)
    expected = np.any(d != 0, axis=1) & ~np.any(d[:, ~mask.ravel()] != 0, axis=1)
    valid_p, valid_q = valid_mask(disc, shape, mask)
    np.testing.assert_array_equal(np.concatenate([valid_p.ravel(), valid_q.ravel()]), expected)


@pytest.mark.parametrize("boundary", BOUNDARIES)
@pytest.mark.parametrize("scheme", SMOOTHED)
def test_a_masked_map_is_the_least_squares_of_the_rows_inside(scheme, boundary):
    """The rows that count, the regularizer's and the gauge (the minimum-norm solution: mean 0 on
    each region) against a dense solver, on a disc that touches the grid's left edge."""
    shape = (12, 11)
    disc = hr.Discretization(scheme, boundary, (1.5, 0.75), y_axis="up")
    mask = disk_mask(shape, 4.6)
    mask[2:9, :2] = True
    rng = np.random.default_rng(9)
    p, q = (np.asarray(s) for s in hr.height_gradient(rng.standard_normal(shape), disc))
    p, q = p + 0.05 * rng.standard_normal(shape), q + 0.05 * rng.standard_normal(shape)
    normals = hr.normals_from_slopes(jnp.asarray(p), jnp.asarray(q), disc)
    result = hr.reconstruct(normals, disc, hr.CG(regularization=1e-3), mask=mask)
    reference = masked_lstsq(disc, shape, mask, p, q, 1e-3)
    np.testing.assert_allclose(np.asarray(result.height)[mask], reference[mask], atol=1e-8)
    assert np.all(np.isnan(np.asarray(result.height)[~mask]))
    assert "mean height 0 on each connected region" in result.gauge


def test_a_masked_float_map_is_regularized_enough_to_resolve():
    """Float maps have no quantization step, so the default weight is 0; under a mask the
    smoothed operators' null space needs the regularizer, at a weight CG resolves: the default
    call is the dense solution at `masked_smoothing_weight`."""
    shape = (12, 12)
    disc = hr.Discretization("sobel", "free")
    mask = disk_mask(shape, 5.5)
    h = np.asarray(hr.surfaces.sinusoid(shape))
    result = hr.reconstruct(hr.normals_from_height(h, disc), disc, mask=mask)
    weight = masked_smoothing_weight(disc)
    assert f"lambda = {weight:.3g}" in result.gauge
    p, q = (np.asarray(s) for s in hr.height_gradient(h, disc))
    np.testing.assert_allclose(
        np.asarray(result.height)[mask], masked_lstsq(disc, shape, mask, p, q, weight)[mask], atol=1e-9
    )


def test_every_solve_of_a_masked_smoothed_map_keeps_the_weight_cg_resolves():
    """`masked_smoothing_weight` is CG's floor under a mask (`CG.weight_floor`), so it holds
    wherever the floor does: an explicit weight below it is warned of, and `Consistent`'s steps,
    whose penalty ρ is lowered until ``λ / ρ`` meets the floor, keep at least that weight (an
    8-bit map's default ``λ`` alone, 5e-6, is below it)."""
    from heightrecon._problem import Problem, StaticMask
    from heightrecon._solvers.consistent import _step_method

    shape = (12, 12)
    disc = hr.Discretization("sobel", "free")
    mask = disk_mask(shape, 5.5)
    problem = Problem.outline(shape, jnp.float64, disc, mask=StaticMask(mask), quantization_step=2 / 255)
    floor = masked_smoothing_weight(disc)
    assert hr.CG().weight_floor(problem) == floor
    assert hr.CG().weight(problem) == floor
    step, penalty = _step_method(hr.CG(), problem, hr.Consistent().penalty)
    assert step.weight(problem) >= floor * (1 - 1e-12)
    assert penalty == 1
    h = np.asarray(hr.surfaces.sinusoid(shape))
    with pytest.warns(hr.NumericalPrecisionWarning, match="below the smallest weight"):
        hr.reconstruct(hr.normals_from_height(h, disc), disc, hr.CG(regularization=floor / 10), mask=mask)


@pytest.mark.parametrize("scheme", SMOOTHED)
def test_a_masked_map_reports_its_parity_classes_offsets(scheme):
    """Under a mask `checkerboard` is the RMS offset of the four parity classes' means from the
    region's mean (one region here), taken by hand from the heights."""
    shape = (14, 13)
    disc = hr.Discretization(scheme, "extrapolate", 2.0)
    mask = disk_mask(shape, 6.2)
    rng = np.random.default_rng(3)
    normals = hr.normals_from_height(rng.standard_normal(shape), disc)
    result = hr.reconstruct(normals, disc, hr.CG(regularization=1e-3), mask=mask)
    height = np.asarray(result.height)
    rows, cols = np.indices(shape)
    classes = [mask & (rows % 2 == a) & (cols % 2 == b) for a in (0, 1) for b in (0, 1)]
    offsets = [height[c].mean() - height[mask].mean() for c in classes]
    expected = np.sqrt(sum(c.sum() * o**2 for c, o in zip(classes, offsets, strict=True)) / mask.sum())
    assert expected > 1e-3  # random heights: the classes do differ
    np.testing.assert_allclose(float(result.checkerboard), expected, rtol=1e-10)
    assert np.isfinite(float(result.checkerboard_limit)) and float(result.checkerboard_limit) > 0


def test_an_unconverged_float_sobel_map_names_the_regularizer_that_solves_it():
    """Float64, a float map, Sobel's free edge: unregularized, CG does not converge in its 2000
    steps, and the error names the weight that solves it; with that weight the heights are the
    surface's, up to the null space and the regularizer's bias."""
    shape = (64, 64)
    truth = np.asarray(hr.surfaces.peaks(shape), np.float64) * 0.15 * shape[0]
    disc = hr.Discretization("sobel", "free", 1.0)
    normals = hr.normals_from_height(truth, disc)
    with pytest.raises(hr.NotConvergedError, match=r"pass CG\(regularization=2e-05\)"):
        hr.reconstruct(normals, disc)
    result = hr.reconstruct(normals, disc, hr.CG(regularization=2e-5))
    assert bool(result.converged)
    assert float(hr.rmse_modulo_null_space(result.height, truth, disc)) < 1e-6 * np.ptp(truth)


def test_masks_that_cannot_be_solved_are_refused_clearly():
    normals = hr.normals_from_height(_height((6, 6)), hr.Discretization("sobel", "free"))
    mask = np.ones((6, 6), bool)
    with pytest.raises(ValueError, match=r"needs regularization > 0.*regularization=None"):
        hr.reconstruct(normals, hr.Discretization("sobel", "free"), hr.CG(regularization=0.0), mask=mask)
    spectral = hr.Discretization("spectral", "wrap")
    with pytest.raises(ValueError, match=r"spectral derivative reads every pixel.*another scheme \(sobel"):
        hr.reconstruct(hr.normals_from_height(_height((6, 6)), spectral), spectral, mask=mask)


@pytest.mark.parametrize(
    "case",
    [("sobel", "wrap", False), ("scharr", "extrapolate", False), ("prewitt", "free", True)],
    ids=["sobel-wrap", "scharr-extrapolate", "prewitt-free-masked"],
)
def test_gradient_through_reconstruct_matches_finite_differences(case):
    scheme, boundary, masked = case
    disc = hr.Discretization(scheme, boundary, 2.0)
    shape = (7, 8)
    rng = np.random.default_rng(8)
    base = 0.3 * rng.standard_normal(shape)
    mask = np.ones(shape, bool)
    if masked:
        mask[0, :3] = mask[-2:, -1] = False
    weights = jnp.asarray(np.where(mask, rng.standard_normal(shape), 0.0))

    @jax.jit
    def loss(h):
        height = hr.reconstruct(hr.normals_from_height(h, disc), disc, mask=mask if masked else None).height
        return jnp.sum(weights * jnp.where(mask, height, 0.0))

    grad = np.asarray(jax.grad(loss)(jnp.asarray(base)))
    assert np.all(np.isfinite(grad))
    direction = rng.standard_normal(shape)
    # The loss is linear in h (the slopes of its normals are its differences), so a wide step has
    # no truncation error and divides the solves' own error (1e-12 relative) the least.
    eps = 1e-4
    fd = (loss(jnp.asarray(base + eps * direction)) - loss(jnp.asarray(base - eps * direction))) / (2 * eps)
    np.testing.assert_allclose(float(np.sum(grad * direction)), float(fd), rtol=1e-6, atol=1e-8)


def test_cli_normals_and_height_with_sobel(tmp_path):
    from heightrecon.cli import main

    h = np.asarray(hr.surfaces.sinusoid((16, 16)))
    source = tmp_path / "h.npy"
    np.save(source, h)
    normal_map, height = tmp_path / "n.png", tmp_path / "back.npy"
    assert main(["normals", str(source), "-o", str(normal_map), "--scheme", "sobel", "--scale", "4"]) == 0
    assert main(["height", str(normal_map), "-o", str(height), "--scheme", "sobel", "--scale", "4"]) == 0
    back = np.load(height)
    disc = hr.Discretization("sobel", "wrap", 4.0)
    assert float(hr.rmse_modulo_null_space(back, h, disc)) < 0.05 * np.ptp(h)


def test_cli_masked_maps_with_the_smoothed_and_spectral_operators(tmp_path, capsys):
    """A mask file with Sobel's operator solves; with the spectral derivative it is one line and
    exit 2, and no output is written."""
    from heightrecon import io
    from heightrecon.cli import main

    h = np.asarray(hr.surfaces.sinusoid((24, 24)))
    source, normal_map, mask_file = tmp_path / "h.npy", tmp_path / "n.png", tmp_path / "mask.png"
    np.save(source, h)
    assert main(["normals", str(source), "-o", str(normal_map), "--scheme", "sobel", "--scale", "4"]) == 0
    io.write_image(mask_file, (255 * disk_mask((24, 24), 10.5)).astype(np.uint8))
    common = ["height", str(normal_map), "--scale", "4", "--boundary", "wrap", "--mask", str(mask_file)]
    assert main([*common, "-o", str(tmp_path / "sobel.npy"), "--scheme", "sobel"]) == 0
    assert "one per connected region of the mask" in capsys.readouterr().out
    assert main([*common, "-o", str(tmp_path / "spectral.npy"), "--scheme", "spectral"]) == 2
    error = capsys.readouterr().err.strip()
    assert len(error.splitlines()) == 1 and "choose another scheme (sobel" in error
    assert not (tmp_path / "spectral.npy").exists()


def test_min_samples():
    from heightrecon._discretization import MIN_SAMPLES, fits_axis

    for scheme in (*SMOOTHED, "spectral"):
        assert MIN_SAMPLES[scheme] == 3
        assert not fits_axis(scheme, "wrap", 2)
        assert fits_axis(scheme, "wrap", 1)
    assert not fits_axis("sobel", "free", 1)
    with pytest.raises(ValueError, match="at least 3"):
        hr.Discretization("sobel", "free").check_shape((2, 5))
