"""`identify`: how a map was made, told from its codes, against maps whose maker is known.

The makers are the forward model (itself checked against scipy.ndimage, numpy.gradient and
numpy.fft in test_operators_other_tools.py) and, independently, `numpy.gradient` and
`scipy.ndimage.sobel` applied here by hand. Run in float32, as users run it.
"""

import numpy as np
import pytest
import scipy.ndimage

import heightrecon as hr
from heightrecon import _identify
from heightrecon.conventions import as_convention
from heightrecon.data import bricks_paths
from heightrecon.io import read_image

MAKERS = [
    (scheme, boundary)
    for scheme in ("one-sided", "centred", "sobel", "scharr", "prewitt")
    for boundary in ("wrap", "extrapolate", "duplicate", "free")
    if not (scheme == "one-sided" and boundary == "duplicate")
] + [("spectral", "wrap")]


def _texture(shape=(61, 70)) -> np.ndarray:
    """The seed author's brick texture as heights (Section 2.5): detail at every frequency."""
    texture, _ = bricks_paths()
    return np.asarray(hr.intensity(read_image(texture)), np.float64)[: shape[0], : shape[1]]


def _codes(h, convention: str, scheme: str, boundary: str, *, bits=8, rounding="truncate", scale=4.0):
    conv = as_convention(convention)
    n = np.asarray(hr.normals_from_height(h, conv.discretization(scheme, boundary, scale)))
    return np.asarray(hr.encode(conv.axes_to_channels(n), bits=bits, rounding=rounding))


def _reading_rule(scheme: str, boundary: str) -> str:
    """The rule `identify` reports for a maker: a duplicated boundary derivative reads as free."""
    if boundary == "duplicate" or (scheme == "one-sided" and boundary == "extrapolate"):
        return "free"
    return boundary


@pytest.fixture(scope="module")
def texture():
    return _texture()


@pytest.mark.parametrize("scheme, boundary", MAKERS)
@pytest.mark.parametrize("convention, rounding", [("opengl", "round"), ("directx", "truncate"), ("seed", "round")])
def test_identifies_every_maker_of_a_textured_map(texture, scheme, boundary, convention, rounding):
    conv = as_convention(convention)
    codes = _codes(texture, convention, scheme, boundary, rounding=rounding)
    found = hr.identify(codes, x_sign=conv.sign(0))
    assert (found.convention, found.scheme, found.boundary, found.rounding) == (
        conv,
        scheme,
        _reading_rule(scheme, boundary),
        rounding,
    ), found.describe()
    assert found.explained
    assert found.confidence["scheme"] >= 0.5 and found.confidence["rounding"] >= 0.5, found.describe()
    assert found.discretization(4.0) == conv.discretization(scheme, _reading_rule(scheme, boundary), 4.0)


@pytest.mark.parametrize("stored", ["z+y-x+", "y-z+x+"])
def test_a_map_with_z_in_another_channel_is_told_as_surely(texture, stored):
    # A map stored BGR (as OpenCV holds images) once had every confidence 0: the noise floor read
    # the third channel as z. Its channels in another order are the same evidence.
    conv = as_convention(stored)
    rgb = hr.identify(_codes(texture, "directx", "sobel", "free", rounding="round"))
    found = hr.identify(_codes(texture, stored, "sobel", "free", rounding="round"))
    assert (found.convention, found.scheme, found.boundary, found.rounding) == (conv, "sobel", "free", "round")
    for setting, confidence in rgb.confidence.items():
        assert found.confidence[setting] == pytest.approx(confidence, abs=1e-9), setting
    assert min(found.confidence.values()) >= 0.5, found.describe()


@pytest.mark.parametrize("bits", [8, 16])
def test_a_smooth_map_is_never_told_confidently_wrong(bits):
    """Smooth maps differ between operators by less than a code: the answer may be wrong, but
    then its confidence says so (below 0.9, the benchmark's bar for "confident")."""
    h = np.asarray(hr.surfaces.gaussian_bumps((40, 37)), np.float64)
    for scheme, boundary in MAKERS:
        found = hr.identify(_codes(h, "directx", scheme, boundary, bits=bits, rounding="round"))
        truth = {"convention": as_convention("directx"), "scheme": scheme, "rounding": "round"}
        truth["boundary"] = _reading_rule(scheme, boundary)
        for setting, value in truth.items():
            if getattr(found, setting) != value:
                assert found.confidence[setting] < 0.9, (scheme, boundary, found.describe())


