"""How maps reach the solve: `reconstruct` reads a NumPy map where it lies when the CPU backend
can (64-byte aligned memory), else from one aligned copy (NumPy aligns to 16 only); every other
entry point copies, so that no JAX array the library returns shares memory the caller may write."""

from __future__ import annotations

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
