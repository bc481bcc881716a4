"""The least-curvature choice of the centred checkerboards against dense matrices: the sums
``Uᵀ RᵀUR h`` the shift is read off, on unmasked grids (by the axes' factors) and under a mask
(by the regularizer's pass), with ``R`` the squared second differences written here from their
definition and ``U`` the indicators of the gradient's null-space components."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

import heightrecon as hr
from heightrecon._least_curvature import _curvature_sums, _regularizer_gram, _separable_gram, completes_by_curvature
from heightrecon._null_space import objective_components, packed_mask, separable_labels

pytestmark = pytest.mark.usefixtures("x64")


def _second_differences(shape, inside=None, periodic: bool = False) -> np.ndarray:
    """The second differences along rows and columns whose three samples lie inside the mask and,
    unless `periodic` (taken around the grid), on the grid: the rows of a dense matrix on
    ``h.ravel()``."""
    height, width = shape
    inside = np.ones(shape, bool) if inside is None else inside
    index = np.arange(height * width).reshape(shape)
    rows = []
    for i, j, (di, dj) in itertools.product(range(height), range(width), ((0, 1), (1, 0))):
        taps = [(i + step * di, j + step * dj, c) for step, c in ((-1, 1.0), (0, -2.0), (1, 1.0))]
        if periodic:
            taps = [(a % height, b % width, c) for a, b, c in taps]
        if all(0 <= a < height and 0 <= b < width and inside[a, b] for a, b, _ in taps):
            row = np.zeros(height * width)
            for a, b, c in taps:
                row[index[a, b]] += c
            rows.append(row)
    return np.array(rows)


@pytest.mark.parametrize("masked", [False, True], ids=["unmasked", "masked"])
@pytest.mark.parametrize("boundary", ["free", "duplicate"])
@pytest.mark.parametrize("shape", [(6, 8), (7, 9)], ids=str)
def test_curvature_sums_are_the_dense_ones(shape, boundary, masked):
    disc = hr.Discretization("centred", boundary)
    rows, columns = np.indices(shape)
    mask = (rows - shape[0] / 2) ** 2 + (columns - shape[1] / 2) ** 2 < 10 if masked else None
    assert completes_by_curvature(disc, shape, mask)
    labels, count = objective_components(disc, shape, mask, 0.0)
    inside = np.ones(shape, bool) if mask is None else mask
    r = _second_differences(shape, inside)
    u = (labels.ravel()[:, None] == np.arange(count)[None, :]).astype(np.float64)
    h = np.random.default_rng(sum(shape)).normal(size=shape)
    expected = u.T @ (r.T @ (r @ h.ravel()))
    sums = np.asarray(_curvature_sums(np.asarray(h), disc, shape, mask, labels, count))
    np.testing.assert_allclose(sums, expected, rtol=0, atol=1e-12)


@pytest.mark.parametrize("boundary", ["free", "duplicate", "wrap"])
@pytest.mark.parametrize("shape", [(6, 8), (7, 9)], ids=str)
def test_the_unmasked_gram_from_the_axes_is_the_dense_one(shape, boundary):
    """``Uᵀ RᵀR U`` of an unmasked grid from the axes' factors, against the dense matrices and
    against the program that forms it on a basis of the grid (the masked case's)."""
    disc = hr.Discretization("centred", boundary)
    labels, count = objective_components(disc, shape, None, 0.0)
    separable = separable_labels(labels)
    assert separable is not None
    r = _second_differences(shape, periodic=disc.periodic)
    u = (labels.ravel()[:, None] == np.arange(count)[None, :]).astype(np.float64)
    gram = _separable_gram(*separable, disc.periodic)
    np.testing.assert_allclose(gram, u.T @ r.T @ r @ u, rtol=0, atol=1e-12)
    program = np.asarray(_regularizer_gram(disc, shape, packed_mask(None), "float64"))
    np.testing.assert_allclose(gram, program, rtol=0, atol=1e-12)
