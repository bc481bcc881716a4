"""Strips one sample across (issue: a 1 × 4096 map): wrap-around and free rules hold on them.

Every solver is compared, in float64, with the minimum-norm least-squares height of the dense
matrix written from the ghost samples of Eq 7–11 (`conftest.ghost_matrix`), and in float32 with
the truth as a user sees it (only the mean removed, where one constant is all that is free).
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from conftest import ghost_gradient, ghost_matrix, null_basis, reference_normals

import heightrecon as hr

N = 23  # odd: a centred wrap-around along the strip has one component, like the one-sided rules
STRIP_RULES = tuple(itertools.product(("one-sided", "centred"), ("wrap", "free"), ("down", "up"), ("row", "column")))


def _profile(n: int, boundary: str) -> np.ndarray:
    t = np.arange(n) / n
    periodic = 0.4 * np.sin(2 * np.pi * t) + 0.1 * np.cos(4 * np.pi * t)
    return periodic if boundary == "wrap" else periodic + 0.3 * t**2


def _strip(n: int, boundary: str, along: str) -> np.ndarray:
    line = _profile(n, boundary)
    return line[None, :] if along == "row" else line[:, None]


def _rule_id(rule) -> str:
    return "-".join(rule)


@pytest.mark.usefixtures("x64")
@pytest.mark.parametrize("rule", STRIP_RULES, ids=_rule_id)
@pytest.mark.parametrize("method", ["auto", "cg"])
def test_strip_least_squares_matches_dense_lstsq(rule, method):
    scheme, boundary, y_axis, along = rule
    truth = _strip(N, boundary, along)
    disc = hr.Discretization(scheme, boundary, 2.0, y_axis=y_axis)
    normals = reference_normals(truth, scheme, boundary, (2.0, 2.0), y_axis, False)
    matrix = ghost_matrix(scheme, boundary, (2.0, 2.0), y_axis, truth.shape)
    p, q = ghost_gradient(truth, scheme, boundary, (2.0, 2.0), y_axis, fill=False)
    expected = np.linalg.lstsq(matrix, np.concatenate([p.ravel(), q.ravel()]), rcond=None)[0]
    height = np.asarray(hr.reconstruct(normals, disc, method=method).height).ravel()
    null = null_basis(matrix)
    height = height - null @ (null.T @ height)
    np.testing.assert_allclose(height, expected, atol=1e-9)


@pytest.mark.usefixtures("x64")
@pytest.mark.parametrize("rule", [r for r in STRIP_RULES if r[0] == "one-sided"], ids=_rule_id)
def test_strip_telescoping_is_exact(rule):
    """Eq 12 along the strip: the truth up to its one free constant."""
    scheme, boundary, y_axis, along = rule
    truth = _strip(N, boundary, along)
    disc = hr.Discretization(scheme, boundary, 2.0, y_axis=y_axis)
    normals = reference_normals(truth, scheme, boundary, (2.0, 2.0), y_axis, False)
    height = np.asarray(hr.reconstruct(normals, disc, method="telescoping").height)
    np.testing.assert_allclose(height - height.mean(), truth - truth.mean(), atol=1e-12)
