"""The gradient operator against the ghost-cell reference of Eq 7–11, its dense matrix, its
lineax form and its transpose (the divergence)."""

import functools
import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import (
    BOUNDARIES,
    MIN_SAMPLES,
    SCHEMES,
    Y_AXES,
    apply_each,
    ghost_gradient,
    ghost_matrix,
    reference_normals,
)

import heightrecon as hr
from heightrecon._encoding import decode_codes
from heightrecon._gradient import gradient
from heightrecon._problem import Problem

pytestmark = pytest.mark.usefixtures("x64")

SCALE = (1.5, 0.75)
CASES = list(itertools.product(SCHEMES, BOUNDARIES, Y_AXES))


def shapes_for(scheme):
    """The smallest legal size on one axis with one more on the other, and a larger pair with
    the parities swapped: odd and even, square-free, tiny."""
    m = MIN_SAMPLES[scheme]
    return [(m, m + 1), (m + 3, m + 2), (m + 8, m + 5)]


@functools.partial(jax.jit, static_argnums=(2,))
def _all_forms(basis, dual_basis, disc):
    """The matrix-free gradient (equations only, and filled as the forward model does) and its
    transpose, applied to identity batches: one compilation gives all three dense matrices."""
    p, q = gradient(basis, disc)
    pf, qf = gradient(basis, disc, fill=True)
    return p, q, pf, qf, hr.divergence(dual_basis[0], dual_basis[1], disc)


@pytest.mark.parametrize("scheme, boundary, y_axis", CASES)
def test_gradient_matches_ghost_cells(scheme, boundary, y_axis):
    """`gradient` (fill=False) and its forward-model form (fill=True) equal the plain difference
    on the ghost-padded array, column by column of the identity; the dense `gradient_matrix`
    equals the reference matrix; `divergence` is its exact transpose."""
    disc = hr.Discretization(scheme, boundary, SCALE, y_axis=y_axis)
    for shape in shapes_for(scheme):
        size = shape[0] * shape[1]
        basis = np.eye(size).reshape(size, *shape)
        dual = np.eye(2 * size).reshape(2 * size, 2, *shape).transpose(1, 0, 2, 3)
        p, q, pf, qf, div = (np.asarray(a) for a in _all_forms(basis, dual, disc))

        reference = ghost_matrix(scheme, boundary, SCALE, y_axis, shape)
        matrix_free = np.concatenate([p.reshape(size, size), q.reshape(size, size)], axis=1).T
        np.testing.assert_allclose(matrix_free, reference, rtol=0, atol=1e-14)
        np.testing.assert_allclose(hr.gradient_matrix(disc, shape), reference, rtol=0, atol=1e-14)
        np.testing.assert_allclose(div.reshape(2 * size, size), reference, rtol=0, atol=1e-14)

        p_ref, q_ref = ghost_gradient(basis, scheme, boundary, SCALE, y_axis, fill=True)
        np.testing.assert_allclose(pf, p_ref, rtol=0, atol=1e-14)
        np.testing.assert_allclose(qf, q_ref, rtol=0, atol=1e-14)

        h = np.random.default_rng(size).standard_normal(shape)
        np.testing.assert_allclose(
            hr.gradient_matrix(disc, shape) @ h.ravel(),
            np.concatenate([a.ravel() for a in ghost_gradient(h, scheme, boundary, SCALE, y_axis, fill=False)]),
            rtol=0,
            atol=1e-13,
        )


