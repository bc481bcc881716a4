"""The interior test of `identify`: the curl of a window's slopes under a candidate operator,
whitened by what storage noise alone would leave in it.

The discrete curl ``σy Ay Sx p - σx Ax Sy q`` (each axis's difference ``A`` and smoothing ``S``;
identity for the seed's schemes, Eq 3 and Eq 5) vanishes in the interior for every height field
under the operator that made the slopes, whatever the boundary rule. What is left is storage
noise carried through the curl; under another operator, the smooth misfit of the two operators
comes on top. The test's statistic is the mean over frequencies of ``|curl(ω)|² / G(ω)``, ``G`` the
curl's exact response to white noise of unit variance in ``p`` and ``q`` on this window: storage
noise alone gives the slopes' noise variance under *every* candidate, so that no operator is
favoured for its symbol.

Two details decide it on smooth 8-bit maps, where the operators differ by less than a code:

- ``G`` is computed on the window itself (separably, from the 1-D operators as the test applies
  them), not taken from the periodic symbol ``|Dx|² + |Dy|²``: the window is not periodic, its
  edges leak into every frequency, and where a symbol nearly vanishes (Sobel's at the Nyquist
  lines) the periodic whitening multiplied that leak: white noise read 2.4 times its variance
  under Sobel on a 64² window, 1.04–1.15 times under the others (1.00 for all with ``G``).
- Only the frequencies where the slopes hold `SIGNAL_TO_NOISE` times the power of storage noise
  are read (`signal_band`, a tapered periodogram of the window). The quantization error of a
  smooth map is not white: where it is all there is, each operator's whitening weighs its colour
  differently (Sobel's least at high frequencies, which favoured it on smooth maps), and a
  wrong operator's misfit is only where the height has power.
"""

from __future__ import annotations

import functools
from typing import Literal

import numpy as np

from ._discretization import MIN_SAMPLES, SMOOTHING
from ._stencil import spectral_derivative

Family = Literal["one-sided", "centred"]

#: Pixels the interior test leaves at each edge (the widest stencil reads two samples out).
MARGIN = 2
#: The interior test reads the frequencies where the slopes' power is above this many times what
#: storage noise alone would put there.
SIGNAL_TO_NOISE = 16.0


def family(scheme: str) -> Family:
    """The raw difference of `scheme`: one-sided (Eq 3) or centred (Eq 5, every other scheme)."""
    return "one-sided" if scheme == "one-sided" else "centred"


def window(n: int, most: int) -> np.ndarray:
    """The samples the interior test reads along an axis of `n`: a central run of at most
    `most`, with `MARGIN` samples either side for the stencils."""
    size = max(0, min(n - 2 * MARGIN, most))
    start = (n - size) // 2 - MARGIN
    return np.arange(start, start + size + 2 * MARGIN) if size else np.arange(0)


def difference(v: np.ndarray, axis: int, scheme: str) -> np.ndarray:
    """The interior raw differences of `scheme` along `axis`, at samples ``1..n-2``."""
    n = v.shape[axis]
    later = np.take(v, np.arange(2, n), axis=axis)
    earlier = np.take(v, np.arange(1, n - 1) if family(scheme) == "one-sided" else np.arange(0, n - 2), axis=axis)
    return later - earlier


def smoothing(v: np.ndarray, axis: int, scheme: str) -> np.ndarray:
    """The interior smoothing of `scheme` along `axis` (the samples themselves for the seed's),
    at samples ``1..n-2``."""
    n = v.shape[axis]
    middle = np.take(v, np.arange(1, n - 1), axis=axis)
    if scheme not in SMOOTHING:
        return middle
    b, a, _ = SMOOTHING[scheme]
    return a * middle + b * (np.take(v, np.arange(0, n - 2), axis=axis) + np.take(v, np.arange(2, n), axis=axis))


def trim(values: np.ndarray) -> np.ndarray:
    """The window itself, from values at samples ``1..n-2`` of the window with its margin."""
    edge = MARGIN - 1
    return values[edge : values.shape[0] - edge, edge : values.shape[1] - edge]


def local_curl(p: np.ndarray, q: np.ndarray, scheme: str, scale) -> np.ndarray:
    """``σy Ay Sx p - σx Ax Sy q`` over the window, from the slopes of the window with its margin
    (y frame, axis 0 is y)."""
    sx, sy = scale
    along_y = sy * smoothing(difference(p, 0, scheme), 1, scheme)
    along_x = sx * smoothing(difference(q, 1, scheme), 0, scheme)
    return trim(along_y - along_x)


