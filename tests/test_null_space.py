"""Free constants: `null_space` against the dense SVD nullity of the gradient, for every scheme,
boundary, y axis and shape from 3×3 to 9×9."""

import itertools

import jax.numpy as jnp
import numpy as np
import pytest
from conftest import BOUNDARIES, SCHEMES, Y_AXES, ghost_matrix, null_basis

import heightrecon as hr

pytestmark = pytest.mark.usefixtures("x64")

SCALE = (1.5, 0.5)
SHAPES = list(itertools.product(range(3, 10), range(3, 10)))


@pytest.mark.parametrize("scheme, boundary, y_axis", list(itertools.product(SCHEMES, BOUNDARIES, Y_AXES)))
def test_dimension_is_the_svd_nullity(scheme, boundary, y_axis):
    disc = hr.Discretization(scheme, boundary, SCALE, y_axis=y_axis)
    for shape in SHAPES:
        reference = ghost_matrix(scheme, boundary, SCALE, y_axis, shape)
        z = null_basis(reference)  # the truth: dense SVD of the seed's rules
        ns = hr.null_space(disc, shape)
        assert ns.dimension == z.shape[1], shape
        np.testing.assert_allclose(hr.gradient_matrix(disc, shape), reference, atol=1e-15)

        basis = ns.basis().reshape(ns.dimension, -1).T  # columns
        np.testing.assert_allclose(basis.T @ basis, np.eye(ns.dimension), atol=1e-12)
        np.testing.assert_allclose(reference @ basis, 0.0, atol=1e-12)
        # Same span: projecting the SVD null vectors on the library basis changes nothing.
        np.testing.assert_allclose(basis @ (basis.T @ z), z, atol=1e-10)

        # The root pixels fix the gauge: no null vector vanishes at all of them, i.e. the null
        # basis restricted to the root pixels is invertible.
        index = [r * shape[1] + c for r, c in ns.root_pixels]
        assert abs(np.linalg.det(z[index, :])) > 1e-8


def _nullity(scheme, boundary, shape):
    return null_basis(ghost_matrix(scheme, boundary, (1.0, 1.0), "down", shape)).shape[1]


def test_the_seed_counts_appear():
    """Readable spot checks of what the SVD finds (DESIGN.md §2): the seed's four constants for
    centred wrap-around on even sizes (Section 3.2), one for one-sided wrap-around (Section 3.1)."""
    assert _nullity("centred", "wrap", (8, 8)) == 4
    assert _nullity("centred", "wrap", (8, 7)) == 2
    assert _nullity("centred", "wrap", (7, 9)) == 1
    assert _nullity("one-sided", "wrap", (8, 8)) == 1
    assert _nullity("one-sided", "extrapolate", (7, 8)) == 1
    assert _nullity("centred", "extrapolate", (8, 8)) == 1
    assert _nullity("centred", "duplicate", (7, 8)) == 4
    seed = hr.null_space(hr.seed_example(), (512, 512))
    assert seed.dimension == 4
    assert sorted(seed.root_pixels) == [(510, 0), (510, 1), (511, 0), (511, 1)]  # y up


def test_centred_wrap_modes_are_the_checkerboards():
    """For even sizes the free modes are the constant and (-1)^i, (-1)^j, (-1)^(i+j)."""
    shape = (6, 8)
    rows, cols = np.indices(shape)
    modes = np.stack([np.ones(shape), (-1.0) ** cols, (-1.0) ** rows, (-1.0) ** (rows + cols)])
    matrix = ghost_matrix("centred", "wrap", (1.0, 1.0), "down", shape)
    np.testing.assert_allclose(matrix @ modes.reshape(4, -1).T, 0.0, atol=1e-14)
    ns = hr.null_space(hr.Discretization("centred", "wrap"), shape)
    basis = ns.basis().reshape(4, -1).T
    flat = modes.reshape(4, -1).T
    np.testing.assert_allclose(basis @ (basis.T @ flat), flat, atol=1e-12)


def test_project_out():
    disc = hr.Discretization("centred", "duplicate", 1.0, y_axis="up")
    shape = (5, 6)
    rng = np.random.default_rng(31)
    z = null_basis(ghost_matrix("centred", "duplicate", (1.0, 1.0), "up", shape))
    h = rng.standard_normal(shape)
    shifted = h + (z @ rng.standard_normal(z.shape[1])).reshape(shape)
    ns = hr.null_space(disc, shape)
    a, b = np.asarray(ns.project_out(h)), np.asarray(ns.project_out(shifted))
    np.testing.assert_allclose(a, b, atol=1e-12)
    np.testing.assert_allclose(z.T @ a.ravel(), 0.0, atol=1e-12)  # orthogonal to the null space
    np.testing.assert_allclose(a.ravel(), h.ravel() - z @ (z.T @ h.ravel()), atol=1e-12)
    np.testing.assert_allclose(hr.error_modulo_null_space(shifted, h, disc), 0.0, atol=1e-12)
    assert float(hr.rmse_modulo_null_space(h + 1.0, h, disc)) == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("count", (1, 3, 7), ids=lambda c: f"{c}-components")
def test_component_means_against_numpy(count):
    """Each pixel gets its component's mean and pixels in none get 0, on a batch as on one grid,
    by the masked sums (few components) and by the segment sums (many)."""
    from heightrecon._null_space import component_means

    shape = (5, 6)
    rng = np.random.default_rng(count)
    labels = rng.integers(-1, count, size=shape)
    labels.flat[:count] = np.arange(count)  # every component has a pixel
    h = rng.standard_normal((2, 3, *shape))
    expected = np.zeros_like(h)
    for c in range(count):
        member = labels == c
        expected[..., member] = h[..., member].mean(axis=-1, keepdims=True)
    np.testing.assert_allclose(np.asarray(component_means(jnp.asarray(h), labels, count)), expected, rtol=0, atol=1e-14)
    np.testing.assert_allclose(
        np.asarray(component_means(jnp.asarray(h[1, 2]), labels, count)), expected[1, 2], rtol=0, atol=1e-14
    )


