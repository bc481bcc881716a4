"""Bad input fails early with a ValueError that names the problem and the fix."""

import jax
import numpy as np
import pytest
from conftest import ghost_matrix

import heightrecon as hr

CENTRED = hr.Discretization("centred", "wrap", 2.0)


def _flat_normals(shape):
    n = np.zeros((*shape, 3))
    n[..., 2] = 1.0
    return n


# Discretization ------------------------------------------------------------------------------


def test_unknown_scheme():
    with pytest.raises(
        ValueError,
        match=r"Unknown scheme 'backward'\. Use scheme='one-sided' "
        r"\(Eq 3-4\) or scheme='centred' \(Eq 5-6\)",
    ):
        hr.Discretization("backward")
    with pytest.raises(ValueError, match="Unknown scheme 3"):
        hr.Discretization(3)


def test_unknown_boundary():
    with pytest.raises(
        ValueError,
        match=r"Unknown boundary 'mirror'\. Use boundary='wrap' "
        r"\(Eq 8/11\), 'extrapolate' \(Eq 7/10\), 'duplicate' "
        r"\(Eq 9\) or 'free'",
    ):
        hr.Discretization("centred", "mirror")


def test_unknown_y_axis():
    with pytest.raises(
        ValueError,
        match=r"Unknown y_axis 'north'\. Use y_axis='down'.*"
        r"y_axis='up'",
    ):
        hr.Discretization(y_axis="north")


@pytest.mark.parametrize("bad", [0.0, -4.0, float("nan"), float("inf"), (1.0, 0.0)])
def test_non_positive_scale(bad):
    with pytest.raises(
        ValueError,
        match=r"scale must be finite and positive; got .*"
        r"Pass a positive number such as scale=1\.0",
    ):
        hr.Discretization("centred", scale=bad)


def test_non_positive_spacing():
    with pytest.raises(
        ValueError,
        match=r"spacing must be finite and positive; got -0\.5.*"
        r"spacing=1\.0",
    ):
        hr.Discretization("centred", spacing=-0.5)


def test_scale_pair_of_wrong_length():
    with pytest.raises(ValueError, match=r"scale must be one number or a pair \(x, y\); got \(1, 2, 3\)"):
        hr.Discretization(scale=(1, 2, 3))


def test_scale_and_spacing_together():
    with pytest.raises(
        ValueError,
        match=r"Give scale or spacing, not both: scale = 1/spacing "
        r"\(one-sided\) or 1/\(2\*spacing\) \(centred\)",
    ):
        hr.Discretization(scale=1.0, spacing=1.0)


def test_left_handed_must_be_bool():
    with pytest.raises(ValueError, match="left_handed must be True or False; got 'yes'"):
        hr.Discretization(left_handed="yes")


# Sizes ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("boundary", ["duplicate", "wrap", "extrapolate", "free"])
def test_centred_needs_three_samples(boundary):
    """Eq 9 reads h[n-3]; every centred rule needs 3 samples along an axis (or just 1, a strip,
    where the rule holds there: wrap-around and free)."""
    disc = hr.Discretization("centred", boundary)
    with pytest.raises(
        ValueError,
        match=r"Image too small for centred differences: width is 2 "
        r"but the rule needs at least 3 samples along each axis "
        r"\(or exactly 1 with boundary='free' or 'wrap'\)\. "
        r"Use a larger image or scheme='one-sided'\.",
    ):
        hr.normals_from_height(np.zeros((5, 2)), disc)
    with pytest.raises(ValueError, match=r"height is 2 but the rule needs at least 3"):
        hr.reconstruct(_flat_normals((2, 5)), disc, method="telescoping")
    with pytest.raises(ValueError, match="width is 2"):
        hr.null_space(disc, (4, 2))


