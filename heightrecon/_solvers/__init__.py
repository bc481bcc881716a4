"""Reconstruction methods: exact telescoping, least squares by FFT, DCT, DST and CG, and least
squares constrained to the codes' quantization cells, and least squares reweighted to keep depth
jumps."""

from .cg import CG, NumericalPrecisionWarning
from .consistent import Consistent
from .dct import DCT
from .dst import DST
from .fft import FFT
from .reweighted import Bilateral, Reweighted, Robust
from .telescoping import Telescoping

__all__ = [
    "CG",
    "DCT",
    "DST",
    "FFT",
    "Bilateral",
    "Consistent",
    "NumericalPrecisionWarning",
    "Reweighted",
    "Robust",
    "Telescoping",
]
