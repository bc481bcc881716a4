"""Reconstruction methods: exact telescoping and least squares by FFT, DCT and CG."""

from .cg import CG, NumericalPrecisionWarning
from .dct import DCT
from .fft import FFT
from .telescoping import Telescoping

__all__ = ["CG", "DCT", "FFT", "NumericalPrecisionWarning", "Telescoping"]