def test_explicit_seed_stencils():
    """A few differences written out by index, as the seed prints them."""
    h = np.random.default_rng(2).standard_normal((5, 6))
    discs = (
        hr.Discretization("centred", "wrap", 4.0, y_axis="up"),
        hr.Discretization("one-sided", "wrap", 2.0, y_axis="up"),
        hr.Discretization("one-sided", "extrapolate", 1.0),
        hr.Discretization("centred", "extrapolate", 1.0),
        hr.Discretization("centred", "duplicate", 1.0),
    )
    slopes = iter([tuple(np.asarray(a) for a in pq) for pq in apply_each(hr.height_gradient, jnp.asarray(h), discs)])
    # Centred wrap, y up (the seed's example): q[row] = σy (h[row-1] - h[row+1]), wrapping.
    p, q = next(slopes)
    np.testing.assert_allclose(q[2], 4 * (h[1] - h[3]), atol=1e-13)
    np.testing.assert_allclose(q[0], 4 * (h[4] - h[1]), atol=1e-13)  # h[-1] is the last row
    np.testing.assert_allclose(q[4], 4 * (h[3] - h[0]), atol=1e-13)
    np.testing.assert_allclose(p[:, 0], 4 * (h[:, 1] - h[:, 5]), atol=1e-13)
    # One-sided wrap, y up: q[row] = σy (h[row-1] - h[row]); the top row wraps to the bottom one.
    p, q = next(slopes)
    np.testing.assert_allclose(q[3], 2 * (h[2] - h[3]), atol=1e-13)
    np.testing.assert_allclose(q[0], 2 * (h[4] - h[0]), atol=1e-13)
    np.testing.assert_allclose(p[:, 5], 2 * (h[:, 0] - h[:, 5]), atol=1e-13)
    # One-sided extrapolate (Eq 7), y down: the last difference repeats the one before it.
    p, q = next(slopes)
    np.testing.assert_allclose(p[:, 5], h[:, 5] - h[:, 4], atol=1e-13)
    np.testing.assert_allclose(q[4], h[4] - h[3], atol=1e-13)
    # Centred extrapolate (Eq 10): one-sided differences at the boundary, 2 (h[1] - h[0]).
    p, q = next(slopes)
    np.testing.assert_allclose(p[:, 0], 2 * (h[:, 1] - h[:, 0]), atol=1e-13)
    np.testing.assert_allclose(p[:, 5], 2 * (h[:, 5] - h[:, 4]), atol=1e-13)
    # Centred duplicate (Eq 9): the boundary copies its neighbour's estimate h[2] - h[0].
    p, q = next(slopes)
    np.testing.assert_allclose(p[:, 0], h[:, 2] - h[:, 0], atol=1e-13)
    np.testing.assert_allclose(q[4], h[4] - h[2], atol=1e-13)


@pytest.mark.parametrize("scheme", SCHEMES)
@pytest.mark.parametrize("y_axis", Y_AXES)
def test_free_boundary(scheme, y_axis):
    """Free: no equation on the boundary rows of `gradient`; the forward model duplicates its
    neighbour, which is the duplicate rule (Eq 7 one-sided, Eq 9 centred)."""
    free = hr.Discretization(scheme, "free", SCALE, y_axis=y_axis)
    dup = hr.Discretization(scheme, "duplicate", SCALE, y_axis=y_axis)
    h = np.random.default_rng(3).standard_normal((6, 7))
    (p, q), forward_free, forward_dup = _free_and_duplicate(jnp.asarray(h), free, dup)
    edge_x = [-1] if scheme == "one-sided" else [0, -1]
    edge_y = edge_x if y_axis == "down" else [-1 - e for e in edge_x]  # rows counted from the top
    assert np.all(np.asarray(p)[:, edge_x] == 0)
    assert np.all(np.asarray(q)[edge_y, :] == 0)
    interior = np.ones(7, bool)
    interior[edge_x] = False
    assert np.all(np.asarray(p)[:, interior] != 0)
    for a, b in zip(forward_free, forward_dup, strict=True):
        np.testing.assert_allclose(a, b, atol=1e-14)


@functools.partial(jax.jit, static_argnums=(1, 2))
def _free_and_duplicate(h, free, dup):
    return gradient(h, free), hr.height_gradient(h, free), hr.height_gradient(h, dup)


def test_divergence_adjointness():
    """<D h, g> = <h, Dᵀ g> on random vectors, under `jax.jit` with the Discretization static."""
    disc = hr.Discretization("centred", "extrapolate", SCALE, y_axis="up")
    rng = np.random.default_rng(4)
    shape = (5, 6)
    h, p, q = (jnp.asarray(rng.standard_normal(shape)) for _ in range(3))

    @functools.partial(jax.jit, static_argnums=3)
    def both_sides(h, p, q, disc):
        gp, gq = gradient(h, disc)
        div = hr.divergence(p, q, disc)
        return jnp.sum(gp * p) + jnp.sum(gq * q), jnp.sum(h * div), div

    lhs, rhs, div = both_sides(h, p, q, disc)
    assert div.shape == shape and div.dtype == jnp.float64
    assert float(lhs) == pytest.approx(float(rhs), rel=1e-12)


def test_lineax_operator():
    scheme, boundary = "centred", "free"
    disc = hr.Discretization(scheme, boundary, SCALE, y_axis="up")
    shape = (4, 5)
    op = hr.gradient_operator(disc, shape, dtype=jnp.float64)
    h = np.random.default_rng(5).standard_normal(shape)
    (p, q), matrix = jax.jit(lambda x: (op.mv(x), op.as_matrix()))(jnp.asarray(h))
    p_ref, q_ref = ghost_gradient(h, scheme, boundary, SCALE, "up", fill=False)
    np.testing.assert_allclose(p, p_ref, atol=1e-13)
    np.testing.assert_allclose(q, q_ref, atol=1e-13)
    np.testing.assert_allclose(matrix, ghost_matrix(scheme, boundary, SCALE, "up", shape), atol=1e-14)
    assert op.in_structure().dtype == jnp.float64


