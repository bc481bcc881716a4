"""How maps reach the solve: `reconstruct` reads a NumPy map where it lies when the CPU backend
can (64-byte aligned memory), else from one aligned copy (NumPy aligns to 16 only); every other
entry point copies, so that no JAX array the library returns shares memory the caller may write."""

from __future__ import annotations

import jax
import numpy as np
import pytest

import heightrecon as hr
from heightrecon._validate import HOST_ALIGNMENT, read_in_place, to_device

DISC = hr.Discretization("centred", "wrap", 4.0)


def _at(values: np.ndarray, by: int) -> np.ndarray:
    """A C-contiguous copy of `values` whose data starts `by` bytes past a 64-byte boundary."""
    raw = np.empty(values.nbytes + 2 * HOST_ALIGNMENT, np.uint8)
    start = (-raw.ctypes.data) % HOST_ALIGNMENT + by
    out = raw[start : start + values.nbytes].view(values.dtype).reshape(values.shape)
    out[...] = values
    assert out.ctypes.data % HOST_ALIGNMENT == by
    return out


def _map(kind: str) -> np.ndarray:
    y, x = np.mgrid[0:40, 0:36] / 6.0
    normals = np.array(hr.normals_from_height(np.sin(x) * np.cos(y), DISC), np.float32)
    return np.array(hr.encode(normals)) if kind == "codes" else normals


@pytest.mark.parametrize("kind", ["codes", "normals"])
def test_an_aligned_map_is_read_in_place_and_any_other_from_an_aligned_copy(kind):
    values = _map(kind)
    aligned = _at(values, 0)
    assert read_in_place(aligned).unsafe_buffer_pointer() == aligned.ctypes.data
    for other in (_at(values, 16), _at(values, 16)[:, ::2]):  # NumPy's alignment; a strided view
        read = read_in_place(other)
        assert read.unsafe_buffer_pointer() % HOST_ALIGNMENT == 0
        assert read.unsafe_buffer_pointer() != other.ctypes.data
        np.testing.assert_array_equal(np.asarray(read), other)
    expected = np.asarray(hr.reconstruct(aligned, DISC).height)
    np.testing.assert_array_equal(np.asarray(hr.reconstruct(_at(values, 16), DISC).height), expected)


@pytest.mark.parametrize("kind", ["codes", "normals"])
@pytest.mark.parametrize("shared", [False, True], ids=["one thread", "threads"])
def test_a_copy_in_pieces_splitting_values_is_exact(monkeypatch, kind, shared):
    """The aligned copy goes piece by piece, by one thread or shared among several; pieces that
    end inside a value (1000 bytes, not a multiple of 3 channels of 4 bytes) still give back every
    byte."""
    from heightrecon import _validate

    monkeypatch.setattr(_validate, "COPY_PIECE", 1000)
    monkeypatch.setattr(_validate, "SHARED_COPY", 1 if shared else 1 << 62)
    values = _at(_map(kind), 16)
    read = read_in_place(values)
    assert read.unsafe_buffer_pointer() % HOST_ALIGNMENT == 0
    np.testing.assert_array_equal(np.asarray(read).view(np.uint8), values.view(np.uint8))


def test_arrays_the_library_keeps_do_not_share_the_caller_s_memory():
    values = _at(_map("normals"), 0)
    kept = to_device(values)
    values[0, 0] = 7.0
    assert float(kept[0, 0, 0]) != 7.0


def test_bad_pixels_of_a_copied_map_are_still_found():
    normals = _map("normals")
    normals[5, 7] = np.nan
    with pytest.raises(ValueError, match="normals contains 3 non-finite value"):  # the pixel's 3 components
        hr.reconstruct(_at(normals, 16), DISC)
    mask = np.ones(normals.shape[:2], bool)
    mask[3:9, 4:11] = False  # the NaN is read by no counting equation
    height = np.asarray(hr.reconstruct(_at(normals, 16), DISC, mask=mask).height)
    assert np.isnan(height[5, 7]) and np.isfinite(height[mask]).all()


