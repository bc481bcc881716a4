"""The interior test of `identify` (`heightrecon._interior`): the curl's white-noise gain against
the dense curl matrix written out here from the stencils' taps, the whitened residual unbiased
for white noise under every operator, and the band of frequencies that hold a height's power."""

import numpy as np
import pytest

from heightrecon import _interior
from heightrecon._discretization import SMOOTHING

LOCAL = ("one-sided", "centred", "sobel", "scharr", "prewitt")
SCALE = (2.0, 3.0)


def _taps(scheme: str) -> tuple[float, float, float]:
    return SMOOTHING.get(scheme, (0.0, 1.0, 0.0))


def _dense_local_curl(scheme: str, shape: tuple[int, int], scale) -> np.ndarray:
    """The matrix from ``(p, q)`` on a window with its margin (raveled, p first) to the curl on
    the window without it: ``σy Ay Sx p - σx Ax Sy q`` written pixel by pixel from the taps."""
    height, width = shape
    m = _interior.MARGIN
    sx, sy = scale
    b, a, c = _taps(scheme)
    rows = []
    for i in range(m, height - m):
        for j in range(m, width - m):
            row = np.zeros((2, height, width))
            # The raw difference at sample k: h[k+1] - h[k] (Eq 3) or h[k+1] - h[k-1] (Eq 5).
            back = 0 if scheme == "one-sided" else 1
            for offset, weight in ((-1, b), (0, a), (1, c)):
                row[0, i + 1, j + offset] += sy * weight
                row[0, i - back, j + offset] -= sy * weight
                row[1, i + offset, j + 1] -= sx * weight
                row[1, i + offset, j - back] += sx * weight
            rows.append(row.ravel())
    return np.array(rows)


def _dense_gain(curl_matrix: np.ndarray, window: tuple[int, int]) -> np.ndarray:
    """``Σ_j |(F C)[ω, j]|²`` on the rfft2 grid of the window: E|curl(ω)|² for unit white noise."""
    columns = curl_matrix.T.reshape(-1, *window)
    return np.sum(np.abs(np.fft.rfft2(columns)) ** 2, axis=0)


@pytest.mark.parametrize("scheme", LOCAL)
@pytest.mark.parametrize("shape", [(11, 9), (12, 14)])
def test_noise_gain_of_a_local_operator_is_the_dense_curl_matrix(scheme, shape):
    window = (shape[0] - 2 * _interior.MARGIN, shape[1] - 2 * _interior.MARGIN)
    dense = _dense_local_curl(scheme, shape, SCALE)
    p, q = np.random.default_rng(0).standard_normal((2, *shape))
    np.testing.assert_allclose(
        _interior.local_curl(p, q, scheme, SCALE).ravel(), dense @ np.concatenate([p.ravel(), q.ravel()]), atol=1e-12
    )
    np.testing.assert_allclose(
        _interior.noise_gain(scheme, shape, SCALE, shape), _dense_gain(dense, window), rtol=1e-10, atol=1e-10
    )


@pytest.mark.parametrize("full, rows", [((12, 10), slice(3, 9)), ((13, 16), slice(2, 11))])
def test_noise_gain_of_the_spectral_derivative_is_the_dense_curl_matrix(full, rows):
    """The Fourier derivative of the whole periodic map (numpy.fft, Nyquist set to 0), read in a
    window: the gain depends on the window's size, not on where it sits."""

    def derivative(n: int) -> np.ndarray:
        k = np.fft.fftfreq(n)
        symbol = np.where(np.abs(k) == 0.5, 0.0, 2j * np.pi * k)
        return np.real(np.fft.ifft(symbol[:, None] * np.fft.fft(np.eye(n), axis=0), axis=0))

    height, width = full
    cols = slice(1, width - 2)
    dy, dx = derivative(height), derivative(width)
    sx, sy = SCALE
    # curl = σy Dy p - σx Dx q over the whole map, then the window's rows × cols.
    along_y = sy * np.kron(dy, np.eye(width))
    along_x = -sx * np.kron(np.eye(height), dx)
    picked = (np.arange(height)[rows, None] * width + np.arange(width)[None, cols]).ravel()
    dense = np.concatenate([along_y, along_x], axis=1)[picked]
    window = (rows.stop - rows.start, cols.stop - cols.start)
    with_margin = (window[0] + 2 * _interior.MARGIN, window[1] + 2 * _interior.MARGIN)
    np.testing.assert_allclose(
        _interior.noise_gain("spectral", with_margin, SCALE, full), _dense_gain(dense, window), rtol=1e-10, atol=1e-10
    )


@pytest.mark.parametrize("scheme", LOCAL)
def test_white_noise_reads_its_variance_under_every_operator(scheme):
    """Unbiased: slopes of pure noise (variance 0.25) read 0.25 under each operator, so that none is
    favoured by its symbol (the periodic whitening read 2.4 times the variance under Sobel)."""
    rng = np.random.default_rng(1)
    values = []
    for _ in range(8):
        p, q = 0.5 * rng.standard_normal((2, 52, 44))
        values.append(_interior.whitened_residual(_interior.local_curl(p, q, scheme, SCALE), scheme, SCALE))
    assert np.mean(values) == pytest.approx(0.25, rel=0.05)


def test_signal_band_holds_the_frequencies_of_the_height():
    """A plane wave of slopes above the noise level is read at its frequency and the taper's main
    lobe; the noise-only frequencies are not."""
    shape = (68, 60)
    y, x = np.mgrid[: shape[0], : shape[1]]
    wave = 0.3 * np.cos(2 * np.pi * (5 * x / 56 + 3 * y / 64))  # frequency (3, 5) of the window
    band = _interior.signal_band(wave, 0.5 * wave, noise_variance=1e-6)
    assert band is not None
    assert band[3, 5]
    assert not band[20, 20] and not band[32, 0]
    assert band.sum() < 0.05 * band.size
    assert _interior.signal_band(np.zeros(shape), np.zeros(shape), noise_variance=1e-6) is None
