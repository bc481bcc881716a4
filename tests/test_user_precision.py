"""The default call in float32, the dtype users run, compared with the truth as the user sees it.

Errors here are taken after removing only what the gauge leaves free: the mean of each region
(the whole grid without a mask), never the centred checkerboards, which a reconstruction must get
right and an error taken modulo the null space would hide. Two independent yardsticks:

- a 16-bit map holds 256 times finer slopes than an 8-bit one, so its reconstruction must be
  clearly better (here: at least 4 times); a checkerboard left to rounding makes it worse;
- at 8 bits the quantization error dominates, so the error the user sees must be the one modulo
  the null space, within 25 %.

Every warning is an error in this suite, so none of these calls may warn of a checkerboard.
"""

from __future__ import annotations

import itertools

import jax
import numpy as np
import pytest
from conftest import BOUNDARIES, SCHEMES, ghost_gradient, masked_lstsq

import heightrecon as hr
from heightrecon.surfaces import sinusoid

#: Odd and even sizes; the centred rules' null space depends on the parity, the one-sided rules'
#: does not, so they take the odd, non-square size only.
SHAPES = {"one-sided": ((13, 11),), "centred": ((12, 12), (13, 11))}
#: Masked maps need a disc large enough that its parity classes stay connected around it; on a
#: disc of radius 5 the regularizer's offsets are off by 1 % of the range in float64 as well.
#: (A mask breaks the parity symmetry of the grid, so one odd, non-square size serves every rule;
#: centred differences also take an even one, whose parity classes under the mask are summed by
#: phase, one read of the grid for the four.)
MASKED_SHAPES = {"one-sided": ((25, 23),), "centred": ((25, 23), (24, 22))}
#: What users call: the default method for the rule, the exact inverse, and a masked solve.
METHODS = ("auto", "telescoping", "masked")


def _disk(shape):
    rows, cols = np.indices(shape)
    return (rows - shape[0] / 2) ** 2 + (cols - shape[1] / 2) ** 2 < (0.45 * min(shape)) ** 2


def user_visible_error(height: np.ndarray, truth: np.ndarray, mask=None) -> float:
    """RMSE after removing the mean error over `mask` (the only constant a user may drop)."""
    inside = np.ones(truth.shape, bool) if mask is None else mask
    error = (np.asarray(height, np.float64) - truth)[inside]
    return float(np.sqrt(np.mean((error - error.mean()) ** 2)))


def _reconstruct(truth, disc, method, bits):
    codes = hr.encode(hr.normals_from_height(truth, disc), bits=bits)
    mask = _disk(truth.shape) if method == "masked" else None
    kwargs = {}
    if method == "telescoping":
        roots = hr.null_space(disc, truth.shape).root_pixels
        kwargs["free_constants"] = np.array([truth[r] for r in roots], np.float32)
    result = hr.reconstruct(codes, disc, "auto" if method == "masked" else method, mask=mask, **kwargs)
    assert result.height.dtype == np.float32
    return np.asarray(result.height), mask, result


#: A disc inside the grid reads no difference at its edges, so every boundary rule poses the same
#: masked problem: the masked cases take one.
MASKED_BOUNDARIES = ("extrapolate",)

CASES = [
    (m, s, b, shape)
    for m, s, b in itertools.product(METHODS, SCHEMES, BOUNDARIES)
    if m != "masked" or b in MASKED_BOUNDARIES
    for shape in (MASKED_SHAPES if m == "masked" else SHAPES)[s]
]


