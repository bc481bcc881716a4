"""Conventions: presets, spec strings, their discretizations, and detection by integrability."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

import heightrecon as hr
from heightrecon import io
from heightrecon.conventions import (
    PRESETS,
    Convention,
    as_convention,
    curl_ratio,
    detect_convention,
)
from heightrecon.data import bricks_paths
from heightrecon.surfaces import gaussian_bumps, sinusoid

SCHEMES = ("one-sided", "centred")
BOUNDARIES = ("wrap", "extrapolate", "duplicate", "free")
#: Every preset, and two computer-vision frames (red and green swapped, with a sign).
CONVENTIONS = ("opengl", "directx", "seed", "y-x+z+", "y+x-z+")


def _surface(shape=(24, 20)):
    return np.asarray(gaussian_bumps(shape, seed=3), np.float64)


def _stored_map(conv, scheme="centred", boundary="wrap", scale=2.0, shape=(24, 20)):
    """A normal map of `_surface` made in `conv`, in stored channel order, and its discretization."""
    conv = as_convention(conv)
    disc = conv.discretization(scheme, boundary, scale)
    n = np.asarray(hr.normals_from_height(_surface(shape), disc), np.float64)
    return conv.axes_to_channels(n), disc


def test_presets_and_aliases():
    assert as_convention("OpenGL") is PRESETS["opengl"]
    assert as_convention("unreal") is PRESETS["directx"]
    assert as_convention("gltf") is PRESETS["opengl"]
    assert PRESETS["opengl"].spec == "x+y+z+"
    assert PRESETS["directx"].spec == "x+y-z+"
    assert PRESETS["seed"].spec == "x-y-z+"
    assert as_convention("x+y-z+") == PRESETS["directx"]
    assert as_convention("x+y-z+").name == "directx"
    assert str(as_convention("y-x+z+")) == "y-x+z+"
    assert str(PRESETS["seed"]) == "seed (x-y-z+)"
    conv = as_convention("y-x+z+")
    assert conv.axes == (1, 0, 2) and conv.signs == (-1, 1, 1)
    assert conv.sign_pair == (1, -1)
    assert hash(conv) == hash(as_convention("y-x+z+"))


@pytest.mark.parametrize(
    "bad, message",
    [
        ("opengll", "Unknown convention 'opengll'. Use a preset"),
        ("x+x-z+", "must name each of x, y and z once"),
        ("x+y-", "Unknown convention"),
        (3, "A convention is a name or spec string"),
    ],
)
def test_bad_convention(bad, message):
    with pytest.raises(ValueError, match=message):
        as_convention(bad)


def test_bad_fields():
    with pytest.raises(ValueError, match="permutation"):
        Convention((0, 0, 2))
    with pytest.raises(ValueError, match=r"\+1 or -1"):
        Convention((0, 1, 2), (1, 2, 1))


def test_discretizations_of_the_presets():
    assert PRESETS["seed"].discretization("centred", "wrap", 4.0) == hr.seed_example()
    gl = PRESETS["opengl"].discretization()
    assert (gl.left_handed, gl.y_axis) == (False, "up")
    dx = PRESETS["directx"].discretization()
    assert (dx.left_handed, dx.y_axis) == (False, "down")
    assert as_convention("x-y+z+").discretization().y_axis == "down"


@pytest.mark.parametrize("left, y_axis", list(itertools.product((False, True), ("down", "up"))))
def test_from_discretization_inverts_discretization(left, y_axis):
    disc = hr.Discretization("one-sided", "free", 3.0, left_handed=left, y_axis=y_axis)
    for axes in itertools.permutations(range(3)):
        conv = Convention.from_discretization(disc, axes)
        assert conv.axes == axes
        assert conv.discretization("one-sided", "free", 3.0) == disc


def test_channel_order_round_trip_and_z_sign():
    n = np.random.default_rng(0).normal(size=(3, 4, 3))
    conv = as_convention("z-y+x+")
    stored = conv.axes_to_channels(n)
    np.testing.assert_array_equal(stored[..., 0], -n[..., 2])
    np.testing.assert_array_equal(stored[..., 2], n[..., 0])
    np.testing.assert_array_equal(conv.channels_to_axes(stored), n)


def test_opengl_and_directx_differ_by_the_sign_of_green_for_centred_maps():
    # OpenGL and DirectX maps of one height field differ exactly by the sign of green.
    gl, _ = _stored_map("opengl")
    dx, _ = _stored_map("directx")
    np.testing.assert_allclose(dx, gl * np.array([1, -1, 1]), atol=1e-7)


@pytest.mark.parametrize("scheme, boundary", list(itertools.product(SCHEMES, BOUNDARIES)))
@pytest.mark.parametrize("name", CONVENTIONS)
def test_curl_vanishes_in_the_right_convention_only(scheme, boundary, name):
    conv = as_convention(name)
    stored, disc = _stored_map(conv, scheme, boundary)
    assert curl_ratio(conv.channels_to_axes(stored), disc) < 1e-5
    swapped = Convention((conv.axes[1], conv.axes[0], conv.axes[2]), conv.signs)
    one_flipped = Convention(conv.axes, tuple(-s if a == 1 else s for a, s in zip(conv.axes, conv.signs, strict=True)))
    for wrong in (swapped, one_flipped):
        assert curl_ratio(wrong.channels_to_axes(stored), wrong.discretization(scheme, boundary, 2.0)) > 0.2


@pytest.mark.parametrize("scheme, boundary", list(itertools.product(SCHEMES, BOUNDARIES)))
@pytest.mark.parametrize("name", CONVENTIONS)
def test_detection_finds_the_convention_up_to_both_signs(scheme, boundary, name):
    conv = as_convention(name)
    stored, _ = _stored_map(conv, scheme, boundary)
    found = detect_convention(stored, scheme=scheme, boundary=boundary, x_sign=conv.sign(0))
    assert found.convention == conv
    assert found.alternative == conv.flipped()
    assert found.curl < 1e-5 and found.confidence > 0.99
    assert len(found.candidates) == 4
    other_prior = detect_convention(stored, scheme=scheme, boundary=boundary, x_sign=-conv.sign(0))
    assert other_prior.convention == conv.flipped()


def test_detection_under_another_rule_still_finds_smooth_maps():
    stored, _ = _stored_map("directx", "one-sided", "free", shape=(48, 40))
    found = detect_convention(stored)  # assumes centred wrap-around
    assert found.convention == PRESETS["directx"]
    assert found.confidence > 0.5


def test_detection_on_quantized_maps():
    stored, _disc = _stored_map("directx", shape=(48, 40))
    codes = np.asarray(hr.encode(stored, bits=8))
    found = detect_convention(np.asarray(hr.decode(codes), np.float64))
    assert found.convention == PRESETS["directx"]
    assert 1e-4 < found.curl < 0.1  # quantized: small, not zero
    assert found.confidence > 0.8


def test_bricks_map_is_opengl_of_the_negated_height_or_the_seed():
    nm = io.read_normal_map(bricks_paths()[1])
    found = detect_convention(nm.normals, scheme="centred", boundary="wrap", scale=4.0)
    assert found.convention == PRESETS["opengl"]
    assert found.alternative == PRESETS["seed"]
    assert 1e-4 < found.curl < 0.05  # 8-bit: the curl is small but not zero
    assert found.confidence > 0.9
    assert "equally the seed (x-y-z+) map of the negated height" in found.describe()
    assert detect_convention(nm.normals, x_sign=-1).convention == PRESETS["seed"]


def test_detection_reports_what_it_cannot_tell():
    flat = np.zeros((8, 8, 3))
    flat[..., 2] = 1
    found = detect_convention(flat)
    assert np.isnan(found.curl) and found.confidence == 0
    assert "flat map" in found.describe()
    # A height that depends on x only: the sign of y cannot be seen.
    h = np.asarray(sinusoid((16, 16), frequencies=(2, 0)), np.float64)
    n = np.asarray(hr.normals_from_height(h, PRESETS["directx"].discretization()), np.float64)
    assert detect_convention(n).confidence < 0.01


def test_detection_ignores_invalid_pixels():
    stored, _ = _stored_map("directx")
    broken = stored.copy()
    broken[5:8, 4:9] = np.nan
    valid = np.isfinite(broken).all(axis=-1)
    found = detect_convention(broken, valid=valid)
    assert found.convention == PRESETS["directx"] and found.curl < 1e-5


def test_z_channel_is_found_anywhere():
    conv = as_convention("z+x+y+")
    stored, _ = _stored_map(conv)
    assert detect_convention(stored).convention == conv


def test_detected_convention_reconstructs_the_height():
    stored, disc = _stored_map("y-x+z+", "one-sided", "wrap", shape=(16, 12))
    found = detect_convention(stored, scheme="one-sided", boundary="wrap")
    nm = io.normal_map_from_pixels(stored.astype(np.float32))
    normals, valid = nm.arranged(found.convention)
    assert valid.all()
    result = hr.reconstruct(normals, found.convention.discretization("one-sided", "wrap", 2.0), method="telescoping")
    rmse = hr.rmse_modulo_null_space(result.height, _surface((16, 12)), disc)
    assert float(rmse) < 1e-4


def test_opencv_camera_normals_read_as_the_surface_they_show():
    """The ``opencv`` preset (alias ``camera``): a height field seen head-on by a camera (x right,
    y down, z forward), at ``z = d − h``, has the camera-space normal ``−(h_x, h_y, 1)`` towards
    the camera (the cross product of the tangents ``(1, 0, −h_x)`` and ``(0, 1, −h_y)``, turned
    to face it). Built so from one-sided differences down the rows, such normals read back through
    the preset's discretization to the heights, up to their mean."""
    assert as_convention("camera") is PRESETS["opencv"]
    assert PRESETS["opencv"].spec == "x+y-z-"
    height = np.asarray(_surface((24, 20)), np.float64)
    scale = 4.0
    h_x = scale * (np.roll(height, -1, axis=1) - height)  # wrap-around, y growing down the rows
    h_y = scale * (np.roll(height, -1, axis=0) - height)
    n_camera = -np.stack([h_x, h_y, np.ones_like(height)], axis=-1)
    n_camera /= np.linalg.norm(n_camera, axis=-1, keepdims=True)
    cv = PRESETS["opencv"]
    disc = cv.discretization("one-sided", "wrap", scale)
    read = np.asarray(hr.reconstruct(cv.channels_to_axes(n_camera), disc, "fft").height, np.float64)
    truth = height - height.mean()
    assert np.max(np.abs(read - read.mean() - truth)) < 1e-4 * np.ptp(truth)
