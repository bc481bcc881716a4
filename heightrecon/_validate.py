"""Input checks that fail early, with messages that name the problem and the fix.

Value checks (finiteness, signs) need concrete arrays; under `jax.jit` they are skipped and only
shapes are checked, so check inputs once outside the compiled function.
"""

from __future__ import annotations

import concurrent.futures
import functools
import itertools
import os
import warnings
from typing import get_args

import jax
import jax.numpy as jnp
import numpy as np

from ._discretization import Rounding


class HalfPrecisionWarning(UserWarning):
    """Half-precision input (float16, bfloat16) is computed in float32."""


class SteepNormalsWarning(UserWarning):
    """Normals so close to horizontal that their slopes are not to be trusted."""


#: Normals with ``z`` below this (slopes above ~100) are reported as near-horizontal.
STEEP_Z = 0.01


def is_concrete(x) -> bool:
    return not isinstance(x, jax.core.Tracer)  # pyright: ignore[reportAttributeAccessIssue]


def as_array(x, name: str) -> np.ndarray | jax.Array:
    """`x` itself if it is a NumPy or JAX array (a tracer included), else ``numpy.asarray(x)``;
    in the machine's byte order (`native`)."""
    if isinstance(x, jax.Array):
        return x
    try:
        return native(np.asarray(x))
    except (TypeError, ValueError) as error:
        raise ValueError(f"{name} must be an array of numbers; got {type(x).__name__}.") from error


def native(x):
    """A NumPy array of the other byte order (big-endian data read from a file) converted to the
    machine's, which is the only one JAX takes; anything else as it is."""
    if isinstance(x, np.ndarray) and not x.dtype.isnative:
        return x.astype(x.dtype.newbyteorder("="))
    return x


def as_float_array(x, name: str) -> jax.Array:
    """`x` as a JAX array of floating dtype; integers become the default float dtype."""
    x = as_array(x, name)
    dtype = np.dtype(x.dtype)
    if dtype.kind in "iub":
        if isinstance(x, np.ndarray):  # converted on the host: a conversion on the device compiles per shape
            return jax.device_put(x.astype(jnp.result_type(float)))
        return jnp.asarray(x, dtype=jnp.result_type(float))
    if dtype.kind != "f" and dtype != jnp.bfloat16:
        raise ValueError(f"{name} must be real-valued; got dtype {dtype}.")
    if jnp.finfo(dtype).bits < 32:
        # Half precision has 3 significant digits: a 16-bit map does not fit it, and neither
        # JAX's FFT nor a tolerance of CG is defined for it.
        warnings.warn(
            f"{name} of dtype {dtype} are computed in float32 (half precision holds three "
            "digits, too few for the solve).",
            HalfPrecisionWarning,
            stacklevel=3,
        )
        return jnp.asarray(x, dtype=jnp.float32)
    return to_device(x)


def to_device(x) -> jax.Array:
    """`x` as a JAX array of its own: a NumPy array is copied, so that the result never changes
    when the caller later writes into theirs (a computation dispatched asynchronously may still be
    reading it). The dtype is canonicalized (float64 to float32 unless ``jax_enable_x64``).

    A NumPy array is put on the device by `jax.device_put`, which ``jnp.asarray`` is not: that
    compiles a program per shape and dtype. On the CPU `jax.device_put` may read an aligned
    array where it lies, so it is given a copy in aligned memory (`aligned_copy`); a conversion
    of dtype is a copy already."""
    if not isinstance(x, np.ndarray) or isinstance(x, np.ma.MaskedArray):
        return jnp.asarray(x)
    return jax.device_put(aligned_copy(x) if _readable_in_place(x) else x)


#: The alignment in bytes at which the CPU backend reads a NumPy array in place. NumPy aligns its
#: allocations to 16 only, and `jax.device_put` then copies them, at half the speed of a NumPy copy.
HOST_ALIGNMENT = 64


def read_in_place(x) -> jax.Array:
    """A map as the solve reads it, for a caller that waits for the solve before returning
    (`reconstruct`): on the CPU a NumPy array in 64-byte aligned memory is read where it lies,
    and any other is first copied into such memory (one NumPy copy, where `jax.device_put` would
    copy at half that speed). Not for results: the array may share the caller's memory."""
    return jax.device_put(x) if _read_where_it_lies(x) else to_device(x)


