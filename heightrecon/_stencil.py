"""One-dimensional difference tables: every boundary rule of Section 2.4 written once.

Each rule, on ``n`` samples, is a table with one row per output sample ``e``::

    d[e] = coef[e] * (h[plus[e]] - h[minus[e]])        if valid[e]

The ghost samples of Eq 7–11 are substituted into the raw difference, so each row is a multiple of
``e_plus - e_minus``: the difference operator is the weighted incidence matrix of a graph on the
samples. Everything else derives from the table: the matrix-free application, the dense matrix,
the null space (the graph's connected components) and the telescoping order (a spanning forest).
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from ._discretization import MIN_SAMPLES, fits_axis


@dataclasses.dataclass(frozen=True, eq=False)
class Stencil1D:
    """The table ``d[e] = coef[e] (h[plus[e]] - h[minus[e]])`` of one rule on `n` samples."""

    n: int
    plus: np.ndarray
    minus: np.ndarray
    coef: np.ndarray
    valid: np.ndarray  # False where the rule defines no equation (free boundary)
    fill: np.ndarray  # the row whose value the forward model copies where valid is False

    def matrix(self) -> np.ndarray:
        """The dense ``n × n`` difference matrix (rows where `valid` is False are zero)."""
        m = np.zeros((self.n, self.n))
        rows, cols, values = self.entries()
        np.add.at(m, (rows, cols), values)
        return m

    def entries(self, *, filled: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The matrix's entries ``(row, column, value)``, a row's repeated; with `filled`, the rows
        where `valid` is False are their `fill` row's, as the forward model copies them."""
        source = np.where(self.valid, np.arange(self.n), self.fill) if filled else np.arange(self.n)
        rows = np.flatnonzero(self.valid[source])
        source = source[rows]
        return (
            np.concatenate([rows, rows]),
            np.concatenate([self.plus[source], self.minus[source]]),
            np.concatenate([self.coef[source], -self.coef[source]]).astype(float),
        )

    def interior(self) -> tuple[int, int, int, int]:
        """The longest run ``lo <= e < hi`` of rows ``h[e + plus] - h[e + minus]`` with unit
        coefficient and fixed offsets, as ``(lo, hi, plus, minus)``; rows outside it are boundary
        rows."""
        e = np.arange(self.n)
        plus = self.plus - e
        minus = self.minus - e
        mid = self.n // 2
        pattern = (plus[mid], minus[mid])
        regular = (plus == pattern[0]) & (minus == pattern[1]) & (self.coef == 1) & self.valid
        if not regular[mid]:  # one sample under a free boundary: no rows at all
            return 0, 0, 0, 0
        lo = hi = mid
        while lo > 0 and regular[lo - 1]:
            lo -= 1
        while hi < self.n and regular[hi]:
            hi += 1
        return lo, hi, int(pattern[0]), int(pattern[1])

    @functools.cached_property
    def reflected(self) -> Stencil1D:
        """The same rule on the samples in reverse order (row ``e`` becomes row ``n - 1 - e``):
        the y table in the image frame when y grows upwards."""
        last = self.n - 1
        order = slice(None, None, -1)
        arrays = [
            last - self.plus[order],
            last - self.minus[order],
            self.coef[order],
            self.valid[order],
            last - self.fill[order],
        ]
        for array in arrays:
            array.setflags(write=False)
        return Stencil1D(self.n, *arrays)


@functools.lru_cache(maxsize=256)
def stencil_1d(scheme: str, boundary: str, n: int) -> Stencil1D:
    """The difference table of `scheme` and `boundary` on `n` samples (Eq 3, 5, 7–11)."""
    if not fits_axis(scheme, boundary, n):
        raise ValueError(
            f"{scheme} differences with boundary={boundary!r} need at least {MIN_SAMPLES[scheme]} samples; got {n}."
        )
    # Index tables as int32, the index type of JAX's default precision: JAX keeps the array it
    # makes of a NumPy constant, in the precision mode of its first use, for as long as the
    # (cached) constant lives, so int64 tables read after a float64 call would carry int64 indices
    # into a later float32 program (which a closure-converted loop fails to lower).
    e = np.arange(n, dtype=np.int32)
    coef = np.ones(n)
    valid = np.ones(n, dtype=bool)
    fill = e.copy()
    if n == 1:  # no neighbour: wrap-around differences vanish (Eq 8, 11), free ones do not exist
        plus, minus = e.copy(), e.copy()
        valid[0] = boundary == "wrap"
    elif scheme == "one-sided":  # d[e] = h[e+1] - h[e], Eq 3
        plus, minus = e + 1, e.copy()
        if boundary == "wrap":  # Eq 8: h[n] = h[0]
            plus[-1] = 0
        else:  # Eq 7: h[n] = 2 h[n-1] - h[n-2], so d[n-1] = h[n-1] - h[n-2]
            plus[-1], minus[-1] = n - 1, n - 2
            if boundary == "free":
                valid[-1] = False
                fill[-1] = n - 2
    else:  # d[e] = h[e+1] - h[e-1], Eq 5
        plus, minus = e + 1, e - 1
        if boundary == "wrap":  # Eq 11
            plus[-1], minus[0] = 0, n - 1
        elif boundary == "extrapolate":  # Eq 10: h[-1] = 2 h[0] - h[1], h[n] = 2 h[n-1] - h[n-2]
            plus[0], minus[0], coef[0] = 1, 0, 2.0
            plus[-1], minus[-1], coef[-1] = n - 1, n - 2, 2.0
        else:  # Eq 9: h[-1] = h[0] + h[1] - h[2], h[n] = h[n-1] + h[n-2] - h[n-3]
            plus[0], minus[0] = 2, 0
            plus[-1], minus[-1] = n - 1, n - 3
            if boundary == "free":
                valid[0] = valid[-1] = False
                fill[0], fill[-1] = 1, n - 2
    for array in (plus, minus, coef, valid, fill):
        array.setflags(write=False)
    return Stencil1D(n, plus, minus, coef, valid, fill)