@pytest.mark.parametrize(
    "method, scheme, boundary, shape", CASES, ids=[f"{m}-{s}-{b}-{h}x{w}" for m, s, b, (h, w) in CASES]
)
def test_float32_maps_reconstruct_as_the_user_sees_them(method, scheme, boundary, shape):
    disc = hr.Discretization(scheme, boundary, scale=4.0)
    truth = np.asarray(sinusoid(shape), np.float64)
    errors, heights = {}, {}
    for bits in (8, 16):
        heights[bits], mask, result = _reconstruct(truth, disc, method, bits)
        errors[bits] = user_visible_error(heights[bits], truth, mask)
        assert np.all(np.asarray(result.checkerboard) <= np.asarray(result.checkerboard_limit))
    assert errors[16] <= errors[8] / 4, errors
    if mask is None and method != "telescoping":
        modulo = float(hr.rmse_modulo_null_space(heights[8], truth, disc))
        assert errors[8] <= 1.25 * modulo, (errors[8], modulo)


@pytest.mark.parametrize("scheme", ["sobel", "scharr", "prewitt"])
def test_masked_maps_of_the_smoothed_operators_in_float32(scheme):
    """The default masked call in float32 against `numpy.linalg.lstsq` of the same objective in
    float64. The regularizer alone fixes the modes on the mask's edge, so at 16 bits the exact
    solution is not much better than at 8 (2.4x to 24x here).

    At 8 bits float32 adds next to nothing to the exact solution's error (at most 3 %). At 16 bits
    the exact error of Prewitt's operator (1.6e-4) is near float32's own floor on this problem: a
    float32 solve lies about 2e-5 from the exact one however tightly it is stopped, and the
    error the user sees is 2 to 5 % above the exact one, as rounding falls (three compiler
    settings). So at 16 bits the yardstick is that the default stops at that floor: no farther
    from the exact solution than 1.5 times a solve stopped at 1e-7 (at 1e-6, Prewitt's was 6 times
    farther)."""
    shape = MASKED_SHAPES["centred"][0]
    disc = hr.Discretization(scheme, "extrapolate", scale=4.0)
    truth = np.asarray(sinusoid(shape), np.float64)
    mask = _disk(shape)
    for bits in (8, 16):
        codes = hr.encode(hr.normals_from_height(truth, disc), bits=bits)
        result = hr.reconstruct(codes, disc, mask=mask)
        assert result.height.dtype == np.float32
        weight = float(result.gauge.rsplit("lambda = ", 1)[1].rstrip(")"))
        decoded = np.asarray(hr.decode(codes, bits=bits), np.float32)
        p, q = (np.asarray(s, np.float64) for s in hr.slopes_from_normals(decoded, disc))
        exact = masked_lstsq(disc, shape, mask, p, q, weight)
        height = np.asarray(result.height)
        if bits == 8:
            error, exact_error = (user_visible_error(h, truth, mask) for h in (height, exact))
            assert error <= 1.03 * exact_error, (bits, error, exact_error)
        else:
            tight = np.asarray(hr.reconstruct(codes, disc, hr.CG(rtol=1e-7), mask=mask).height)
            floor = user_visible_error(tight, exact, mask)
            assert user_visible_error(height, exact, mask) <= 1.5 * floor, (bits, floor)


@pytest.mark.parametrize("boundary", ["free", "wrap"])
def test_a_masked_float_map_in_float32_is_solved_to_its_rounding(boundary):
    """A float map (no codes) of a smooth surface under a mask, one-sided differences: exact up to
    the mean in exact arithmetic, so the error the user sees is what float32 leaves, which is below
    its rounding of the heights (machine epsilon times their range). Stopped at the codes'
    tolerance, the solve left 6 (free) to 12 (wrap) times that here."""
    shape = (96, 96)
    truth = np.asarray(hr.surfaces.peaks(shape), np.float64) * 0.15 * shape[0]
    disc = hr.Discretization("one-sided", boundary, 1.0)
    normals = np.asarray(hr.normals_from_height(truth, disc), np.float32)
    mask = _disk(shape)
    result = hr.reconstruct(normals, disc, mask=mask)
    assert result.height.dtype == np.float32 and result.method == "cg"
    rounding = float(np.finfo(np.float32).eps * np.ptp(truth[mask]))
    assert user_visible_error(np.asarray(result.height), truth, mask) <= rounding


