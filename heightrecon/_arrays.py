"""The array shapes of the public API, written once (jaxtyping).

``*batch`` is any number of leading map dimensions (``jax.vmap`` or a stack of maps), ``H`` and
``W`` the rows and columns of the image, and the last axis of normals holds ``(x, y, z)``
(Eq 1). Inputs are array-likes (NumPy, JAX, nested lists); outputs are JAX arrays, float32 by
default and float64 when ``jax_enable_x64`` is on.
"""

from __future__ import annotations

from jaxtyping import Array, ArrayLike, Bool, Float, Integer, Shaped

#: Unit normals ``(..., H, W, 3)``, or their integer colour codes (Eq 2 and Section 2.5).
NormalsLike = Shaped[ArrayLike, "*batch H W 3"]
#: Unit normals as `normals_from_height` returns them.
Normals = Float[Array, "*batch H W 3"]
#: Integer colour codes as `encode` returns them.
Codes = Integer[Array, "*batch H W 3"]
#: A height field (or a batch of them).
HeightLike = Float[ArrayLike, "*batch H W"]
Height = Float[Array, "*batch H W"]
#: One slope component, ``σ ∂h`` along x or y (Eq 3–6).
Slope = Float[Array, "*batch H W"]
#: A boolean mask of the pixels that count.
MaskLike = Bool[ArrayLike, "H W"]
#: Per-pixel weights of the slope equations.
WeightsLike = Float[ArrayLike, "*batch H W"]
#: Heights at the root pixels of the null space, one per free constant (Section 3).
ConstantsLike = Float[ArrayLike, "*batch K"]
Constants = Float[Array, "*batch K"]
#: A scalar result (a residual, an error) per map.
Scalar = Float[Array, "*batch"]
#: Unit normals as floats (not codes), ``(..., H, W, 3)``.
FloatNormalsLike = Float[ArrayLike, "*batch H W 3"]
#: Colour in ``[0, 1]`` (Eq 2).
ColourLike = Float[ArrayLike, "*batch H W 3"]
Colour = Float[Array, "*batch H W 3"]
#: An image of any channel count, as `intensity` reads it.
ImageLike = Shaped[ArrayLike, "H W C"]
#: A grey level per pixel.
Grey = Float[Array, "H W"]
#: The consistency residual of each row or column (Section 3).
RowResiduals = Float[Array, "*batch H"]
ColumnResiduals = Float[Array, "*batch W"]
#: A flag or a count per map.
Flag = Bool[Array, "*batch"]
Count = Integer[Array, "*batch"]