@functools.lru_cache(maxsize=256)
def components_1d(scheme: str, boundary: str, n: int) -> np.ndarray:
    """Label of the connected component of each sample in the difference graph.

    Labels are ``0, 1, ...`` in order of each component's smallest sample. Their indicator vectors
    span the null space of the 1-D difference matrix.
    """
    st = stencil_1d(scheme, boundary, n)
    parent = np.arange(n)

    def find(k):
        while parent[k] != k:
            parent[k] = parent[parent[k]]
            k = parent[k]
        return k

    for e in np.nonzero(st.valid)[0]:
        a, b = find(st.plus[e]), find(st.minus[e])
        if a != b:
            parent[max(a, b)] = min(a, b)
    roots = np.array([find(k) for k in range(n)])
    _, labels = np.unique(roots, return_inverse=True)
    labels.setflags(write=False)
    return labels


@dataclasses.dataclass(frozen=True, eq=False)
class Forest1D:
    """A spanning forest of the 1-D difference graph, in the order the seed telescopes.

    ``h[k] = h[parent[k]] + sign[k] * d[edge[k]] / coef[edge[k]]`` for every non-root ``k``.
    `roots` are the smallest sample of each component; `cycles` are the valid rows not in the
    forest, whose equations become the consistency conditions (Eq 13, 16, 18, 20, 22, 24).
    """

    roots: np.ndarray
    parent: np.ndarray
    edge: np.ndarray
    sign: np.ndarray
    cycles: np.ndarray


@functools.lru_cache(maxsize=256)
def forest_1d(scheme: str, boundary: str, n: int) -> Forest1D:
    """Sweep the rows in order, stepping forward (``plus`` from ``minus``) while possible.

    This reproduces the seed's sums: Eq 12 for one-sided differences, Eq 17 and 19 for the two
    parity cycles of centred ones; on an odd centred wrap-around the second sweep carries the even
    cycle on into the odd samples, merging them.
    """
    st = stencil_1d(scheme, boundary, n)
    labels = components_1d(scheme, boundary, n)
    roots = np.array([np.nonzero(labels == c)[0][0] for c in range(labels.max() + 1)])
    known = np.zeros(n, dtype=bool)
    known[roots] = True
    parent = np.arange(n)
    edge = np.full(n, -1)
    sign = np.zeros(n)
    used = np.zeros(n, dtype=bool)
    for backward in (False, True):
        progress = True
        while progress and not known.all():
            progress = False
            for e in np.nonzero(st.valid & ~used)[0]:
                a, b = st.plus[e], st.minus[e]
                if known[b] and not known[a]:
                    child, par, s = a, b, 1.0
                elif backward and known[a] and not known[b]:
                    child, par, s = b, a, -1.0
                else:
                    continue
                known[child], parent[child], edge[child], sign[child] = True, par, e, s
                used[e] = progress = True
    assert known.all()
    cycles = np.nonzero(st.valid & ~used)[0]
    for array in (roots, parent, edge, sign, cycles):
        array.setflags(write=False)
    return Forest1D(roots, parent, edge, sign, cycles)