@pytest.mark.parametrize(
    "boundary, masked",
    # A disc inside the grid reads no difference at its edges: one rule stands for all masked.
    [("free", False), ("duplicate", False), ("extrapolate", False), ("wrap", False), ("free", True)],
    ids=["free", "duplicate", "extrapolate", "wrap", "masked"],
)
def test_a_float_centred_map_of_a_plane_in_float32_is_the_plane(boundary, masked):
    """Centred differences on a float map (no codes, so no regularizer): the gradient's null space
    holds the four parity classes wherever the rule does not wrap around or a mask cuts the grid,
    and the slopes leave their offsets free. Of the least-squares heights the least curved one is
    returned, which for a plane is the plane; the minimum-norm gauge, which gave every class mean
    0, returned a checkerboard of half a pixel's rise (1e-2 of the range under the mask, 3e-4 on
    the free and duplicated edges; float64 alike). A wrapped map without a mask, which has no
    plane, takes a sinusoid, whose classes' offsets are 0."""
    shape = MASKED_SHAPES["centred"][0]
    rows, columns = np.indices(shape)
    periodic = boundary == "wrap" and not masked
    truth = np.asarray(sinusoid(shape), np.float64) if periodic else 0.3 * columns - 0.2 * rows
    disc = hr.Discretization("centred", boundary, 1.0)
    normals = np.asarray(hr.normals_from_height(truth, disc), np.float32)
    mask = _disk(shape) if masked else None
    result = hr.reconstruct(normals, disc, mask=mask)
    assert result.height.dtype == np.float32
    inside = np.ones(shape, bool) if mask is None else mask
    # Measured 2e-8 to 3e-6 of the range (the solves' float32 tolerance on exact data).
    assert user_visible_error(np.asarray(result.height), truth, mask) <= 1e-5 * np.ptp(truth[inside])
    if masked or (boundary in ("free", "duplicate")):
        assert "least curvature" in result.gauge


@pytest.mark.parametrize("boundary", ["free", "duplicate", "extrapolate"])
def test_a_float_sobel_map_in_float32_converges_to_the_surface(boundary):
    """Sobel's operator on a float map without wrap-around, the default call in float32, against
    the analytic surface modulo the null space. Unregularized, CG did not converge on the free and
    duplicated edges (2000 steps), and on the extrapolated one it stopped 0.076 away, 4e-3 of the
    height range; the floor weight of the regularizer brings each within 1e-6 of the range."""
    shape = (128, 128)
    truth = np.asarray(hr.surfaces.peaks(shape), np.float64) * 0.15 * shape[0]
    disc = hr.Discretization("sobel", boundary, 1.0)
    normals = np.asarray(hr.normals_from_height(truth, disc), np.float32)
    result = hr.reconstruct(normals, disc)
    assert result.height.dtype == np.float32 and result.method == "cg" and bool(result.converged)
    assert "regularizer" in result.gauge
    error = float(hr.rmse_modulo_null_space(np.asarray(result.height, np.float64), truth, disc))
    assert error <= 1e-6 * np.ptp(truth), error


@pytest.mark.parametrize("method", ["auto", "cg"])
def test_16_bit_bricks_in_float32_are_not_a_checkerboard(method):
    """The reported case: the seed's discretization, a 16-bit map, the default call."""
    disc = hr.seed_example()
    truth = np.asarray(hr.surfaces.bricks((64, 64)), np.float64)
    codes = hr.encode(hr.normals_from_height(truth, disc), bits=16)
    result = hr.reconstruct(codes, disc, method)
    height = np.asarray(result.height, np.float64)
    assert np.corrcoef(height.ravel(), truth.ravel())[0, 1] > 0.99999
    parity = [float((height - truth)[i::2, j::2].mean() - (height - truth).mean()) for i in (0, 1) for j in (0, 1)]
    assert max(abs(p) for p in parity) < 1e-4, parity
    assert float(result.checkerboard) < 1e-4