@functools.lru_cache(maxsize=64)
def axis_gains(scheme: str, length: int, full: int, half: bool) -> tuple[np.ndarray, np.ndarray]:
    """The white-noise gains ``Σ_l |Σ_j M[j, l] e^{-iωj}|²`` of the difference and of the smoothing
    along one axis, on the FFT grid (rfft grid if `half`) of the window's `length - 2 MARGIN`
    samples: ``M`` the 1-D operator from the slopes to the curl's window (its margin included;
    for the spectral derivative, from all `full` samples of the periodic axis, whose rows are the
    window's)."""
    size = length - 2 * MARGIN
    transform = np.fft.rfft if half else np.fft.fft
    if scheme == "spectral":
        frequency = np.fft.rfftfreq(size) if half else np.fft.fftfreq(size)
        waves = np.zeros((full, frequency.size), complex)
        waves[:size] = np.exp(-2j * np.pi * np.outer(np.arange(size), frequency))
        # The derivative is circulant and antisymmetric: |Dᵀ w| = |D w| wherever the window sits.
        derived = np.fft.ifft(spectral_derivative(full)[:, None] * np.fft.fft(waves, axis=0), axis=0)
        gains = np.sum(np.abs(derived) ** 2, axis=0), np.full(frequency.size, float(size))
    else:
        identity = np.eye(length)
        rows = slice(MARGIN - 1, length - MARGIN - 1)  # as `trim` keeps them, of samples 1..length-2
        d = difference(identity, 0, scheme)[rows]
        s = smoothing(identity, 0, scheme)[rows]
        gains = np.sum(np.abs(transform(d, axis=0)) ** 2, axis=1), np.sum(np.abs(transform(s, axis=0)) ** 2, axis=1)
    for gain in gains:
        gain.setflags(write=False)
    return gains


def noise_gain(scheme: str, window_shape: tuple[int, int], scale, full_shape: tuple[int, int]) -> np.ndarray:
    """``E |curl(ω)|²`` on the rfft2 grid of the window for white noise of unit variance in ``p``
    and ``q``: separable, ``σy² Gy(A) Gx(S) + σx² Gy(S) Gx(A)``. `window_shape` includes the margin;
    `full_shape` is the map's (read only by the spectral derivative, which reads it whole)."""
    sx, sy = scale
    full_y, full_x = full_shape if scheme == "spectral" else (0, 0)  # a local operator reads the window only
    dy, sy_gain = axis_gains(scheme, window_shape[0], full_y, False)
    dx, sx_gain = axis_gains(scheme, window_shape[1], full_x, True)
    return sy**2 * dy[:, None] * sx_gain[None, :] + sx**2 * sy_gain[:, None] * dx[None, :]


def signal_band(p: np.ndarray, q: np.ndarray, noise_variance: float) -> np.ndarray | None:
    """The frequencies (rfft2 grid of the window without its margin) where the slopes hold more
    than `SIGNAL_TO_NOISE` times what storage noise of `noise_variance` per component would: a
    Hann-tapered periodogram of the window's ``p`` and ``q``. None where no frequency does."""
    inner = (slice(MARGIN, p.shape[0] - MARGIN), slice(MARGIN, p.shape[1] - MARGIN))
    p, q = p[inner], q[inner]
    taper = np.outer(np.hanning(p.shape[0]), np.hanning(p.shape[1]))
    power = np.abs(np.fft.rfft2(taper * p)) ** 2 + np.abs(np.fft.rfft2(taper * q)) ** 2
    noise = 2 * noise_variance * float(np.sum(taper**2))
    band = power > SIGNAL_TO_NOISE * noise
    return band if band.any() else None


def whitened_residual(
    curl: np.ndarray, scheme: str, scale, full_shape: tuple[int, int] | None = None, band: np.ndarray | None = None
) -> float:
    """The mean of ``|curl(ω)|² / G(ω)`` over the frequencies of `band` (`signal_band`; all of them
    if None), `curl` the window's (without its margin): the slopes' noise variance where only
    storage noise is left, more under an operator that did not make them. NaN for a window too
    small for `scheme`."""
    if curl.size == 0 or min(curl.shape) < MIN_SAMPLES[scheme]:
        return float("nan")
    window_shape = (curl.shape[0] + 2 * MARGIN, curl.shape[1] + 2 * MARGIN)
    gain = noise_gain(scheme, window_shape, scale, window_shape if full_shape is None else full_shape)
    spectrum = np.abs(np.fft.rfft2(curl)) ** 2
    # rfft2 holds half the x spectrum: columns other than 0 (and an even width's Nyquist) count twice.
    weight = np.full(gain.shape, 2.0)
    weight[:, 0] = 1.0
    if curl.shape[1] % 2 == 0:
        weight[:, -1] = 1.0
    read = gain > 1e-6 * gain.max()
    if band is not None:
        read &= band
    return float(np.sum(weight[read] * spectrum[read] / gain[read]) / np.sum(weight[read]))