@dataclasses.dataclass(frozen=True, eq=False)
class Smoothing1D:
    """The smoothing ``s[e] = b h[e-1] + a h[e] + b h[e+1]`` of a smoothed operator on `n`
    samples (`SMOOTHING`), the ghosts ``h[-1]`` and ``h[n]`` given by the boundary rule as
    combinations of samples: ``h[-1] = Σ low[k] h[k]``, ``h[n] = Σ high[k] h[k]`` (Eq 8–11's
    ghosts: wrap-around, linear extrapolation, duplication). Rows that read a ghost the rule does
    not define (free boundary) are not `valid`; the forward model copies their `fill` row."""

    n: int
    taps: tuple[float, float, float]
    low: tuple[tuple[int, float], ...]
    high: tuple[tuple[int, float], ...]
    valid: np.ndarray
    fill: np.ndarray

    def matrix(self) -> np.ndarray:
        """The dense ``n × n`` smoothing matrix (rows where `valid` is False are zero)."""
        m = np.zeros((self.n, self.n))
        rows, cols, values = self.entries()
        np.add.at(m, (rows, cols), values)
        m[~self.valid] = 0.0
        return m

    def entries(self, *, filled: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The matrix's entries ``(row, column, value)``, a row's repeated, the ghosts written out
        as their samples; with `filled`, the rows where `valid` is False are their `fill` row's."""
        b, a, _ = self.taps
        own: list[list[tuple[int, float]]] = []
        for e in range(self.n):
            row = []
            for offset, tap in ((-1, b), (0, a), (1, b)):
                k = e + offset
                if 0 <= k < self.n:
                    row.append((k, tap))
                else:
                    row += [(sample, tap * coefficient) for sample, coefficient in (self.low if k < 0 else self.high)]
            own.append(row)
        source = np.where(self.valid, np.arange(self.n), self.fill) if filled else np.arange(self.n)
        pairs = [(e, k, value) for e in range(self.n) for k, value in own[int(source[e])]]
        rows, cols, values = zip(*pairs, strict=True)
        return np.asarray(rows), np.asarray(cols), np.asarray(values, float)

    def reads(self) -> np.ndarray:
        """The samples each row reads with a nonzero coefficient, ``(n, 3)``, a row's own sample
        repeating where it reads fewer (the ghost rules of the end rows may cancel a tap:
        linear extrapolation leaves ``(a + 2b) h[0]`` alone)."""
        b, a, _ = self.taps
        e = np.arange(self.n)
        reads = np.stack([e - 1, e, e + 1], axis=1)
        for row in {0, self.n - 1}:
            coefficients: dict[int, float] = {}
            for offset, tap in ((-1, b), (0, a), (1, b)):
                k = row + offset
                ghost = ((k, 1.0),) if 0 <= k < self.n else (self.low if k < 0 else self.high)
                for sample, coefficient in ghost:
                    coefficients[sample] = coefficients.get(sample, 0.0) + tap * coefficient
            read = [k for k, c in sorted(coefficients.items()) if abs(c) > 1e-12] or [row]
            reads[row] = (read + [row] * 3)[:3]
        return reads


@functools.lru_cache(maxsize=256)
def smoothing_1d(scheme: str, boundary: str, n: int) -> Smoothing1D:
    """The smoothing of `scheme` (a key of `SMOOTHING`) with the ghosts of `boundary` on `n`
    samples: the same ghost samples the centred difference of that rule uses (Eq 9–11)."""
    from ._discretization import SMOOTHING

    taps = SMOOTHING[scheme]
    valid = np.ones(n, dtype=bool)
    fill = np.arange(n)
    if boundary == "wrap":  # Eq 11: h[-1] = h[n-1], h[n] = h[0]
        low, high = ((n - 1, 1.0),), ((0, 1.0),)
    elif n < 3:
        raise ValueError(f"{scheme} smoothing with boundary={boundary!r} needs at least 3 samples; got {n}.")
    elif boundary == "extrapolate":  # Eq 10: h[-1] = 2 h[0] - h[1]
        low, high = ((0, 2.0), (1, -1.0)), ((n - 1, 2.0), (n - 2, -1.0))
    elif boundary == "duplicate":  # Eq 9: h[-1] = h[0] + h[1] - h[2]
        low, high = ((0, 1.0), (1, 1.0), (2, -1.0)), ((n - 1, 1.0), (n - 2, 1.0), (n - 3, -1.0))
    else:  # free: no ghost, so the end rows have no equation; the forward model copies the next
        low = high = ()
        valid[0] = valid[-1] = False
        fill[0], fill[-1] = 1, n - 2
    valid.setflags(write=False)
    fill.setflags(write=False)
    return Smoothing1D(n, taps, low, high, valid, fill)


@functools.lru_cache(maxsize=64)
def spectral_symbol(n: int) -> np.ndarray:
    """The Fourier derivative ``iω`` on the rfft grid of `n` samples, ``ω = 2πk/n``, with the
    Nyquist frequency of an even `n` set to 0 (its derivative must be real), float64 NumPy."""
    omega = 2 * np.pi * np.arange(n // 2 + 1) / n
    if n % 2 == 0:
        omega[-1] = 0.0
    symbol = 1j * omega
    symbol.setflags(write=False)
    return symbol


@functools.lru_cache(maxsize=64)
def spectral_derivative(n: int) -> np.ndarray:
    """The Fourier derivative ``iω`` on the full FFT grid of `n` samples (`numpy.fft.fftfreq`
    order): `spectral_symbol` on its non-negative frequencies, its negation mirrored on the
    negative ones (``iω`` is odd)."""
    half = spectral_symbol(n)
    symbol = np.concatenate([half, -half[1 : (n + 1) // 2][::-1]])
    symbol.setflags(write=False)
    return symbol


def spectral_matrix(n: int) -> np.ndarray:
    """The dense ``n × n`` matrix of the spectral derivative (real, antisymmetric)."""
    return np.fft.irfft(spectral_symbol(n)[:, None] * np.fft.rfft(np.eye(n), axis=0), n=n, axis=0)