@pytest.mark.parametrize("scheme", ["one-sided", "centred"])
@pytest.mark.parametrize("boundary", ["duplicate", "extrapolate"])
def test_strips_need_a_rule_that_holds_on_one_sample(scheme, boundary):
    """Eq 7, 9 and 10 extrapolate from neighbours a strip one sample across does not have."""
    with pytest.raises(
        ValueError,
        match=r"Image too small for boundary='\w+': its height "
        r"is 1 sample.*Use boundary='free'",
    ):
        hr.gradient_matrix(hr.Discretization(scheme, boundary), (1, 4))


def test_a_single_sample_is_refused():
    with pytest.raises(ValueError, match="A single sample has no differences"):
        hr.reconstruct(_flat_normals((1, 1)), hr.Discretization("one-sided", "free"))


def test_one_sided_needs_two_samples():
    with pytest.raises(
        ValueError,
        match=r"Image too small for boundary='extrapolate': its width is "
        r"1 sample",
    ):
        hr.normals_from_height(np.zeros((3, 1)), hr.Discretization("one-sided", "extrapolate"))


# Heights -------------------------------------------------------------------------------------


def test_non_finite_heights():
    h = np.zeros((4, 4))
    h[1, 2] = np.nan
    h[3, 3] = np.inf
    with pytest.raises(
        ValueError,
        match=r"height contains 2 non-finite value\(s\) \(NaN or inf\)\. "
        r"Replace them first, e\.g\. with numpy\.nan_to_num",
    ):
        hr.normals_from_height(h, CENTRED)


def test_height_of_wrong_rank():
    with pytest.raises(ValueError, match=r"height must have shape \(H, W\); got shape \(5,\)"):
        hr.normals_from_height(np.zeros(5), CENTRED)


def test_height_not_numbers():
    with pytest.raises(ValueError, match="height must be real-valued; got dtype complex128"):
        hr.normals_from_height(np.zeros((4, 4), complex), CENTRED)


# Normals -------------------------------------------------------------------------------------


def test_normals_with_z_not_positive():
    n = _flat_normals((4, 5))
    n[0, 0] = (0.0, 0.0, -1.0)
    n[2, 3] = (1.0, 0.0, 0.0)
    n[3, 4] = (0.6, 0.0, -0.8)
    with pytest.raises(
        ValueError,
        match=r"normals has 3 pixel\(s\) with z <= 0, which no height "
        r"field produces \(Eq 1\)\. Check the channel order and "
        r"signs of the map, or exclude those pixels with a mask\.",
    ):
        hr.reconstruct(n, CENTRED, method="telescoping")
    with pytest.raises(ValueError, match=r"normals has 3 pixel\(s\) with z <= 0"):
        hr.slopes_from_normals(n, CENTRED)


def test_non_finite_normals():
    n = _flat_normals((4, 5))
    n[1, 1, 0] = np.nan
    with pytest.raises(ValueError, match=r"normals contains 1 non-finite value\(s\) \(NaN or inf\)"):
        hr.reconstruct(n, CENTRED, method="telescoping")


def test_mask_leaves_out_unusable_pixels():
    """Pixels whose slopes no counting equation reads may hold NaN or z <= 0: nothing changes
    (masked CG against the same map with valid normals there), and they get NaN heights."""
    disc = hr.Discretization("centred", "extrapolate", 2.0)
    h = np.random.default_rng(5).standard_normal((7, 8)) * 0.1
    normals = np.asarray(hr.normals_from_height(h, disc))
    mask = np.ones((7, 8), bool)
    mask[0, 0] = False
    mask[2:5, 3:6] = False  # (3, 4) and all its neighbours: its centred slopes are not read
    reference = np.asarray(hr.reconstruct(normals, disc, mask=mask).height)
    broken = normals.copy()
    broken[0, 0] = (0.0, 0.0, -1.0)
    broken[3, 4] = np.nan
    height = np.asarray(hr.reconstruct(broken, disc, mask=mask).height)
    np.testing.assert_array_equal(np.isnan(height), ~mask)
    np.testing.assert_allclose(height[mask], reference[mask], rtol=0, atol=1e-12)
    codes = np.asarray(hr.encode(normals)).copy()
    codes[3, 4, 2] = 0  # decodes to z < 0
    assert np.all(np.isfinite(np.asarray(hr.reconstruct(codes, disc, mask=mask).height)[mask]))


