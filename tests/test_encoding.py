"""Range compression (Eq 2) and quantization to 8 and 16 bits, truncating and rounding, with the
decoders that match (DESIGN.md §3)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import heightrecon as hr

pytestmark = pytest.mark.usefixtures("x64")

BITS = (8, 16)
RULES = ("truncate", "round")


def _unit_normals(count, rng, dtype=np.float64):
    v = rng.standard_normal((count, 3))
    v[:, 2] = np.abs(v[:, 2])
    return (v / np.linalg.norm(v, axis=1, keepdims=True)).astype(dtype)


def _test_values(rng):
    """Random components in [-1, 1], the extremes, and values at and next to the bin edges."""
    values = [rng.uniform(-1, 1, 20000), np.array([-1.0, 1.0, 0.0])]
    for top in (255, 65535):
        edges = 2 * np.arange(0, top + 1, max(1, top // 300)) / top - 1
        values += [edges, np.nextafter(edges, -2), np.nextafter(edges, 2)]
    return np.clip(np.concatenate(values), -1.0, 1.0)


@pytest.mark.parametrize("rounding", RULES)
@pytest.mark.parametrize("bits", BITS)
def test_decode_encode_within_half_a_step(bits, rounding):
    top = 2**bits - 1
    n = _test_values(np.random.default_rng(41))
    codes = hr.encode(n, bits=bits, rounding=rounding)
    assert codes.dtype == {8: jnp.uint8, 16: jnp.uint16}[bits]
    back = np.asarray(hr.decode(codes, rounding=rounding))
    half_step = 1.0 / top  # half of the code width 2/(2^b - 1)
    assert np.abs(back - n).max() <= half_step * (1 + 1e-9)
    assert hr.quantization_step(bits) == pytest.approx(2 * half_step)
    # The extremes survive.
    ends = np.asarray(hr.decode(hr.encode(np.array([-1.0, 1.0]), bits=bits, rounding=rounding), rounding=rounding))
    assert np.abs(ends - [-1.0, 1.0]).max() <= half_step


@pytest.mark.parametrize("rounding", RULES)
@pytest.mark.parametrize("bits", BITS)
def test_every_code_round_trips(bits, rounding):
    """encode(decode(c)) == c for every code: each decoded value lies inside its own bin."""
    top = 2**bits - 1
    dtype = {8: np.uint8, 16: np.uint16}[bits]
    codes = np.arange(top + 1).astype(dtype)
    np.testing.assert_array_equal(hr.encode(hr.decode(codes, rounding=rounding), bits=bits, rounding=rounding), codes)


@pytest.mark.parametrize("bits", BITS)
def test_truncation_decodes_at_the_bin_centre(bits):
    """Code c of a truncating encoder stands for [2c/T - 1, 2(c+1)/T - 1), T = 2^b - 1; it
    decodes to the centre; the top code, reached only by n = 1, decodes to 1."""
    top = 2**bits - 1
    c = np.arange(top + 1)
    lower, upper = 2 * c / top - 1, 2 * (c + 1) / top - 1
    expected = np.where(c == top, 1.0, (lower + upper) / 2)
    dtype = {8: np.uint8, 16: np.uint16}[bits]
    np.testing.assert_allclose(hr.decode(c.astype(dtype)), expected, rtol=0, atol=1e-15)
    # And the encoder puts every value of the bin on c.
    inside = lower[:-1] + (upper[:-1] - lower[:-1]) * np.random.default_rng(42).uniform(0, 1, top)
    np.testing.assert_array_equal(hr.encode(inside, bits=bits, rounding="truncate"), c[:-1])


@pytest.mark.parametrize("bits", BITS)
def test_rounding_rule(bits):
    """glTF / Blender / Unity: c = round((n + 1)/2 · T), decoded as c/T · 2 - 1."""
    top = 2**bits - 1
    rng = np.random.default_rng(43)
    n = rng.uniform(-1, 1, 5000)
    np.testing.assert_array_equal(hr.encode(n, bits=bits, rounding="round"), np.round((n + 1) / 2 * top))
    c = rng.integers(0, top + 1, 5000).astype({8: np.uint8, 16: np.uint16}[bits])
    np.testing.assert_allclose(hr.decode(c, rounding="round"), c / top * 2 - 1, rtol=0, atol=1e-15)


def test_seed_listing_in_float32():
    """(unsigned char)(127.5f * (n + 1.0f)), the seed's listing, in numpy float32."""
    n = _unit_normals(200000, np.random.default_rng(44), np.float32)
    listing = (np.float32(127.5) * (n + np.float32(1.0))).astype(np.uint8)
    codes = hr.encode(jnp.asarray(n, jnp.float32), bits=8, rounding="truncate")
    np.testing.assert_array_equal(np.asarray(codes), listing)
    with jax.enable_x64(False):
        np.testing.assert_array_equal(np.asarray(hr.encode(n, bits=8)), listing)


def test_compress_decompress_eq2():
    n = _unit_normals(100, np.random.default_rng(45))
    c = np.asarray(hr.compress(n))
    np.testing.assert_allclose(c, (n + 1) / 2, atol=1e-16)
    assert c.min() >= 0 and c.max() <= 1
    np.testing.assert_allclose(hr.decompress(c), n, atol=1e-15)
    # Floating-point colour is decoded with Eq 2's 2C - 1, whatever the rounding.
    np.testing.assert_allclose(hr.decode(c, rounding="round"), n, atol=1e-15)


@pytest.mark.parametrize("rounding", RULES)
def test_renormalize(rounding):
    n = _unit_normals(1000, np.random.default_rng(46))
    codes = hr.encode(n, bits=8, rounding=rounding)
    plain = np.asarray(hr.decode(codes, rounding=rounding))
    unit = np.asarray(hr.decode(codes, rounding=rounding, renormalize=True))
    np.testing.assert_allclose(np.linalg.norm(unit, axis=-1), 1.0, atol=1e-14)
    np.testing.assert_allclose(unit, plain / np.linalg.norm(plain, axis=-1, keepdims=True), atol=1e-15)
    assert np.abs(np.linalg.norm(plain, axis=-1) - 1).max() > 1e-4  # renormalizing did something
    # Renormalizing stays within the quantization: at most √3 half-steps from the true normal.
    assert np.linalg.norm(unit - n, axis=-1).max() <= 2 * np.sqrt(3) / 255


def test_bit_depth_from_dtype_and_bits():
    c8 = np.array([0, 128, 255], np.uint8)
    c16 = np.array([0, 32768, 65535], np.uint16)
    np.testing.assert_allclose(hr.decode(c8), (np.array([0.5, 128.5, 255.0]) / 127.5 - 1).clip(max=1))
    np.testing.assert_allclose(hr.decode(c16), (np.array([0.5, 32768.5, 65535.0]) / 32767.5 - 1).clip(max=1))
    # Wider integer dtypes need bits=.
    np.testing.assert_allclose(hr.decode(c16.astype(np.int32), bits=16), hr.decode(c16))
    np.testing.assert_allclose(
        hr.decode(c8.astype(np.int64), bits=8, rounding="round"), hr.decode(c8, rounding="round")
    )


def test_dtypes():
    n32 = jnp.asarray(_unit_normals(10, np.random.default_rng(47)), jnp.float32)
    assert hr.encode(n32, bits=16).dtype == jnp.uint16
    assert hr.decode(hr.encode(n32)).dtype == jnp.float64  # the default float dtype here
    assert hr.compress(n32).dtype == jnp.float32
    with jax.enable_x64(False):
        assert hr.decode(np.array([0, 255], np.uint8)).dtype == jnp.float32