def test_smoothed_operators_are_told_apart_on_smooth_8bit_maps():
    """Sobel, Scharr and Prewitt on smooth 8-bit bumps, every rule and rounding, at two sizes
    (48 maps): the scheme is right on at least 85 % (measured 44; 32 with the curl whitened by
    the periodic symbol, which favoured the operators whose symbols do not vanish), and a wrong
    one is never told (confidence ≥ 0.5)."""
    right, total = 0, 0
    for shape in [(64, 64), (61, 70)]:
        h = np.asarray(hr.surfaces.gaussian_bumps(shape), np.float64)
        h = (h - h.min()) / (h.max() - h.min())
        for scheme in ("sobel", "scharr", "prewitt"):
            for boundary in ("wrap", "extrapolate", "duplicate", "free"):
                for rounding in ("round", "truncate"):
                    found = hr.identify(_codes(h, "opengl", scheme, boundary, rounding=rounding))
                    right += found.scheme == scheme
                    total += 1
                    if found.scheme != scheme:
                        assert found.confidence["scheme"] < _identify.CONFIDENT, found.describe()
    assert right >= 0.85 * total, f"{right}/{total}"


def test_a_map_that_does_not_wrap_is_not_read_as_spectral():
    """Smooth 8-bit maps of 256 × 200 made with rules that do not wrap, whose slopes span a few
    codes: the interior cannot tell the operators apart there, and the spectral derivative, which
    exists only under wrap-around, must not be the answer when the edges say the map does not
    wrap (it was on 14 of these 16 before that rule)."""
    for surface in ("gaussian_bumps", "peaks"):
        h = np.asarray(getattr(hr.surfaces, surface)((256, 200)), np.float64)
        h = (h - h.min()) / (h.max() - h.min())
        for scheme, boundary in (
            ("centred", "free"),
            ("one-sided", "free"),
            ("scharr", "extrapolate"),
            ("prewitt", "duplicate"),
        ):
            for rounding in ("round", "truncate"):
                found = hr.identify(_codes(h, "opengl", scheme, boundary, rounding=rounding))
                assert found.scheme != "spectral" and found.boundary != "wrap", (scheme, boundary, found.describe())


def test_numpy_gradient_is_centred_differences_with_eq10(texture):
    """numpy.gradient is the seed's centred rule with one-sided differences at the edges (Eq 10)."""
    p, q = np.gradient(texture, axis=1), np.gradient(texture, axis=0)
    disc = hr.Discretization("centred", "extrapolate", 4.0)  # any scale: σ is not identified
    codes = np.asarray(hr.encode(hr.normals_from_slopes(4 * p, 4 * q, disc), rounding="round"))
    found = hr.identify(codes)
    assert (found.scheme, found.boundary, found.rounding) == ("centred", "extrapolate", "round"), found.describe()
    assert found.convention == as_convention("directx")  # right-handed with y down the rows


def test_scipy_sobel_is_sobel(texture):
    """scipy.ndimage.sobel with mode='wrap' is the Sobel operator under wrap-around with taps
    (1, 2, 1): four times that of the raw centred difference smoothed by (1, 2, 1) / 4."""
    p = scipy.ndimage.sobel(texture, axis=1, mode="wrap") / 4
    q = scipy.ndimage.sobel(texture, axis=0, mode="wrap") / 4
    disc = hr.Discretization("sobel", "wrap", 1.0)
    found = hr.identify(np.asarray(hr.encode(hr.normals_from_slopes(4 * p, 4 * q, disc))))
    assert (found.scheme, found.boundary, found.rounding) == ("sobel", "wrap", "truncate"), found.describe()
    assert found.confidence["scheme"] >= 0.5


