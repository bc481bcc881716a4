"""The seed author's example, byte for byte (Section 2.5): Bricks.png → intensity → centred
differences, wrap-around, σ = 4, left-handed, y up → 8-bit truncation == BricksNormal.png."""

import functools

import jax
import jax.numpy as jnp
import numpy as np

import heightrecon as hr
from heightrecon.data import bricks_paths
from heightrecon.io import read_image


@functools.cache
def _images():
    texture, normal_map = bricks_paths()
    rgb, expected = read_image(texture), read_image(normal_map)
    return rgb, expected


def test_files_are_what_the_seed_describes():
    rgb, expected = _images()
    assert rgb.dtype == np.uint8 and rgb.shape == (512, 512, 4)
    assert expected.dtype == np.uint8 and expected.shape == (512, 512, 4)
    assert np.all(expected[..., 3] == 255)


def test_bricks_byte_exact_float32_default():
    """With the default configuration (float32), as a user runs it."""
    rgb, expected = _images()
    with jax.enable_x64(False):
        heights = hr.intensity(rgb)
        assert heights.dtype == jnp.float32
        normals = hr.normals_from_height(heights, hr.seed_example())
        assert normals.dtype == jnp.float32
        codes = np.asarray(hr.encode(normals, bits=8, rounding="truncate"))
    assert codes.shape == (512, 512, 3)
    np.testing.assert_array_equal(codes, expected[..., :3])


def test_bricks_byte_exact_float64():
    """In float64 (x64 on), and in float32 given explicitly with x64 on: the dtype is kept and
    the bytes are the same."""
    rgb, expected = _images()
    with jax.enable_x64(True):
        heights = hr.intensity(rgb)
        assert heights.dtype == jnp.float64
        n64, n32 = _seed_normals(heights, jnp.asarray(heights, jnp.float32))
        assert n64.dtype == jnp.float64 and n32.dtype == jnp.float32
        for normals in (n64, n32):
            codes = np.asarray(hr.encode(normals, bits=8, rounding="truncate"))
            np.testing.assert_array_equal(codes, expected[..., :3])


@jax.jit
def _seed_normals(*heights):
    return tuple(hr.normals_from_height(h, hr.seed_example()) for h in heights)


def test_intensity_is_the_seed_formula():
    rgb, _ = _images()
    with jax.enable_x64(True):
        grey = np.asarray(hr.intensity(rgb))
    reference = (0.2125 * rgb[..., 0].astype(float) + 0.7154 * rgb[..., 1] + 0.0721 * rgb[..., 2]) / 255
    np.testing.assert_allclose(grey, reference, rtol=1e-15, atol=1e-15)


def test_every_setting_matters():
    """The match is not an accident: changing any one setting of the example breaks it."""
    rgb, expected = _images()
    tile = slice(0, 128)
    with jax.enable_x64(False):
        heights = hr.intensity(rgb)[tile, tile]
        seed = hr.seed_example()
        others = (
            seed.replace(y_axis="down"),
            seed.replace(left_handed=False),
            seed.replace(scale=2.0),
            seed.replace(scheme="one-sided"),
        )
        for other, normals in zip(others, _each_normals(heights, others), strict=True):
            codes = np.asarray(hr.encode(normals, bits=8, rounding="truncate"))
            mismatch = np.mean(codes[1:-1, 1:-1] != expected[tile, tile, :3][1:-1, 1:-1])
            assert mismatch > 0.1, other


@functools.partial(jax.jit, static_argnums=1)
def _each_normals(heights, discs):
    return tuple(hr.normals_from_height(heights, d) for d in discs)