def test_unusable_pixels_whose_slopes_count():
    """A pixel outside the mask still counts under centred differences while its neighbours are
    inside (its slope is a difference of theirs), so its normal is checked."""
    disc = hr.Discretization("centred", "extrapolate", 2.0)
    n = _flat_normals((5, 6))
    mask = np.ones((5, 6), bool)
    mask[2, 3] = False
    n[2, 3, 0] = np.nan
    with pytest.raises(
        ValueError,
        match=r"normals contains 1 non-finite value\(s\) \(NaN or inf\) "
        r"where the mask keeps their slopes\. Replace them first, "
        r"e\.g\. with numpy\.nan_to_num, or leave them and their "
        r"neighbours out of the mask",
    ):
        hr.reconstruct(n, disc, mask=mask)
    n[2, 3] = (0.0, 0.0, -1.0)
    with pytest.raises(
        ValueError,
        match=r"normals has 1 pixel\(s\) with z <= 0 where the mask "
        r"keeps their slopes",
    ):
        hr.reconstruct(n, disc, mask=mask)
    mask[1:4, 2:5] = False
    assert np.asarray(hr.reconstruct(n, disc, mask=mask).height).shape == (5, 6)


def test_codes_that_decode_to_z_not_positive():
    """Codes are checked as the normals they decode to: z <= 0 is rejected (Eq 1)."""
    codes = np.full((4, 5, 3), 128, np.uint8)
    codes[..., 2] = 255
    codes[1, 2, 2] = 127  # truncation: the bin [-1/255, 1/255) decodes to 0
    codes[3, 0, 2] = 3
    with pytest.raises(
        ValueError,
        match=r"the map \(decoded from its codes\) has 2 pixel\(s\) with "
        r"z <= 0, which no height field produces \(Eq 1\)",
    ):
        hr.reconstruct(codes, CENTRED)


@pytest.mark.parametrize("shape", [(4, 5), (4, 5, 4), (4, 5, 2), (20,)])
def test_normals_of_wrong_shape(shape):
    with pytest.raises(
        ValueError,
        match=r"normals must have shape \(H, W, 3\); got shape "
        + rf"\({', '.join(map(str, shape))},?\)"
        + r"\. Decode an image with heightrecon\.decode first",
    ):
        hr.reconstruct(np.ones(shape), CENTRED, method="telescoping")


def test_codes_with_alpha():
    codes = np.full((4, 5, 4), 128, np.uint8)
    with pytest.raises(
        ValueError,
        match=r"normals must have shape \(H, W, 3\); got shape "
        r"\(4, 5, 4\)\. Drop the alpha channel \(normals\[\.\.\., :3\]\)",
    ):
        hr.reconstruct(codes, CENTRED, method="telescoping")


def test_disc_must_be_a_discretization():
    with pytest.raises(
        ValueError,
        match=r"disc must be a heightrecon\.Discretization; got str\. "
        r"For example Discretization\('centred', 'wrap', scale=4\.0\)",
    ):
        hr.reconstruct(_flat_normals((4, 4)), "centred")


def test_unknown_method():
    with pytest.raises(ValueError, match=r"Unknown method 'magic'\. Use 'auto' or one of"):
        hr.reconstruct(_flat_normals((4, 4)), CENTRED, method="magic")


def test_free_constants_of_wrong_size():
    """Centred wrap-around on 6 × 8 has 4 free constants (Section 3.2)."""
    with pytest.raises(
        ValueError,
        match=r"free_constants must hold 4 value\(s\), the heights at the "
        r"root pixels .* of this discretization; got shape \(1,\)",
    ):
        hr.reconstruct(_flat_normals((6, 8)), CENTRED, method="telescoping", free_constants=[0.0])
    with pytest.raises(ValueError, match=r"free_constants must hold 1 value\(s\).*got shape \(4,\)"):
        hr.reconstruct(_flat_normals((5, 7)), CENTRED, method="telescoping", free_constants=[0.0, 0.0, 0.0, 0.0])


