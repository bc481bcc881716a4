"""Reconstruction methods: exact telescoping and least squares by FFT, DCT, DST and CG."""

from .cg import CG, NumericalPrecisionWarning
from .dct import DCT
from .dst import DST
from .fft import FFT
from .telescoping import Telescoping

__all__ = ["CG", "DCT", "DST", "FFT", "NumericalPrecisionWarning", "Telescoping"]