def test_error_modulo_null_space_on_a_batch():
    disc = hr.Discretization("centred", "wrap")
    rng = np.random.default_rng(3)
    truth, estimates = rng.standard_normal((6, 8)), rng.standard_normal((3, 6, 8))
    batched = hr.rmse_modulo_null_space(estimates, truth, disc)
    assert batched.shape == (3,)
    for estimate, value in zip(estimates, np.asarray(batched), strict=True):
        assert float(hr.rmse_modulo_null_space(estimate, truth, disc)) == pytest.approx(value, rel=1e-12)


@pytest.mark.parametrize(
    "scheme, boundary, y_axis, shape",
    [
        ("centred", "wrap", "up", (8, 6)),  # parity classes, rows labelled 1, 0, 1, 0, …
        ("centred", "wrap", "down", (8, 6)),
        ("centred", "duplicate", "up", (7, 6)),  # an odd axis: not periodic
        ("one-sided", "free", "down", (5, 4)),  # one component
    ],
)
def test_component_sums_are_the_sums_by_label(scheme, boundary, y_axis, shape):
    """`component_sums` (by rows then columns where the labels repeat) against `numpy.bincount`
    over the labels of every pixel, for a stack of two maps."""
    from heightrecon._null_space import component_sums, objective_components

    disc = hr.Discretization(scheme, boundary, 2.0, y_axis=y_axis)
    labels, count = objective_components(disc, shape, None, 0.0)
    h = np.random.default_rng(7).normal(size=(2, *shape))
    sums = np.asarray(component_sums(jnp.asarray(h), labels, count))
    expected = [np.bincount(labels.ravel(), weights=m.ravel(), minlength=count) for m in h]
    np.testing.assert_allclose(sums, expected, rtol=1e-12)


@pytest.mark.parametrize("boundary", ("wrap", "extrapolate"))
def test_sums_and_spreads_of_masked_parity_classes_against_numpy(boundary):
    """Under a disk mask the centred null space is the four parity classes inside it, one read of
    the map each way (`phase_labels`): `component_sums` against `numpy.bincount`, and
    `spread_components` against indexing by label, 0 outside the mask; a mask that splits each
    class into two components (two disks) is summed by the general path, checked the same way."""
    from heightrecon._null_space import component_sums, objective_components, phase_labels, spread_components

    shape = (12, 16)
    rows, cols = np.indices(shape)
    disk = (rows - 5.5) ** 2 + (cols - 7.5) ** 2 < 20
    two_disks = ((rows - 3) ** 2 + (cols - 3) ** 2 < 6) | ((rows - 8) ** 2 + (cols - 12) ** 2 < 6)
    disc = hr.Discretization("centred", boundary, 2.0)
    rng = np.random.default_rng(11)
    for mask, phased in ((disk, True), (two_disks, False)):
        labels, count = objective_components(disc, shape, mask, 0.0)
        assert (phase_labels(labels, count) is not None) == phased, count
        h = rng.normal(size=(2, *shape))
        sums = np.asarray(component_sums(jnp.asarray(h), labels, count))
        inside = labels >= 0
        expected = [np.bincount(labels[inside], weights=m[inside], minlength=count) for m in h]
        np.testing.assert_allclose(sums, expected, rtol=1e-12)
        values = rng.normal(size=(2, count))
        spread = np.asarray(spread_components(jnp.asarray(values), labels, count))
        np.testing.assert_array_equal(spread, np.where(inside, values[:, np.maximum(labels, 0)], 0.0))


def test_labels_held_for_the_process_are_small():
    """The labels cached for a discretization and shape live as long as the process: the graph's
    in one byte a pixel, a single component as a broadcast of one byte (no image of labels)."""
    from heightrecon._null_space import graph_null_space, objective_components

    shape = (64, 48)
    labels = graph_null_space(hr.Discretization("centred", "wrap"), shape).labels
    assert labels.dtype == np.int8 and labels.nbytes == shape[0] * shape[1]
    assert sorted(np.unique(labels)) == [0, 1, 2, 3]
    single, count = objective_components(hr.Discretization("one-sided", "free"), shape, None, 1.0)
    assert count == 1 and single.shape == shape and single.strides == (0, 0) and not single.any()


@pytest.mark.parametrize(
    ("scheme", "boundary", "y_axis", "shape"),
    [("centred", "wrap", "up", (6, 8)), ("centred", "free", "down", (7, 5)), ("one-sided", "wrap", "down", (4, 6))],
)
def test_sums_and_sizes_from_the_factors_match_the_labels(scheme, boundary, y_axis, shape):
    """`NullSpace.sums` and `sizes`, read from the two 1-D factors, against NumPy over the image of
    labels (float64)."""
    from heightrecon._null_space import graph_null_space

    ns = graph_null_space(hr.Discretization(scheme, boundary, y_axis=y_axis), shape)
    h = np.random.default_rng(0).standard_normal((2, *shape))
    expected = np.stack([[h[k][ns.labels == c].sum() for c in range(ns.dimension)] for k in range(2)])
    np.testing.assert_allclose(np.asarray(ns.sums(jnp.asarray(h))), expected, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(ns.sizes(), np.bincount(ns.labels.ravel(), minlength=ns.dimension))