def test_telescoping_takes_no_mask():
    mask = np.ones((4, 4), bool)
    with pytest.raises(
        ValueError,
        match=r"Telescoping integrates every row and column, so it takes "
        r"no mask or weights\. Use method='cg'",
    ):
        hr.reconstruct(_flat_normals((4, 4)), CENTRED, method="telescoping", mask=mask)


def test_weights_and_mask_checks():
    n = _flat_normals((4, 4))
    with pytest.raises(ValueError, match=r"weights must have shape \(4, 4\) like the map; got \(3, 4\)"):
        hr.reconstruct(n, CENTRED, weights=np.ones((3, 4)))
    with pytest.raises(ValueError, match=r"weights must be non-negative; clip them with numpy\.clip"):
        hr.reconstruct(n, CENTRED, weights=-np.ones((4, 4)))
    with pytest.raises(ValueError, match="mask must be a boolean array; got dtype"):
        hr.reconstruct(n, CENTRED, mask=np.ones((4, 4)))
    with pytest.raises(ValueError, match=r"mask must have shape \(4, 4\) like the map; got \(4, 5\)"):
        hr.reconstruct(n, CENTRED, mask=np.ones((4, 5), bool))


# Colour and codes ----------------------------------------------------------------------------


@pytest.mark.parametrize("shape", [(4, 4), (4, 4, 2), (4, 4, 5), (2, 4, 4, 3)])
def test_rgb_of_wrong_shape(shape):
    with pytest.raises(
        ValueError,
        match=r"rgb must have shape \(H, W, 3\) or \(H, W, 4\); got shape "
        r".*For a grey image, use it directly as the height\.",
    ):
        hr.intensity(np.zeros(shape, np.uint8))


def test_integer_colour_without_bit_depth():
    with pytest.raises(
        ValueError,
        match=r"Integer colour of dtype int32 has no known bit depth\. "
        r"Pass bits= \(for example bits=8 or bits=16\), or convert "
        r"to uint8 / uint16\.",
    ):
        hr.intensity(np.zeros((4, 4, 3), np.int32))


def test_colour_out_of_range_for_bits():
    with pytest.raises(
        ValueError,
        match=r"rgb values must lie in \[0, 1023\] for 10-bit colour; got "
        r"\[0, 4000\]\. Pass the right bits=\.",
    ):
        hr.intensity(np.full((2, 2, 3), 4000, np.int32) * np.array([0, 1, 1]), bits=10)


def test_codes_without_bit_depth():
    with pytest.raises(
        ValueError,
        match=r"Integer codes of dtype int32 have no known bit depth\. "
        r"Pass bits=8 or bits=16, or convert to uint8 / uint16\.",
    ):
        hr.decode(np.zeros((2, 2, 3), np.int32))


def test_codes_out_of_range():
    with pytest.raises(
        ValueError,
        match=r"Codes must lie in \[0, 255\] for 8-bit colour; got "
        r"\[0, 300\]\. Pass the right bits=\.",
    ):
        hr.decode(np.array([0, 300], np.int32), bits=8)


@pytest.mark.parametrize(
    "call", [lambda: hr.encode(np.zeros(3), bits=10), lambda: hr.decode(np.zeros(3, np.int32), bits=12)]
)
def test_unsupported_bit_depth(call):
    with pytest.raises(ValueError, match=r"bits must be 8 or 16; got 1[02]"):
        call()


def _seed_map():
    disc = hr.Discretization("centred", "wrap", 4.0)
    height = np.random.default_rng(0).random((8, 9))
    return disc, np.asarray(hr.encode(hr.normals_from_height(height, disc)))