def copies_on_read(x) -> bool:
    """Whether `read_in_place` reads the NumPy array `x` through a copy of its own (memory not
    aligned or not contiguous, a dtype converted, or a device that is not the CPU)."""
    return isinstance(x, np.ndarray) and not _read_where_it_lies(x)


def _read_where_it_lies(x) -> bool:
    return _readable_in_place(x) and x.flags.c_contiguous and x.ctypes.data % HOST_ALIGNMENT == 0


def _readable_in_place(x) -> bool:
    """Whether `jax.device_put` may read `x` where it lies, given aligned memory: a non-empty NumPy
    array on the CPU in a dtype it keeps (any other is converted, so copied, anyway)."""
    return (
        isinstance(x, np.ndarray)
        and x.size > 0
        and _default_platform() == "cpu"
        and jax.dtypes.canonicalize_dtype(x.dtype) == x.dtype
    )


def aligned_copy(x: np.ndarray) -> np.ndarray:
    """A C-contiguous copy of `x` in memory aligned to `HOST_ALIGNMENT`."""
    memory = np.empty(x.nbytes + HOST_ALIGNMENT, np.uint8)
    start = -memory.ctypes.data % HOST_ALIGNMENT
    aligned = memory[start : start + x.nbytes].view(x.dtype).reshape(x.shape)
    if x.flags.c_contiguous:
        _copy_in_pieces(aligned, x)
    else:
        np.copyto(aligned, x)
    return aligned


#: Bytes per copy in `_copy_in_pieces`.
COPY_PIECE = 1 << 20
#: Copies of at least this many bytes are shared among the threads of `_copy_threads`.
SHARED_COPY = 8 << 20


