"""Input checks that fail early, with messages that name the problem and the fix.

Value checks (finiteness, signs) need concrete arrays; under `jax.jit` they are skipped and only
shapes are checked, so check inputs once outside the compiled function.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def is_concrete(x) -> bool:
    return not isinstance(x, jax.core.Tracer)


def as_float_array(x, name: str) -> jax.Array:
    """`x` as a JAX array of floating dtype; integers become the default float dtype."""
    if not hasattr(x, "dtype"):
        try:
            x = np.asarray(x)
        except (TypeError, ValueError) as error:
            raise ValueError(f"{name} must be an array of numbers; got {type(x).__name__}.") from error
    dtype = np.dtype(x.dtype)
    if dtype.kind in "iub":
        return jnp.asarray(x, dtype=jnp.result_type(float))
    if dtype.kind != "f":
        raise ValueError(f"{name} must be real-valued; got dtype {dtype}.")
    return jnp.asarray(x)


def check_finite(x: jax.Array, name: str) -> None:
    if is_concrete(x):
        bad = int(np.size(x) - np.count_nonzero(np.isfinite(np.asarray(x))))
        if bad:
            raise ValueError(
                f"{name} contains {bad} non-finite value(s) (NaN or inf). Replace them first, e.g. "
                f"with numpy.nan_to_num, or exclude those pixels with a mask."
            )


def check_normals(normals: jax.Array, name: str = "normals") -> None:
    """Shape ``(..., H, W, 3)``, finite, and ``z > 0`` everywhere."""
    if normals.ndim < 3 or normals.shape[-1] != 3:
        raise ValueError(
            f"{name} must have shape (H, W, 3); got shape {tuple(normals.shape)}. Decode an image "
            "with heightrecon.decode first; for two-channel maps rebuild z (heightrecon.io reads them)."
        )
    check_finite(normals, name)
    if is_concrete(normals):
        bad = int(np.count_nonzero(np.asarray(normals[..., 2]) <= 0))
        if bad:
            raise ValueError(
                f"{name} has {bad} pixel(s) with z <= 0, which no height field produces (Eq 1). "
                "Check the channel order and signs of the map, or exclude those pixels with a mask."
            )