def test_batched_gradient_matches_loop():
    disc = hr.Discretization("centred", "extrapolate", SCALE)
    h = np.random.default_rng(6).standard_normal((3, 5, 6))
    p, q = jax.jit(hr.height_gradient, static_argnums=1)(h, disc)
    for k in range(3):
        p_ref, q_ref = ghost_gradient(h[k], "centred", "extrapolate", SCALE, "down", fill=True)
        np.testing.assert_allclose(p[k], p_ref, atol=1e-13)
        np.testing.assert_allclose(q[k], q_ref, atol=1e-13)


@pytest.mark.parametrize("scheme, boundary, y_axis", CASES)
def test_right_hand_side_from_normals_matches_dense_transpose(scheme, boundary, y_axis):
    """``Dᵀ g`` computed from the normals window by window (the transform solvers' right-hand
    side) equals the reference matrix's transpose applied to the slopes ``g`` decoded with
    numpy, on a batch of two maps."""
    disc = hr.Discretization(scheme, boundary, SCALE, left_handed=True, y_axis=y_axis)
    rng = np.random.default_rng(11)
    for shape in shapes_for(scheme):
        h = rng.standard_normal((2, *shape))
        normals = np.stack([reference_normals(x, scheme, boundary, SCALE, y_axis, True) for x in h])
        p_ref, q_ref = normals[..., 0] / normals[..., 2], normals[..., 1] / normals[..., 2]
        problem = Problem.outline((2, *shape), jnp.float64, disc, normals=jnp.asarray(normals))
        rhs = np.asarray(jax.jit(lambda pr: pr.slope_divergence())(problem))
        reference = ghost_matrix(scheme, boundary, SCALE, y_axis, shape)
        for k in range(2):
            expected = reference.T @ np.concatenate([p_ref[k].ravel(), q_ref[k].ravel()])
            np.testing.assert_allclose(rhs[k].ravel(), expected, rtol=0, atol=1e-12)


@functools.partial(jax.jit, static_argnums=(2,))
def _divergences_of_codes(truncated, rounded, disc):
    """The right-hand side from each rounding's codes, decoded where read: one compilation."""
    return tuple(
        Problem.outline(
            codes.shape,
            jnp.float64,
            disc,
            quantization_step=2 / 255,
            normals=codes,
            decode=functools.partial(decode_codes, bits=8, rounding=rounding),
        ).slope_divergence()
        for codes, rounding in ((truncated, "truncate"), (rounded, "round"))
    )


@pytest.mark.parametrize("scheme, boundary, y_axis", CASES)
def test_right_hand_side_from_codes_matches_dense_transpose(scheme, boundary, y_axis):
    """From 8-bit codes, each window decoded where it is read: the reference matrix's transpose
    applied to the slopes of the codes decoded with numpy (bin centres for truncation), for both
    roundings."""
    disc = hr.Discretization(scheme, boundary, SCALE, left_handed=True, y_axis=y_axis)
    rng = np.random.default_rng(13)
    for shape in shapes_for(scheme):
        normals = reference_normals(rng.standard_normal(shape), scheme, boundary, SCALE, y_axis, True)
        truncated = np.floor(127.5 * (normals + 1))
        rounded = np.round(255 * (normals + 1) / 2)
        decodings = (np.minimum((truncated + 0.5) / 127.5 - 1, 1), rounded / 255 * 2 - 1)
        codes = (jnp.asarray(truncated.astype(np.uint8)), jnp.asarray(rounded.astype(np.uint8)))
        reference = ghost_matrix(scheme, boundary, SCALE, y_axis, shape)
        for rhs, decoded in zip(_divergences_of_codes(*codes, disc), decodings, strict=True):
            p_ref, q_ref = decoded[..., 0] / decoded[..., 2], decoded[..., 1] / decoded[..., 2]
            expected = reference.T @ np.concatenate([p_ref.ravel(), q_ref.ravel()])
            np.testing.assert_allclose(np.asarray(rhs).ravel(), expected, rtol=0, atol=1e-12)


