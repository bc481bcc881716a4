"""The edge tests of `identify` (float64): each vanishes on the exact slopes of its own rule and
not on those of another, for heights made by the forward model (itself checked against dense
ghost-sample matrices in test_forward.py)."""

import numpy as np
import pytest

import heightrecon as hr
from heightrecon import _identify
from heightrecon._discretization import SMOOTHING

MAKERS = [
    (scheme, boundary)
    for scheme in ("one-sided", "centred", "sobel", "scharr", "prewitt")
    for boundary in ("wrap", "extrapolate", "duplicate", "free")
    if not (scheme == "one-sided" and boundary == "duplicate")
]


@pytest.mark.parametrize("shape", [(23, 30), (9, 12)])
@pytest.mark.parametrize("scheme, rule", MAKERS)
def test_edge_tests_vanish_for_their_own_rule_only(x64, scheme, rule, shape):
    """The edge tests of the maker's rule vanish (to rounding) on the exact slopes of a random
    height made by that rule, and those of every other rule do not."""
    h = np.random.default_rng(1).normal(size=shape)
    p, q = (np.asarray(g) for g in hr.height_gradient(h, hr.Discretization(scheme, rule, (2.0, 3.0))))
    edge_rows, edge_cols = list(_identify._edge_samples(shape[0])), list(_identify._edge_samples(shape[1]))
    edges = _identify._Edges(p[:, edge_cols], q[:, edge_cols], p[edge_rows].T, q[edge_rows].T)
    for other in ("wrap", "extrapolate"):
        residual = _identify._edge_residual(edges, scheme, other, (2.0, 3.0))
        if scheme == "sobel" and other == "extrapolate":
            # Sobel's taps vanish at the Nyquist frequency: no edge test tells its Eq 10 from the
            # other rules, so it has none (and such maps read as free, exactly).
            assert not _identify._edge_tests(scheme, other, shape[1])
        elif other == rule or (scheme == "one-sided" and rule != "wrap" and other == "extrapolate"):
            assert residual < 1e-20, (other, residual)
        else:
            assert residual > 1e-4, (other, residual)
    duplicated = _identify._duplicate_residual(edges, "one-sided" if scheme == "one-sided" else "centred")
    if rule in ("duplicate", "free") or (scheme == "one-sided" and rule == "extrapolate"):
        assert duplicated < 1e-20
    else:
        assert duplicated > 1e-4


@pytest.mark.parametrize("scheme", ["one-sided", "centred", *sorted(SMOOTHING)])
@pytest.mark.parametrize("rule", ["wrap", "extrapolate", "duplicate", "free"])
def test_edge_curls_of_a_long_axis_are_its_dense_rows(scheme, rule):
    """The curls at the ends of a long axis, read from a short one, are the rows of the long
    axis's own dense difference and smoothing matrices."""
    from heightrecon._identify import _edge_curls, _forward_matrices, _sparse

    for n in (33, 64, 101):
        try:
            difference, smoothing = _forward_matrices(scheme, rule, n)
        except ValueError:
            continue
        dense = tuple((_sparse(smoothing[e], range(n)), _sparse(difference[e], range(n))) for e in (0, 1, n - 2, n - 1))
        assert _edge_curls(scheme, rule, n) == dense