@pytest.mark.parametrize("bits", [0, -1, 7, 10, 8.5, "8", True])
@pytest.mark.parametrize("stored", ["codes", "decoded"])
def test_reconstruct_refuses_a_bit_depth_no_map_is_stored_at(bits, stored):
    # Decoded normals took the depth for their quantization step unchecked: 0 divided by zero,
    # -1 gave a negative step and other heights, a string a TypeError from inside.
    disc, codes = _seed_map()
    normals = codes if stored == "codes" else np.asarray(hr.decode(codes))
    with pytest.raises(ValueError, match=r"bits must be 8 or 16; got "):
        hr.reconstruct(normals, disc, bits=bits)


def test_codes_are_read_at_the_given_bit_depth_as_decode_reads_them():
    # 8-bit codes held in a uint16 array (a wider reader's output) are read at bits=8 where given,
    # as `decode` reads them: the heights of the same codes in uint8, not of 16-bit codes.
    disc, codes = _seed_map()
    wide = codes.astype(np.uint16)
    expected = np.asarray(hr.reconstruct(codes, disc).height)
    np.testing.assert_array_equal(np.asarray(hr.reconstruct(wide, disc, bits=8).height), expected)
    decoded = np.asarray(hr.decode(wide, bits=8))
    np.testing.assert_array_equal(decoded, np.asarray(hr.decode(codes)))
    with pytest.raises(ValueError, match=r"Codes must lie in \[0, 255\] for 8-bit colour"):
        hr.reconstruct(wide * 2, disc, bits=8)
    found = hr.identify(wide, bits=8)
    assert found.describe() == hr.identify(codes).describe()


def test_a_boolean_array_is_refused_as_a_map():
    disc, codes = _seed_map()
    with pytest.raises(ValueError, match=r"got a boolean array\. A mask of the pixels to use goes in mask="):
        hr.reconstruct(codes > 127, disc)


def test_identify_refuses_a_bit_depth_for_decoded_normals():
    _, codes = _seed_map()
    with pytest.raises(ValueError, match=r"bits is the bit depth of integer codes.*pass the codes themselves"):
        hr.identify(np.asarray(hr.decode(codes)), bits=8)
    with pytest.raises(ValueError, match=r"bits must be 8 or 16; got 12"):
        hr.identify(codes, bits=12)


@pytest.mark.parametrize(
    "call",
    [lambda: hr.encode(np.zeros(3), rounding="nearest"), lambda: hr.decode(np.zeros(3, np.uint8), rounding="nearest")],
)
def test_unknown_rounding(call):
    with pytest.raises(
        ValueError,
        match=r"Unknown rounding 'nearest'\. Use rounding='truncate' "
        r"\(the seed's listing\) or rounding='round'",
    ):
        call()


def test_encode_non_finite():
    with pytest.raises(ValueError, match=r"normals contains 1 non-finite value\(s\)"):
        hr.encode(np.array([0.0, np.nan, 1.0]))


# Input checks of the transform solves, read from one height of the solve ---------------------

TRANSFORM_CASES = {
    "fft": (hr.Discretization("centred", "wrap", 2.0), {}),
    "dct": (hr.Discretization("one-sided", "free", 2.0), {}),
    "dst": (hr.Discretization("one-sided", "free", 2.0), {"boundary_heights": 0.0}),
}


def _tilted_normals(disc, shape):
    """The normal map of a tilted plane plus a bump: no pixel flat, so that a poisoned pixel is
    not hidden by a zero slope."""
    y, x = np.mgrid[: shape[0], : shape[1]].astype(np.float64)
    return np.array(hr.normals_from_height(0.05 * x - 0.03 * y + 0.1 * np.sin(x + y), disc))