@pytest.mark.parametrize("bits", [16, None], ids=["16-bit", "float"])
def test_a_mask_whose_gaps_split_the_parity_classes_is_not_warned_of(bits):
    """Blocks of 4 x 4 pixels one pixel apart: centred differences bridge the gaps, and the parity
    classes become 81 components spread over the blocks, whose means differ by whole blocks'
    rise on a plane. `checkerboard` measured them from the region's mean (4.08 against a limit of
    1: a `CheckerboardWarning` on a right answer); it measures them from the least-curvature
    offsets now, and the plane comes back as the plane."""
    shape = (40, 40)
    rows, columns = np.indices(shape)
    mask = (rows % 5 < 4) & (columns % 5 < 4)
    truth = 0.3 * columns - 0.2 * rows
    disc = hr.Discretization("centred", "free")
    normals = hr.normals_from_height(truth, disc)
    data = np.asarray(normals, np.float32) if bits is None else hr.encode(normals, bits=bits)
    result = hr.reconstruct(data, disc, mask=mask)  # every warning is an error here
    assert float(result.checkerboard) <= 1e-3 * float(result.checkerboard_limit)
    assert user_visible_error(np.asarray(result.height), truth, mask) <= 1e-4 * np.ptp(truth[mask])


def test_a_checkerboard_is_reported_and_warned_of():
    """A weight CG cannot resolve in float32 on a 16-bit map: the result's checkerboard exceeds
    what the slopes justify, and `reconstruct` says so, twice (precision, then the result)."""
    disc = hr.Discretization("centred", "duplicate", scale=4.0)
    truth = np.asarray(sinusoid((33, 31)), np.float64)
    codes = hr.encode(hr.normals_from_height(truth, disc), bits=16)
    with (
        pytest.warns(hr.NumericalPrecisionWarning, match="below the smallest weight"),
        pytest.warns(hr.CheckerboardWarning, match="artefact"),
    ):
        result = hr.reconstruct(codes, disc, hr.CG(regularization=1e-9, throw=False))
    assert float(result.checkerboard) > float(result.checkerboard_limit)


def test_half_precision_normals_are_computed_in_float32():
    disc = hr.Discretization("one-sided", "wrap")
    truth = np.asarray(sinusoid((16, 16)), np.float64)
    normals = np.asarray(hr.normals_from_height(truth, disc), np.float16)
    for method in ("fft", "telescoping"):
        with pytest.warns(hr.HalfPrecisionWarning, match="float16 are computed in float32"):
            result = hr.reconstruct(normals, disc, method)
        assert result.height.dtype == np.float32
        assert user_visible_error(np.asarray(result.height), truth) < 0.05


def test_near_horizontal_normals_are_reported_with_the_fix():
    disc = hr.Discretization("one-sided", "free")
    truth = np.asarray(sinusoid((16, 16)), np.float64)
    normals = np.array(hr.normals_from_height(truth, disc), np.float64)
    normals[5, 5] = [0.99999, 0.0, 0.001]
    with pytest.warns(hr.SteepNormalsWarning, match=r"1 near-horizontal.*mask=normals\[\.\.\., 2\] >= 0\.01"):
        hr.reconstruct(normals.astype(np.float32), disc)
    # The offered fix works: masked out, the pixel no longer spoils the height.
    mask = normals[..., 2] >= 0.01
    result = hr.reconstruct(normals.astype(np.float32), disc, mask=mask)
    assert user_visible_error(np.asarray(result.height), truth, mask) < 1e-3


_RUN_TWICE = """
import hashlib, numpy as np, heightrecon as hr
disc = hr.Discretization("centred", "free", 1.0)
truth = np.asarray(hr.surfaces.gaussian_bumps((96, 80), seed=1)) * 30
rows, cols = np.indices(truth.shape)
mask = (rows - 48) ** 2 + (cols - 40) ** 2 < 36 ** 2
result = hr.reconstruct(hr.encode(hr.normals_from_height(truth, disc), bits=16), disc, mask=mask)
print(hashlib.sha256(np.asarray(result.height).tobytes()).hexdigest(), int(result.iterations))
"""