def test_big_endian_arrays_are_read_as_the_native_ones():
    """Arrays of the other byte order (big-endian data from a file) give the native arrays'
    results, where JAX alone refuses them."""
    normals = _map("normals")
    for native, swapped in (
        (normals, normals.astype(">f4")),
        (np.array(hr.encode(normals)), np.array(hr.encode(normals)).astype(">u1")),
        (np.array(hr.encode(normals, bits=16)), np.array(hr.encode(normals, bits=16)).astype(">u2")),
    ):
        expected = np.asarray(hr.reconstruct(native, DISC).height)
        np.testing.assert_array_equal(np.asarray(hr.reconstruct(swapped, DISC).height), expected)
    gx, gy = np.gradient(np.asarray(hr.surfaces.peaks((20, 18))))[::-1]
    expected = np.asarray(hr.reconstruct_slopes(gx, gy).height)
    np.testing.assert_array_equal(
        np.asarray(hr.reconstruct_slopes(gx.astype(">f8"), gy.astype(">f8")).height), expected
    )


@pytest.mark.filterwarnings("ignore:os.fork")
def test_a_forked_child_copies_with_its_own_threads(monkeypatch):
    """A child forked after a shared copy has none of the parent's threads, and may hold their
    queue's lock as it was at the fork: its copies must start threads of their own, not wait."""
    import os
    import time

    from heightrecon import _validate

    monkeypatch.setattr(_validate, "SHARED_COPY", 1)
    values = _at(_map("normals"), 16)
    read_in_place(values)  # the parent's threads exist now
    child = os.fork()
    if child == 0:  # pragma: no cover (the child)
        exact = np.array_equal(np.asarray(read_in_place(values)).view(np.uint8), values.view(np.uint8))
        os._exit(0 if exact else 1)
    deadline = time.monotonic() + 60
    while (status := os.waitpid(child, os.WNOHANG))[0] == 0 and time.monotonic() < deadline:
        time.sleep(0.05)
    if status[0] == 0:
        os.kill(child, 9)
        os.waitpid(child, 0)
        pytest.fail("the forked child's copy did not finish in 60 s")
    assert os.waitstatus_to_exitcode(status[1]) == 0


TWO_PASS_CASES = [  # each transform method; the first pass reads the map by the same windows for every rule
    ("centred", "wrap", "fft", (40, 36)),
    ("one-sided", "free", "dct", (31, 40)),
]


@pytest.mark.parametrize("scheme, boundary, method, shape", TWO_PASS_CASES)
def test_a_large_copied_map_is_solved_in_two_passes_as_in_one(monkeypatch, scheme, boundary, method, shape):
    """A map `reconstruct` copies is read into its divergence by a first pass and solved from that
    by a second, its copy freed in between (`TWO_PASS_PIXELS`, lowered here so that a small map
    takes that path): in float64 the height is the truth's (a random height, its normals from the
    ghost-cell differences of Eq 5-11 in plain NumPy) up to the free constants, and, from the
    normals as from their 8-bit codes, every output equals the one-pass solve's, up to the order in
    which the compiler takes the same arithmetic."""
    from conftest import reference_normals

    import heightrecon._reconstruct as reconstruct_module

    with jax.enable_x64(True):
        disc = hr.Discretization(scheme, boundary, 2.0)
        truth = np.random.default_rng(5).normal(size=shape)
        normals = _at(reference_normals(truth, scheme, boundary, disc.scale, "down", False), 16)
        codes = _at(np.asarray(hr.encode(normals)), 16)
        results = {}
        for passes, pixels in ((2, 1), (1, 1 << 40)):
            monkeypatch.setattr(reconstruct_module, "TWO_PASS_PIXELS", pixels)
            assert reconstruct_module._solved_in_two_passes(hr.METHODS[method](), normals, _outline(disc, shape)) == (
                passes == 2
            )
            results[passes] = [hr.reconstruct(m, disc, method) for m in (normals, codes)]
        error = hr.rmse_modulo_null_space(results[2][0].height, truth, disc)
        assert float(error) < 1e-10 * np.sqrt(np.mean(truth**2))
        for two, one in zip(results[2], results[1], strict=True):
            assert bool(two.converged) == bool(one.converged)
            # Two compiled programs of the same arithmetic: equal up to how the compiler orders it
            # (bit for bit with this suite's flags; 2 units in the last place apart when XLA splits
            # its code differently). The bound is 16 units of the largest height.
            units = 16 * np.finfo(np.float64).eps * float(np.max(np.abs(np.asarray(one.height))))
            for field in ("height", "free_constants", "checkerboard", "checkerboard_limit"):
                np.testing.assert_allclose(
                    np.asarray(getattr(two, field)), np.asarray(getattr(one, field)), rtol=0, atol=units
                )