@pytest.mark.parametrize("method", sorted(TRANSFORM_CASES))
@pytest.mark.parametrize(
    "where, value, message",
    [
        ((1, 2, 0), np.nan, r"normals contains 1 non-finite value\(s\)"),
        ((5, 0, 1), np.inf, r"normals contains 1 non-finite value\(s\)"),
        ((0, 4, 2), np.nan, r"normals contains 1 non-finite value\(s\)"),
        ((3, 3, 2), -0.5, r"normals has 1 pixel\(s\) with z <= 0"),
        ((6, 5, 2), 0.0, r"normals has 1 pixel\(s\) with z <= 0"),
    ],
)
def test_transform_solves_refuse_each_bad_pixel(method, where, value, message):
    """A transform solve spreads every slope to every height, so `reconstruct` finds a bad pixel
    from one height; each is still refused with the host's message, wherever it lies (a corner,
    an edge, the centre's neighbour), one map of a stack too."""
    disc, options = TRANSFORM_CASES[method]
    normals = _tilted_normals(disc, (7, 6))
    normals[where] = value
    with pytest.raises(ValueError, match=message):
        hr.reconstruct(normals, disc, method, **options)
    stack = np.stack([_tilted_normals(disc, (7, 6)), normals])
    with pytest.raises(ValueError, match=message):
        hr.reconstruct(stack, disc, method, **options)


@pytest.mark.parametrize("method", sorted(TRANSFORM_CASES))
def test_transform_solves_refuse_codes_facing_away(method):
    disc, options = TRANSFORM_CASES[method]
    codes = np.asarray(hr.encode(_tilted_normals(disc, (7, 6)))).copy()
    codes[6, 5, 2] = 100  # decodes to z < 0
    with pytest.raises(ValueError, match=r"the map \(decoded from its codes\) has 1 pixel\(s\) with z <= 0"):
        hr.reconstruct(codes, disc, method, **options)


@pytest.mark.parametrize("x64, tolerance", [(False, 1e-5), (True, 1e-9)], ids=["float32", "float64"])
@pytest.mark.parametrize("method", sorted(TRANSFORM_CASES))
def test_transform_solves_take_steep_normals_as_asked(method, x64, tolerance):
    """A near-horizontal normal (0 < z < 0.01) warns and is solved as given: finite heights, the
    minimum-norm least-squares solution of the slopes it encodes (a dense lstsq; with the boundary's
    heights given as 0, over the inner pixels), in float32 as users run it and in float64."""
    disc, options = TRANSFORM_CASES[method]
    shape = (7, 6)
    solver = hr.FFT(regularization=0.0) if method == "fft" else method
    with jax.enable_x64(x64):
        normals = _tilted_normals(disc, shape)  # in the working precision
        normals[2, 4] = (np.sqrt(1 - 0.005**2), 0.0, 0.005)
        with pytest.warns(hr.SteepNormalsWarning, match="near-horizontal"):
            result = hr.reconstruct(normals, disc, solver, **options)
        assert result.height.dtype == (np.float64 if x64 else np.float32)
        height = np.asarray(result.height, np.float64)
    d = ghost_matrix(disc.scheme, disc.boundary, disc.scale, disc.y_axis, shape)
    g = -np.concatenate([(normals[..., 0] / normals[..., 2]).ravel(), (normals[..., 1] / normals[..., 2]).ravel()])
    solved = np.ones(shape, bool)
    if "boundary_heights" in options:
        solved[[0, -1], :] = solved[:, [0, -1]] = False
    expected = np.zeros(shape)
    expected[solved] = np.linalg.lstsq(d[:, solved.ravel()], g, rcond=None)[0]
    np.testing.assert_allclose(height, expected, rtol=0, atol=tolerance * np.abs(expected).max())


@pytest.mark.parametrize(
    ("name", "shape"), [("normals_from_slopes", "shape"), ("divergence", r"shape \(\.\.\., H, W\)")]
)
def test_slopes_of_two_shapes_are_refused(name, shape):
    disc = hr.seed_example()
    with pytest.raises(ValueError, match=rf"p and q must be arrays of one {shape}; got \(3, 4\) and \(4, 4\)"):
        getattr(hr, name)(np.zeros((3, 4)), np.zeros((4, 4)), disc)
