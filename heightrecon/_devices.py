"""Maps split over the local devices: a stack along its batch axis, one map along its rows."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec
from jax.typing import ArrayLike


def shard_batch(maps: ArrayLike, devices: Sequence[Any] | None = None) -> jax.Array:
    """`maps`, a stack ``(B, H, W, C)`` (normals, codes or slopes ``(B, H, W)``), placed with an
    equal share of the batch on each of `devices`, a sequence of `jax.Device` (default: every local
    device).

    `reconstruct` on the result runs as one compiled call whose work follows the data: each device
    solves its own maps (the FFT, DCT and DST methods; CG takes one map at a time), and the heights
    come back split the same way. On one device this is a plain transfer. For several hosts, start
    each process with ``jax.distributed.initialize()`` (see README, "Several devices") and shard
    the maps each host holds over its own devices.

    Raises `ValueError` if the batch does not split evenly over the devices.
    """
    shape = np.shape(maps)
    if len(shape) < 3:
        raise ValueError(f"shard_batch takes a stack (B, H, W, ...) of maps; got shape {shape}.")
    return _split(maps, devices, "batch", f"a batch of {shape[0]} maps does", "pad the stack")


def shard_rows(map_: ArrayLike, devices: Sequence[Any] | None = None) -> jax.Array:
    """One map ``(H, W, ...)`` placed with an equal share of its rows on each of `devices`
    (default: every local device), for ``reconstruct(..., method=FFT(split_rows=True))``, which
    splits its solve over every local device (a map placed on fewer is moved first).

    Raises `ValueError` if the rows do not split evenly over the devices.
    """
    shape = np.shape(map_)
    if len(shape) < 2:
        raise ValueError(f"shard_rows takes one map (H, W, ...); got shape {shape}.")
    return _split(map_, devices, "rows", f"{shape[0]} rows do", "crop or pad the map")


def _split(x: ArrayLike, devices: Sequence[Any] | None, axis: str, subject: str, fix: str) -> jax.Array:
    """`x` placed with an equal share of its first axis on each of `devices` (every local device
    for `None`), named `axis` in the mesh. If the shares would not be equal, `ValueError` saying
    that `subject` not split evenly, and the `fix`."""
    chosen = list(jax.local_devices() if devices is None else devices)
    if not chosen:
        raise ValueError("devices is empty; pass None for every local device, or a list of jax devices.")
    length, count = np.shape(x)[0], len(chosen)
    if length % count:
        raise ValueError(
            f"{subject} not split evenly over {count} devices; {fix} to a multiple of {count}, "
            f"or pass devices=jax.local_devices()[:k] for a k that divides {length}."
        )
    mesh = Mesh(np.asarray(chosen), (axis,))
    return jax.device_put(x, NamedSharding(mesh, PartitionSpec(axis)))
