"""Reconstruction methods: exact telescoping, least squares by FFT, DCT, DST and CG, and least
squares constrained to the codes' quantization cells."""

from .cg import CG, NumericalPrecisionWarning
from .consistent import Consistent
from .dct import DCT
from .dst import DST
from .fft import FFT
from .telescoping import Telescoping

__all__ = ["CG", "DCT", "DST", "FFT", "Consistent", "NumericalPrecisionWarning", "Telescoping"]
