"""Slabs of rows along one axis of a grid: one row read, rows padded, rows added in place.

A difference table (`_stencil`) is a run of regular rows and a few boundary rows near each end of
an axis. The stencil passes of the gradient and its transpose (`_gradient`) and of the normal
operator (`_objective`) compute the run as whole slices and add the boundary rows with these
helpers: one or two small updates in place, or one fusable sum of padded rows.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def row_at(x: jax.Array, index: int, axis: int) -> jax.Array:
    """Row `index` of `x` along `axis`, keeping that axis (length 1)."""
    return jax.lax.slice_in_dim(x, index, index + 1, axis=axis)


def pad_along(x: jax.Array, before: int, after: int, axis: int) -> jax.Array:
    """`x` with `before` and `after` zero rows added along `axis`."""
    config = [(0, 0, 0)] * x.ndim
    config[axis] = (before, after, 0)
    return jax.lax.pad(x, jnp.zeros((), x.dtype), config)


def add_rows(x: jax.Array, rows: dict[int, list[jax.Array]], axis: int) -> jax.Array:
    """`x` plus, at each index along `axis`, the sum of its list of rows (each of length 1 there).

    Nearby indices are updated together, one slab in place per cluster: a boundary touches only
    rows near the ends, so this is one or two small updates however many rows change.
    """
    indices = sorted(rows)
    clusters = []
    for index in indices:
        if clusters and index - clusters[-1][-1] <= 2:
            clusters[-1].append(index)
        else:
            clusters.append([index])
    for cluster in clusters:
        first, last = cluster[0], cluster[-1]
        slab = jax.lax.slice_in_dim(x, first, last + 1, axis=axis)
        zero = jnp.zeros_like(row_at(x, 0, axis))
        change = jnp.concatenate([sum(rows.get(i, []), zero) for i in range(first, last + 1)], axis=axis)
        x = jax.lax.dynamic_update_slice_in_dim(x, slab + change, first, axis)
    return x


def padded_rows(rows: dict[int, list[jax.Array]], n: int, axis: int):
    """The rows of `add_rows` as a sum of arrays of length `n` along `axis` (0 if none): one
    fusable expression instead of updates in place."""
    return sum((pad_along(row, index, n - 1 - index, axis) for index, values in rows.items() for row in values), 0)