def test_the_authors_map_is_the_seeds_rule():
    _, normal_map = bricks_paths()
    found = hr.identify(read_image(normal_map)[..., :3], x_sign=-1)
    assert (found.convention, found.scheme, found.boundary, found.rounding) == (
        as_convention("seed"),
        "centred",
        "wrap",
        "truncate",
    )
    assert found.overall >= 0.5
    assert "equally the opengl (x+y+z+) map of the negated height" in found.describe()


def test_rounding_shows_in_flat_codes():
    """A flat map stores 127 under truncation and 128 under rounding (Section 2.5). Truncated
    codes decode to exactly (0, 0, 1); rounded ones to (1/255, 1/255, 1), since 0 falls between two
    codes, but the truncating decoder reads them twice as far from unit length."""
    for code, rounding, least in ((127, "truncate", 1.0), (128, "round", 0.74)):
        flat = np.full((8, 9, 3), [code, code, 255], np.uint8)
        found, confidence, _ = _identify.identify_rounding(flat, 8)
        assert found == rounding and confidence >= least


def test_float_normals_have_no_rounding(texture):
    n = np.asarray(hr.normals_from_height(texture, hr.Discretization("one-sided", "free", 4.0)))
    found = hr.identify(n)
    assert found.rounding is None and "rounding" not in found.confidence
    assert (found.scheme, found.boundary) == ("one-sided", "free")
    assert found.confidence["scheme"] > 0.99 and found.confidence["boundary"] > 0.99


def test_the_scale_is_never_identified(texture):
    codes = _codes(texture, "opengl", "centred", "wrap", scale=3.0)
    found = hr.identify(codes)
    assert any("scale σ cannot be told" in note for note in found.notes)
    assert found.discretization().scale == (1.0, 1.0) and found.discretization(3.0).scale == (3.0, 3.0)


def test_noise_is_explained_by_no_candidate():
    rng = np.random.default_rng(0)
    n = rng.normal(size=(48, 50, 3))
    n[..., 2] = np.abs(n[..., 2]) + 1
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    found = hr.identify(n)
    assert not found.explained and found.overall < 0.5
    assert any(note.startswith("no candidate explains this map (closest: ") for note in found.notes)


def test_a_height_image_is_not_unit_normals():
    h = np.asarray(hr.surfaces.peaks((40, 40)))
    grey = np.round((h - h.min()) / np.ptp(h) * 255).astype(np.uint8)
    found = hr.identify(np.stack([grey] * 3, axis=-1))
    assert not found.explained
    assert "its pixels do not decode to unit normals: is this a normal map?" in found.notes


@pytest.mark.parametrize("shape", [(32, 32), (4, 4)])
def test_flat_and_tiny_maps_say_what_to_pass(shape):
    found = hr.identify(np.full((*shape, 3), [127, 127, 255], np.uint8))
    assert found.confidence["scheme"] == 0 and found.confidence["convention"] == 0
    assert "the scheme cannot be told from this map: pass scheme=" in found.notes or any(
        "too small to tell the operator: pass scheme=" in note for note in found.notes
    )
    assert "the convention cannot be told from this map: pass convention=" in found.notes


@pytest.mark.parametrize("shape", [(1, 1), (1, 7), (2, 2), (3, 3), (5, 4), (6, 9)])
def test_tiny_maps_are_read_without_a_guess(shape):
    rng = np.random.default_rng(4)
    codes = rng.integers(100, 156, size=(*shape, 3)).astype(np.uint8)
    codes[..., 2] = 250
    found = hr.identify(codes)
    assert found.confidence["scheme"] < 0.5 and found.confidence["boundary"] < 0.5
    assert any("pass scheme=" in note for note in found.notes)


def test_bad_input_is_named():
    with pytest.raises(ValueError, match=r"shape \(H, W, 3\)"):
        hr.identify(np.zeros((4, 4)))
    with pytest.raises(ValueError, match="x_sign must be"):
        hr.identify(np.zeros((8, 8, 3), np.uint8), x_sign=0)
    with pytest.raises(ValueError, match="pass bits=8 or bits=16"):
        hr.identify(np.zeros((8, 8, 3), np.uint32))
    with pytest.raises(ValueError, match="valid must have shape"):
        hr.identify(np.zeros((8, 8, 3), np.uint8), valid=np.ones((8, 7), bool))