def _outline(disc, shape):
    from heightrecon._problem import Problem

    return Problem.outline(shape, np.float64, disc)


def test_two_passes_take_only_copied_maps_and_methods_that_read_the_divergence(monkeypatch):
    """An aligned NumPy map and a JAX array are read where they lie (no copy to free), and CG
    reads the slopes themselves: none of them takes the two passes."""
    import jax.numpy as jnp

    import heightrecon._reconstruct as reconstruct_module

    monkeypatch.setattr(reconstruct_module, "TWO_PASS_PIXELS", 1)
    normals, outline = _map("normals"), _outline(DISC, (40, 36))
    two_passes = reconstruct_module._solved_in_two_passes
    assert two_passes(hr.FFT(), _at(normals, 16), outline)
    assert not two_passes(hr.FFT(), _at(normals, 0), outline)
    assert not two_passes(hr.FFT(), jnp.asarray(normals), outline)
    assert not two_passes(hr.CG(), _at(normals, 16), outline)
    assert not two_passes(hr.FFT(split_rows=True), _at(normals, 16), outline)


def test_bad_pixels_of_a_map_solved_in_two_passes_are_still_found(monkeypatch):
    """A NaN inside the map, or codes facing away, found by the second pass's centre height, in
    float32 as users run: the same errors as the one-pass solve; the map is not written."""
    import heightrecon._reconstruct as reconstruct_module

    monkeypatch.setattr(reconstruct_module, "TWO_PASS_PIXELS", 1)
    normals = _map("normals")
    normals[5, 7] = np.nan
    given = _at(normals, 16)
    with pytest.raises(ValueError, match="normals contains 3 non-finite value"):
        hr.reconstruct(given, DISC)
    assert np.isnan(given[5, 7]).all() and np.isfinite(np.delete(given.reshape(-1, 3), 5 * 36 + 7, 0)).all()
    codes = np.array(hr.encode(_map("normals")))
    codes[9, 3, 2] = 0  # z decodes below 0: a normal facing away
    with pytest.raises(ValueError, match="z"):
        hr.reconstruct(_at(codes, 16), DISC)


def test_a_stack_solved_in_two_passes_is_solved_as_in_one(monkeypatch):
    """A stack ``(B, H, W, 3)`` of 8-bit codes, in float32 as users run it: each map's outputs in
    two passes equal the one-pass solve's."""
    import heightrecon._reconstruct as reconstruct_module

    y, x = np.mgrid[0:40, 0:36] / 6.0
    heights = [np.sin(x) * np.cos(y), np.cos(1.3 * x) * np.sin(0.7 * y)]
    stack = _at(np.stack([np.array(hr.encode(hr.normals_from_height(h, DISC))) for h in heights]), 16)
    results = []
    for pixels in (1, 1 << 40):
        monkeypatch.setattr(reconstruct_module, "TWO_PASS_PIXELS", pixels)
        results.append(hr.reconstruct(stack, DISC))
    two, one = results
    assert two.height.shape == (2, 40, 36) and two.height.dtype == np.float32
    for field in ("height", "free_constants", "checkerboard", "checkerboard_limit"):
        np.testing.assert_array_equal(np.asarray(getattr(two, field)), np.asarray(getattr(one, field)))