def _copy_in_pieces(destination: np.ndarray, source: np.ndarray) -> None:
    """``destination[...] = source`` for C-contiguous arrays of one dtype, `COPY_PIECE` bytes at a
    time. One copy of a large block between addresses of different alignment (NumPy's 16 bytes,
    the backend's 64) runs at a third of the speed of the same bytes copied in pieces: 95 ms
    against 34 for a 4096² map of float32 normals.

    From `SHARED_COPY` bytes on, each of `_copy_threads` copies a run of whole pieces: about half
    of one thread's time goes to the page faults of the fresh destination, and those run in
    parallel (a 2048² map of float32 normals on two cores: 5.1 ms against 10.8)."""
    into, out_of = destination.reshape(-1).view(np.uint8), source.reshape(-1).view(np.uint8)

    def copy(lo: int, hi: int) -> None:
        for start in range(lo, hi, COPY_PIECE):
            end = min(start + COPY_PIECE, hi)
            into[start:end] = out_of[start:end]

    threads = _copy_threads() if into.size >= SHARED_COPY else None
    if threads is None:
        copy(0, into.size)
        return
    pool, count = threads
    pieces = -(-into.size // COPY_PIECE)
    bounds = [min(into.size, COPY_PIECE * (pieces * k // count)) for k in range(count + 1)]
    for done in [pool.submit(copy, lo, hi) for lo, hi in itertools.pairwise(bounds)]:
        done.result()


@functools.cache
def _copy_threads() -> tuple[concurrent.futures.ThreadPoolExecutor, int] | None:
    """The threads that share a large copy, and how many: one per core this process may run on,
    up to 4; `None` on one core."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    count = min(4, cores)
    return (
        (concurrent.futures.ThreadPoolExecutor(count, thread_name_prefix="heightrecon-copy"), count)
        if count > 1
        else None
    )


if hasattr(os, "register_at_fork"):  # a forked child has none of the parent's threads: it starts its own
    os.register_at_fork(after_in_child=_copy_threads.cache_clear)


def _default_platform() -> str:
    device = getattr(jax.config, "jax_default_device", None) or jax.devices()[0]
    return device if isinstance(device, str) else device.platform


def _count_non_finite(values: np.ndarray) -> int:
    finite = np.isfinite(values)
    return 0 if finite.all() else int(finite.size - np.count_nonzero(finite))


def check_finite(x: jax.Array, name: str) -> None:
    if is_concrete(x):
        bad = _count_non_finite(np.asarray(x))
        if bad:
            raise ValueError(
                f"{name} contains {bad} non-finite value(s) (NaN or inf). Replace them first, e.g. "
                f"with numpy.nan_to_num, or exclude those pixels with a mask."
            )


def check_slope_pair(p, q, names: tuple[str, str] = ("p", "q"), *, grid: bool = True) -> None:
    """Two slope fields of one shape: ``(..., H, W)`` where they are a `grid` of pixels (for the
    differences), any shape otherwise (for the pixel-by-pixel normals)."""
    if np.shape(p) != np.shape(q) or (grid and len(np.shape(p)) < 2):
        shape = "shape (..., H, W)" if grid else "shape"
        raise ValueError(
            f"{names[0]} and {names[1]} must be arrays of one {shape}; got {np.shape(p)} and {np.shape(q)}."
        )


def check_normals_shape(normals: np.ndarray | jax.Array, name: str = "normals") -> None:
    """Shape ``(..., H, W, 3)``."""
    if normals.ndim < 3 or normals.shape[-1] != 3:
        raise ValueError(
            f"{name} must have shape (H, W, 3); got shape {tuple(normals.shape)}. Decode an image "
            "with heightrecon.decode first; for two-channel maps rebuild z (heightrecon.io reads them)."
        )


def check_normals(normals: np.ndarray | jax.Array, name: str = "normals", mask=None) -> None:
    """Shape ``(..., H, W, 3)``, finite, and ``z > 0`` at every pixel, or, given a boolean
    ``(H, W)`` `mask` of the pixels whose slopes count (see `pixels_read`), at those."""
    check_normals_shape(normals, name)
    if not is_concrete(normals):
        return
    values = np.asarray(normals)
    if mask is not None:
        values = values[..., np.asarray(mask, bool), :]
    bad = _count_non_finite(values)
    if bad:
        where, fix = _where_and_fix(mask, "Replace them first, e.g. with numpy.nan_to_num, or")
        raise ValueError(f"{name} contains {bad} non-finite value(s) (NaN or inf){where}. {fix}")
    check_facing(values[..., 2], name, mask)


def check_facing(z: np.ndarray, name: str, mask=None) -> None:
    """``z > 0`` (Eq 1): the normal of a height field points up. `z` holds the z components of the
    pixels that count (those of `mask`, if one was given; `mask` only words the message)."""
    if np.size(z) and z.min() <= 0:
        where, fix = _where_and_fix(mask, "Check the channel order and signs of the map, or")
        raise ValueError(
            f"{name} has {int(np.count_nonzero(z <= 0))} pixel(s) with z <= 0{where}, which no "
            f"height field produces (Eq 1). {fix}"
        )
    lowest = float(z.min()) if np.size(z) else 1.0
    if lowest < STEEP_Z:
        warnings.warn(
            f"{name} has {int(np.count_nonzero(z < STEEP_Z))} near-horizontal normal(s) (z < "
            f"{STEEP_Z}, slopes up to {np.sqrt(1 - lowest**2) / lowest:.3g}): a slope that steep is seldom "
            "measured, and each one can dominate the height. Leave them out with "
            f"mask=normals[..., 2] >= {STEEP_Z}, or down-weight them with weights=normals[..., 2] ** 2.",
            SteepNormalsWarning,
            stacklevel=4,
        )


def _where_and_fix(mask, first: str) -> tuple[str, str]:
    if mask is None:
        return "", f"{first} exclude those pixels with a mask."
    return (
        " where the mask keeps their slopes",
        f"{first} leave them and their neighbours out of the mask (a centred difference at a "
        "pixel counts while its neighbours are inside).",
    )


def check_codes(codes, bits: int | None, rounding: str) -> int:
    """Integer colour codes: a known bit depth and values within it; returns the bit depth."""
    if rounding not in get_args(Rounding):
        raise ValueError(
            f"Unknown rounding {rounding!r}. Use rounding='truncate' (the seed's listing) or "
            "rounding='round' (glTF, Blender, Unity)."
        )
    if bits is None or bits not in (8, 16):
        raise ValueError(
            f"Integer codes of dtype {np.dtype(codes.dtype)} have no known bit depth. Pass bits=8 "
            "or bits=16, or convert to uint8 / uint16."
        )
    dtype = np.dtype(codes.dtype)
    holds_only_codes = dtype.kind == "u" and np.iinfo(dtype).max <= 2**bits - 1
    if is_concrete(codes) and np.size(codes) and not holds_only_codes:
        values = np.asarray(codes)
        low, high = int(values.min()), int(values.max())
        if low < 0 or high > 2**bits - 1:
            raise ValueError(
                f"Codes must lie in [0, {2**bits - 1}] for {bits}-bit colour; got [{low}, {high}]. "
                "Pass the right bits=."
            )
    return bits