def test_identical_runs_give_identical_bytes():
    """Same input, same machine: same heights and the same iteration count in two processes (a
    rounding residue divided by a 16-bit map's weight once made them differ)."""
    import os
    import subprocess
    import sys

    from conftest import FAST_COMPILE_FLAGS

    env = {**os.environ, "XLA_FLAGS": FAST_COMPILE_FLAGS}  # both processes compile alike
    processes = [  # side by side: neither waits for the other to start
        subprocess.Popen([sys.executable, "-c", _RUN_TWICE], stdout=subprocess.PIPE, text=True, env=env)
        for _ in range(2)
    ]
    runs = [process.communicate(timeout=300)[0] for process in processes]
    assert all(process.returncode == 0 for process in processes)
    assert runs[0] == runs[1] and runs[0].strip()


def _strip_reference(normals: np.ndarray, boundary: str, scale: float) -> np.ndarray:
    """The least-squares height of a one-sided strip in float64, by hand: Eq 4 read backwards
    gives the differences ``d = -n_x / (σ n_z)``; on a free strip the last has no equation and
    the rest telescope (Eq 12); on a wrap-around strip the cycle's misclosure is shared evenly
    (the least-squares solution on a cycle graph)."""
    n = np.asarray(normals, np.float64)[0]
    d = -n[:, 0] / (scale * n[:, 2])
    d = d[:-1] if boundary == "free" else d - d.mean()
    height = np.concatenate([[0.0], np.cumsum(d)])[: n.shape[0]]
    return height - height.mean()


@pytest.mark.parametrize("bits", [8, 16])
@pytest.mark.parametrize("boundary", ["wrap", "free"])
def test_long_one_sided_strip_in_float32_as_seen(boundary, bits):
    """The 1 × 4096 strip, from 8- and 16-bit codes, at the default precision: the float32
    height is the float64 least-squares height of the same codes; 16-bit codes also give the
    truth."""
    assert not jax.config.jax_enable_x64
    t = np.arange(4096) / 4096
    truth = 0.4 * np.sin(2 * np.pi * t) + 0.1 * np.cos(4 * np.pi * t)
    truth = (truth if boundary == "wrap" else truth + 0.3 * t**2)[None, :]
    disc = hr.Discretization("one-sided", boundary, 64.0)
    codes = hr.encode(hr.normals_from_height(truth, disc), bits=bits)
    height = np.asarray(hr.reconstruct(codes, disc).height)
    assert height.dtype == np.float32 and height.shape == truth.shape
    seen = height[0] - height.mean()
    reference = _strip_reference(hr.decode(codes, bits=bits), boundary, 64.0)
    assert np.abs(seen - reference).max() < 1e-4 * np.ptp(truth)
    if bits == 16:
        assert np.abs(seen - (truth[0] - truth.mean())).max() < 1e-3 * np.ptp(truth)


@pytest.mark.parametrize("boundary", ["wrap", "extrapolate", "free"])
def test_eager_gradient_of_a_float32_array_is_one_program_and_the_seeds_differences(boundary, lowered_programs):
    """`height_gradient` on a float32 NumPy array, as users call it: float32 slopes equal to the
    ghost-cell differences of Eq 5–11 (float64 NumPy) to float32 rounding, from one compiled
    program on a new shape, not one per slice."""
    disc = hr.Discretization("centred", boundary, 4.0, y_axis="up")
    h = np.random.default_rng(8).uniform(0, 1, (11, 14)).astype(np.float32)
    before = lowered_programs()
    p, q = hr.height_gradient(h, disc)
    assert lowered_programs() - before <= 1
    assert p.dtype == q.dtype == np.float32
    expected = ghost_gradient(h.astype(np.float64), "centred", boundary, (4.0, 4.0), "up", fill=True)
    for got, want in zip((p, q), expected, strict=True):
        np.testing.assert_allclose(np.asarray(got), want, rtol=0, atol=2e-6)
