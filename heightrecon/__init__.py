"""heightrecon: reconstruct a height field from its normal map.

The normal map and its inverse share one `Discretization` (D. Eberly, "Reconstructing a Height
Field from a Normal Map", Sections 2–3): the forward model makes maps, `reconstruct` inverts them.
"""

from importlib.metadata import PackageNotFoundError, version

from . import conventions, io, surfaces

from ._discretization import Discretization, seed_example
from ._encoding import compress, decode, decompress, encode, quantization_step
from ._forward import height_gradient, intensity, normals_from_height, normals_from_slopes
from ._metrics import error_modulo_null_space, rmse_modulo_null_space
from ._operators import (
    NullSpace,
    divergence,
    gradient_matrix,
    gradient_operator,
    null_space,
)
from ._reconstruct import METHODS, choose_method, reconstruct, slopes_from_normals
from ._regularization import default_weight
from ._solvers import CG, DCT, FFT, NotConvergedError, Telescoping
from ._solution import AbstractMethod, Problem, Reconstruction

try:
    __version__ = version("heightrecon")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0.0.0"

__all__ = [
    "AbstractMethod",
    "CG",
    "DCT",
    "FFT",
    "METHODS",
    "NotConvergedError",
    "Discretization",
    "NullSpace",
    "Problem",
    "Reconstruction",
    "Telescoping",
    "choose_method",
    "conventions",
    "compress",
    "decode",
    "decompress",
    "default_weight",
    "divergence",
    "encode",
    "error_modulo_null_space",
    "gradient_matrix",
    "gradient_operator",
    "height_gradient",
    "intensity",
    "io",
    "normals_from_height",
    "normals_from_slopes",
    "null_space",
    "quantization_step",
    "reconstruct",
    "rmse_modulo_null_space",
    "seed_example",
    "slopes_from_normals",
    "surfaces",
]
