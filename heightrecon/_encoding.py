"""Range compression (Eq 2) and storage in ``b``-bit colour, with the decoders that match.

Two quantization rules are in use, and the rule is part of how a map was made:

- ``"truncate"``: ``c = floor((2^b - 1)/2 · (n + 1))``, the seed's listing (Section 2.5). Value ``c``
  stands for the interval ``[2c/(2^b-1) - 1, 2(c+1)/(2^b-1) - 1)``; decoding takes its centre
  (the top code, reached only by ``n = 1``, decodes to 1). Decoding with Eq 2's ``2C - 1`` instead
  biases every slope by half a step.
- ``"round"``: ``c = round((2^b - 1) · (n + 1)/2)`` (glTF, Blender, Unity); decoded as
  ``2c/(2^b - 1) - 1``.

Both decoders are within half a quantization step ``1/(2^b - 1)`` of the encoded value. The default
is the seed's ``"truncate"``.
"""

from __future__ import annotations

import functools
from typing import get_args

import jax
import jax.numpy as jnp
import numpy as np

from ._arrays import Codes, Colour, ColourLike, FloatNormalsLike, Normals, NormalsLike
from ._discretization import Rounding
from ._validate import as_array, as_float_array, check_codes, check_finite

_ROUNDINGS = get_args(Rounding)
_STORAGE = {8: jnp.uint8, 16: jnp.uint16}


def storage_bits(dtype, bits: int | None = None) -> int | None:
    """The bit depth of colour codes stored as `dtype`: the caller's `bits` where given (checked,
    `check_bits`), else 8 for `uint8` and 16 for `uint16`, else `None` (as `decode` reads them)."""
    if bits is not None:
        return check_bits(bits)
    return {np.dtype(np.uint8): 8, np.dtype(np.uint16): 16}.get(np.dtype(dtype))


def _check_rounding(rounding: str) -> None:
    if rounding not in _ROUNDINGS:
        raise ValueError(
            f"Unknown rounding {rounding!r}. Use rounding='truncate' (the seed's listing) or "
            "rounding='round' (glTF, Blender, Unity)."
        )


def check_bits(bits) -> int:
    """`bits` if it is a storage bit depth (the integer 8 or 16), else a `ValueError`."""
    if isinstance(bits, (bool, np.bool_)) or not isinstance(bits, (int, np.integer)) or int(bits) not in _STORAGE:
        raise ValueError(f"bits must be 8 or 16; got {bits!r}.")
    return int(bits)


def compress(normals: FloatNormalsLike) -> Colour:
    """Range compression ``C = (N + 1) / 2`` into ``[0, 1]`` (Eq 2)."""
    return (as_float_array(normals, "normals") + 1) / 2


def decompress(colour: ColourLike) -> Normals:
    """The inverse of Eq 2 for colour already in ``[0, 1]``: ``N = 2C - 1``."""
    return 2 * as_float_array(colour, "colour") - 1


def encode(normals: FloatNormalsLike, *, bits: int = 8, rounding: Rounding = "truncate") -> Codes:
    """Store unit normals in ``[-1, 1]`` as unsigned `bits`-bit colour (Eq 2 plus quantization).

    Returns `uint8` for ``bits=8`` and `uint16` for ``bits=16``. ``rounding="truncate"`` computes
    ``(2^b - 1)/2 · (n + 1)`` and truncates, exactly as the seed's listing does in 8 bits.
    """
    _check_rounding(rounding)
    check_bits(bits)
    n = as_float_array(normals, "normals")
    check_finite(n, "normals")
    return _encoded(n, bits, rounding)


@functools.partial(jax.jit, static_argnums=(1, 2))
def _encoded(n: jax.Array, bits: int, rounding: str) -> jax.Array:
    # One compiled function per shape: eagerly, each operation would be compiled on its own.
    top = 2**bits - 1
    if rounding == "truncate":
        code = jnp.floor(jnp.asarray(top / 2, n.dtype) * (n + 1))
    else:
        code = jnp.round(jnp.asarray(top, n.dtype) * ((n + 1) / 2))
    return jnp.clip(code, 0, top).astype(_STORAGE[bits])


def encode_codes(n: jax.Array, bits: int, rounding: str) -> jax.Array:
    """`encode` for finite normals: traceable, no value checks; computed in the normals' dtype."""
    return _encoded(n, bits, rounding)


def decode(
    codes: NormalsLike, *, bits: int | None = None, rounding: Rounding = "truncate", renormalize: bool = False
) -> Normals:
    """Colour codes back to normals in ``[-1, 1]``, matching the encoder's `rounding` rule.

    `codes` are integers; the bit depth comes from the dtype (`uint8` → 8, `uint16` → 16) or from
    `bits`. Floating-point colour in ``[0, 1]`` is decoded with Eq 2 (``2C - 1``) and `rounding` is
    ignored. With `renormalize` each vector is scaled to unit length.
    """
    codes = as_array(codes, "codes")
    kind = np.dtype(codes.dtype).kind
    if kind in "iu":
        depth = storage_bits(codes.dtype, bits)
        n = _decoded(jnp.asarray(codes), check_codes(codes, depth, rounding), rounding)
    else:
        n = decompress(codes)
        check_finite(n, "colour")
    if renormalize:
        length = jnp.linalg.norm(n, axis=-1, keepdims=True)
        n = n / jnp.where(length > 0, length, 1)
    return n


def decode_codes(codes: jax.Array, bits: int, rounding: str) -> jax.Array:
    """`decode` for integer codes already checked: traceable, no value checks."""
    top = 2**bits - 1
    c = codes.astype(jnp.result_type(float))
    if rounding == "truncate":
        return jnp.minimum((c + 0.5) / (top / 2) - 1, 1.0)
    return c / top * 2 - 1


_decoded = jax.jit(decode_codes, static_argnums=(1, 2))


def quantization_step(bits: int | None) -> float:
    """The width ``2/(2^b - 1)`` of one code in normal units; 0 for unquantized (float) maps."""
    return 0.0 if bits is None else 2.0 / (2**bits - 1)


def check_decoded(normals: FloatNormalsLike, bits: int, rounding: str, read: np.ndarray | None = None) -> None:
    """`ValueError` unless `normals` are codes decoded by `rounding` at `bits` (`decode`): each one
    re-encodes by that rule to a code that decodes back to it, at the pixels `read`. Normals decoded
    by the other rule sit half a code off their cells' centres, and a method that reads the cells
    (`Consistent`) would put every slope half a code off."""
    n = jnp.asarray(normals)
    step = quantization_step(bits)

    def misfit(rule: str) -> np.ndarray:
        back = decode_codes(encode_codes(n, bits, rule), bits, rule).astype(n.dtype)
        off = np.any(np.asarray(jnp.abs(back - n)) > 1e-3 * step, axis=-1)
        return off if read is None else off[..., read]

    off = misfit(rounding)
    if not off.any():
        return
    other = "round" if rounding == "truncate" else "truncate"
    hint = (
        f"they are the {other} rule's codes: pass rounding={other!r}"
        if not misfit(other).any()
        else "pass the integer codes themselves, or normals from heightrecon.decode(codes, bits=, rounding=) "
        "(not renormalized)"
    )
    raise ValueError(
        f"the normals are not {bits}-bit codes decoded by the {rounding} rule: {int(off.sum())} of {off.size} "
        f"pixels do not decode back to themselves; {hint}."
    )