# Compiled whole, once per shape and rule, rather than one operation at a time.
@functools.partial(jax.jit, static_argnums=(4,))
def _divergence_jvp(p, q, dp, dq, disc):
    return jax.jvp(lambda a, b: hr.divergence(a, b, disc), (p, q), (dp, dq))


@functools.partial(jax.jit, static_argnums=(3,))
def _divergence_vjp(p, q, cotangent, disc):
    return jax.vjp(lambda a, b: hr.divergence(a, b, disc), p, q)[1](cotangent)


@pytest.mark.parametrize("scheme, boundary, y_axis", CASES)
def test_divergence_derivatives_match_dense_matrix(scheme, boundary, y_axis):
    """The divergence's tangent rule and its transpose (reverse mode) are ``Dᵀ`` and ``D`` of
    the reference matrix."""
    disc = hr.Discretization(scheme, boundary, SCALE, y_axis=y_axis)
    rng = np.random.default_rng(12)
    for shape in shapes_for(scheme):
        p, q, dp, dq = (jnp.asarray(rng.standard_normal(shape)) for _ in range(4))
        cotangent = rng.standard_normal(shape)
        reference = ghost_matrix(scheme, boundary, SCALE, y_axis, shape)

        _, tangent = _divergence_jvp(p, q, dp, dq, disc)
        expected = reference.T @ np.concatenate([np.ravel(dp), np.ravel(dq)])
        np.testing.assert_allclose(np.ravel(tangent), expected, rtol=0, atol=1e-12)

        gp, gq = _divergence_vjp(p, q, jnp.asarray(cotangent), disc)
        expected = reference @ cotangent.ravel()
        np.testing.assert_allclose(np.concatenate([np.ravel(gp), np.ravel(gq)]), expected, rtol=0, atol=1e-12)


def _weighted(a, b, u, v, disc):
    return hr.divergence(a, b, disc, weights=(u, v))


@functools.partial(jax.jit, static_argnums=(6,))
def _weighted_forms(p, q, wp, wq, tangents, cotangent, disc):
    """The divergence with both weights, either one, its tangent and its pullback: one
    compilation per rule and shape gives all five."""
    plain = tuple(hr.divergence(p, q, disc, weights=w) for w in ((wp, wq), (wp, None), (None, wq)))
    _, tangent = jax.jvp(lambda *args: _weighted(*args, disc), (p, q, wp, wq), tangents)
    pullback = jax.vjp(lambda *args: _weighted(*args, disc), p, q, wp, wq)[1](cotangent)
    return plain, tangent, pullback


@pytest.mark.parametrize("scheme, boundary, y_axis", CASES)
def test_weighted_divergence_matches_dense_matrix(scheme, boundary, y_axis):
    """``divergence(p, q, weights=(wp, wq))`` is ``Dᵀ (wp p, wq q)`` of the reference matrix, with
    either weight absent; its tangent in all four arrays and its pullback match the same matrix."""
    disc = hr.Discretization(scheme, boundary, SCALE, y_axis=y_axis)
    rng = np.random.default_rng(13)
    for shape in shapes_for(scheme):
        p, q, wp, wq, dp, dq, dwp, dwq = (jnp.asarray(rng.standard_normal(shape)) for _ in range(8))
        reference = ghost_matrix(scheme, boundary, SCALE, y_axis, shape)

        def transpose_of(a, b, reference=reference, shape=shape):
            return (reference.T @ np.concatenate([np.ravel(a), np.ravel(b)])).reshape(shape)

        cotangent = rng.standard_normal(shape)
        plain, tangent, (gp, gq, gwp, gwq) = _weighted_forms(
            p, q, wp, wq, (dp, dq, dwp, dwq), jnp.asarray(cotangent), disc
        )
        for got, weights in zip(plain, ((wp, wq), (wp, None), (None, wq)), strict=True):
            ones = [np.ones(shape) if w is None else np.asarray(w) for w in weights]
            np.testing.assert_allclose(got, transpose_of(ones[0] * p, ones[1] * q), rtol=0, atol=1e-12)

        expected = transpose_of(dwp * p + wp * dp, dwq * q + wq * dq)
        np.testing.assert_allclose(tangent, expected, rtol=0, atol=1e-12)

        dual = (reference @ cotangent.ravel()).reshape(2, *shape)
        np.testing.assert_allclose(gp, wp * dual[0], rtol=0, atol=1e-12)
        np.testing.assert_allclose(gq, wq * dual[1], rtol=0, atol=1e-12)
        np.testing.assert_allclose(gwp, p * dual[0], rtol=0, atol=1e-12)
        np.testing.assert_allclose(gwq, q * dual[1], rtol=0, atol=1e-12)
