"""The regularized objective solved exactly on the null space of an operator other tools use.

On the gradient's null space ``N = A ⊕ B ⊕ C`` (`heightrecon._product_null_space`) the normal
operator is only the curvature regularizer and the gauge, ``K = λ (K_y ⊗ I + I ⊗ K_x) + μ P``
(``K`` of an axis the ``KᵀK`` of its second differences, ``P`` the mean), and CG's coarse
correction applies its inverse there, ``Q (Qᵀ K Q)⁻¹ Qᵀ``. For Sobel ``N`` has H + W dimensions, so
that inverse is never formed. In the coordinates ``(a, β, c)`` of the null space:

- on ``A = Zy ⊗ R^W`` the operator is ``a ↦ λ (Zyᵀ K_y Zy a + a K_x)``, and on ``B = Zy⊥ ⊗ Zx``
  it is ``β ↦ λ (I − Zy Zyᵀ)(K_y β + β Zxᵀ K_x Zx)``: after rotating by the eigenvectors of the
  small matrices ``Zyᵀ K_y Zy`` and ``Zxᵀ K_x Zx``, one banded, positive definite system of one axis
  per line (`T`), whose inverses are formed densely in ``O(n²)`` by banded solves (or the FFT under
  wrap-around);
- what couples the lines (``2λ ⟨a Zx, Zyᵀ K_y β⟩``), the gauge (``μ/N (1ᵀ x)²``) and ``C`` (a few
  modes) is of low rank, and is eliminated by a bordered system of that rank.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg

from ._least_curvature import curvature_of_columns
from ._product_null_space import ProductNullSpace


def shifted_curvature_inverse(n: int, periodic: bool, shift: float) -> np.ndarray:
    """``(KᵀK + shift I)⁻¹`` on `n` samples, dense, float64, for ``shift > 0``: from the
    circulant's symbol under wrap-around, else a banded solve of the five-diagonal matrix (read
    off by probing it with every fifth sample), ``O(n²)`` either way."""
    if periodic:
        column = curvature_of_columns(np.eye(n, 1), True)[:, 0]
        inverse_column = np.fft.ifft(1.0 / (np.fft.fft(column).real + shift)).real
        return inverse_column[(np.arange(n)[:, None] - np.arange(n)[None, :]) % n]
    j = np.arange(n)
    combs = (j[:, None] % 5 == np.arange(5)[None, :]).astype(float)
    applied = curvature_of_columns(combs, False)
    upper = np.zeros((3, n))
    for offset in range(3):  # upper[2 - d, j] = A[j - d, j]
        upper[2 - offset, offset:] = applied[j[offset:] - offset, j[offset:] % 5]
    upper[2] += shift
    return scipy.linalg.solveh_banded(upper, np.eye(n))


#: Entries of a line inverse at most this fraction of its largest are dropped from its band.
BAND_RTOL = 1e-16


@dataclasses.dataclass(frozen=True, eq=False)
class LineInverse:
    """A symmetric ``n × n`` inverse along one axis, applied to the last axis of an array, as its
    band (``diagonals[k, i] = A[i, i + offsets[k]]``, offsets taken around the axis when
    `periodic`; the entries beyond are below `BAND_RTOL` of the largest, as those of
    ``(KᵀK + σ I)⁻¹`` decay geometrically: 24 offsets each way for Sobel's ``σ ≈ 16`` at any size)
    less a low-rank part ``left · inner · leftᵀ`` (the projection off ``Zy`` on ``B``). No ``n × n``
    constant: at 4096 samples a side a dense inverse was 64 MiB of the compiled program."""

    offsets: tuple[int, ...]
    diagonals: np.ndarray
    periodic: bool
    left: np.ndarray
    inner: np.ndarray

    @classmethod
    def of(cls, dense: np.ndarray, periodic: bool, left=None, inner=None) -> LineInverse:
        n = dense.shape[0]
        largest = np.abs(dense).max()
        distance = np.arange(n)
        if periodic:  # by the distance around the axis, at most n / 2
            reach = np.maximum(np.abs(dense[0]), np.abs(dense[0])[(-distance) % n])[: n // 2 + 1]
        else:
            reach = np.array([np.abs(np.diagonal(dense, d)).max() for d in range(n)])
        tail = np.maximum.accumulate(reach[::-1])[::-1]  # the largest entry at offset d or beyond
        small = tail <= BAND_RTOL * largest
        band = int(np.argmax(small)) if small.any() else n
        if periodic and 2 * band + 1 > n:
            offsets = list(range(n))  # the whole circle, each offset once
        else:
            offsets = list(range(-min(band, n - 1), min(band, n - 1) + 1))
        diagonals = np.zeros((len(offsets), n))
        for k, d in enumerate(offsets):
            rows = np.arange(n) if periodic else np.arange(max(0, -d), min(n, n - d))
            diagonals[k, rows] = dense[rows, (rows + d) % n]
        left = np.zeros((n, 0)) if left is None else left
        inner = np.zeros((0, 0)) if inner is None else inner
        return cls(tuple(offsets), diagonals, periodic, left, inner)

    def __call__(self, x, xp=np):
        # One gather of the band's samples and one weighted sum: as 2b + 1 shifted slices the band
        # was as many small operations a step of CG (3x the whole solve's time at 1024²).
        n = x.shape[-1]
        offsets = np.asarray(self.offsets)
        index = np.arange(n)[:, None] + offsets[None, :]
        index = index % n if self.periodic else np.clip(index, 0, n - 1)  # clipped ones weigh 0
        out = xp.sum(x[..., index] * xp.asarray(self.diagonals.T, x.dtype), axis=-1)
        if self.inner.size:
            left = xp.asarray(self.left, x.dtype)
            out = out - ((x @ left) @ xp.asarray(self.inner.T, x.dtype)) @ left.T
        return out


def _eigh(matrix: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return np.linalg.eigh(matrix) if matrix.size else (np.zeros(0), np.zeros((0, 0)))


@dataclasses.dataclass(frozen=True, eq=False)
class LineSolves:
    """``T⁻¹`` on the coordinates ``(a, β)`` of the lines: rotated by the eigenvectors of
    ``Zyᵀ K_y Zy`` (`rotate_y`) and ``Zxᵀ K_x Zx`` (`rotate_x`), one `LineInverse` per row of
    ``a`` (`along_x`) and per column of ``β`` (`along_y`, vanishing on ``Zy``)."""

    rotate_y: np.ndarray
    rotate_x: np.ndarray
    along_x: tuple[LineInverse, ...]
    along_y: tuple[LineInverse, ...]

    def __call__(self, a, beta, xp=np):
        def constant(x):
            return xp.asarray(x, a.dtype)

        turned = constant(self.rotate_y.T) @ a
        if self.along_x:
            turned = xp.stack([inverse(turned[..., i, :], xp) for i, inverse in enumerate(self.along_x)], axis=-2)
        across = beta @ constant(self.rotate_x)
        if self.along_y:
            across = xp.stack([inverse(across[..., :, j], xp) for j, inverse in enumerate(self.along_y)], axis=-1)
        return constant(self.rotate_y) @ turned, across @ constant(self.rotate_x.T)


def coarse_solver(ns: ProductNullSpace, periodic: bool, weight: float, gauge_strength: float, dtype):
    """The map ``r ↦ Q (Qᵀ K Q)⁻¹ Qᵀ r`` (module docstring) for ``λ`` = `weight` and ``μ`` =
    `gauge_strength`, on any leading batch axes, its constants in `dtype`. Without the regularizer
    the gauge is the whole null space (``K = μ I`` there): ``r ↦ P r / μ``."""
    if not weight:
        return lambda r: ns.project(r) / gauge_strength
    solve_lines, x_a, x_beta, inverse, low_rank = _coarse_system(ns, periodic, weight, gauge_strength)

    with jax.ensure_compile_time_eval():  # host constants, also under jit
        x_a_j, x_beta_j = jnp.asarray(x_a, dtype), jnp.asarray(x_beta, dtype)
        inverse_j = jnp.asarray(inverse, dtype)

    def solve(r: jax.Array) -> jax.Array:
        a, beta = ns.line_coordinates(r)
        c = ns.small_coordinates(r)
        start_a, start_beta = solve_lines(a, beta, jnp)
        load = jnp.einsum("...kw,tkw->...t", a, x_a_j) + jnp.einsum("...hl,thl->...t", beta, x_beta_j)
        load = load - jnp.concatenate([jnp.zeros((*c.shape[:-1], low_rank), c.dtype), c], axis=-1)
        border = load @ inverse_j.T
        a = start_a - jnp.einsum("...t,tkw->...kw", border, x_a_j)
        beta = start_beta - jnp.einsum("...t,thl->...hl", border, x_beta_j)
        return ns.from_lines(a, beta) + ns.from_small(border[..., low_rank:])

    return solve


@functools.lru_cache(maxsize=16)
def _coarse_system(ns: ProductNullSpace, periodic: bool, weight: float, gauge_strength: float):
    """The host side of `coarse_solver`, float64, once per null space and weights (not on every
    trace): `LineSolves`, ``X = T⁻¹ Y`` on the lines and the inverse of the bordered matrix."""
    height, width = ns.shape
    size = height * width
    zy, zx = ns.lines_y, ns.lines_x
    k_y, k_x = zy.shape[1], zx.shape[1]
    curvature_y, curvature_x = curvature_of_columns(zy, periodic), curvature_of_columns(zx, periodic)
    shifts_y, rotate_y = _eigh(zy.T @ curvature_y)
    shifts_x, rotate_x = _eigh(zx.T @ curvature_x)
    along_x = tuple(
        LineInverse.of(shifted_curvature_inverse(width, periodic, float(s)) / weight, periodic) for s in shifts_y
    )
    along_y = []
    for s in shifts_x:  # M − M Zy (Zyᵀ M Zy)⁻¹ Zyᵀ M, M = (λ (K_yᵀK_y + s I))⁻¹: vanishes on Zy
        inverse = shifted_curvature_inverse(height, periodic, float(s)) / weight
        inverse_z = inverse @ zy
        along_y.append(LineInverse.of(inverse, periodic, inverse_z, np.linalg.inv(zy.T @ inverse_z) if k_y else None))

    solve_lines = LineSolves(rotate_y, rotate_x, along_x, tuple(along_y))

    # The low-rank couplings of the lines, as columns (a, β) of V, with S = `couple`:
    # a ↦ (a Zx)[i, j] and β ↦ (Zyᵀ K_y β)[i, j], λ apart; then the mean, μ/N.
    columns_a = [np.outer(np.eye(k_y)[i], zx[:, j]) for i in range(k_y) for j in range(k_x)]
    columns_a += [np.zeros((k_y, width))] * (k_y * k_x)
    columns_beta = [np.zeros((height, k_x))] * (k_y * k_x)
    across_y = ns.off_lines_y(curvature_y)
    columns_beta += [np.outer(across_y[:, i], np.eye(k_x)[j]) for i in range(k_y) for j in range(k_x)]
    ones_y, ones_x = np.ones(height), np.ones(width)
    mean_a, mean_beta = np.outer(zy.T @ ones_y, ones_x), np.outer(ns.off_lines_y(ones_y), zx.T @ ones_x)
    columns_a.append(mean_a)
    columns_beta.append(mean_beta)
    low_rank = len(columns_a)
    couple = np.zeros((low_rank, low_rank))
    pairs = k_y * k_x
    couple[:pairs, pairs : 2 * pairs] = couple[pairs : 2 * pairs, :pairs] = weight * np.eye(pairs)
    couple[-1, -1] = gauge_strength / size
    # C against the lines (E) and itself (G_CC): λ K on each mode, as sums of products, and the mean.
    factors = ns.small_factors()
    count = ns.coords.shape[1]
    coupling_a, coupling_beta = np.zeros((count, k_y, width)), np.zeros((count, height, k_x))
    small = np.zeros((count, count))
    for u, cc, v in factors:
        ku, kv = curvature_of_columns(u, periodic), curvature_of_columns(v, periodic)
        coupling_a += (zy.T @ ku) @ cc @ v.T + (zy.T @ u) @ cc @ kv.T
        inner = ku @ cc @ (v.T @ zx) + u @ cc @ (kv.T @ zx)
        coupling_beta += ns.off_lines_y(inner)
        for u2, cc2, v2 in factors:
            small += np.einsum("tij,ip,spq,jq->ts", cc, u.T @ curvature_of_columns(u2, periodic), cc2, v.T @ v2)
            small += np.einsum("tij,ip,spq,jq->ts", cc, u.T @ u2, cc2, v.T @ curvature_of_columns(v2, periodic))
    mean_c = np.array([sum(float(ones_y @ u @ cc[t] @ v.T @ ones_x) for u, cc, v in factors) for t in range(count)])
    mean = gauge_strength / size
    coupling_a = weight * coupling_a + mean * mean_c[:, None, None] * mean_a
    coupling_beta = weight * coupling_beta + mean * mean_c[:, None, None] * mean_beta
    small = weight * small + mean * np.outer(mean_c, mean_c)
    # Y = [V, E] on the lines, X = T⁻¹ Y, and the bordered matrix [[S⁻¹, 0], [0, −G_CC]] + YᵀX.
    y_a = np.concatenate([np.stack(columns_a), coupling_a])
    y_beta = np.concatenate([np.stack(columns_beta), coupling_beta])
    x_a, x_beta = solve_lines(y_a, y_beta)
    bordered = np.zeros((low_rank + count, low_rank + count))
    bordered[:low_rank, :low_rank] = np.linalg.inv(couple)
    bordered[low_rank:, low_rank:] = -small
    bordered += np.einsum("skw,tkw->st", y_a, x_a) + np.einsum("shl,thl->st", y_beta, x_beta)
    inverse = np.linalg.inv(bordered)
    for array in (x_a, x_beta, inverse):
        array.setflags(write=False)
    return solve_lines, x_a, x_beta, inverse, low_rank
