"""The exact telescoping inverse (Section 3) for every scheme and boundary rule, and the method
that applies it.

The seed integrates each row from its first samples by telescoping sums (Eq 12, 15, 17, 19, 21,
23) and starts each row from the row before by y differences (Eq 14). Here both sums run along the
spanning forests of `_stencil.forest_1d`, which reproduce the seed's order; the left-over equations
of each row and column are the consistency conditions (Eq 13, 16, 18, 20, 22, 24). Path sums are
computed by pointer jumping: ``log2(n)`` vectorized gathers instead of a sequential loop, so the
inverse is fast, jit-able and differentiable.
"""

from __future__ import annotations

import functools
from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np

from .._discretization import GRAPH_SCHEMES, Discretization
from .._gradient import axis_stencils, y_frame
from .._null_space import null_space
from .._problem import Problem
from .._solution import AbstractMethod, Reconstruction
from .._stencil import Stencil1D, forest_1d
from ._common import finish, refuse_boundary_heights, refuse_prior


class Telescoping(AbstractMethod):
    """The exact inverse of Section 3: telescoping sums along rows and columns.

    Exact on noise-free maps for every scheme and boundary rule; on quantized maps the noise
    accumulates along each sum as a random walk. The free constants are the heights at the root
    pixels: given, or chosen as the seed does (``h00``, default 0, then the one-sided rule of
    Section 3.2). Needs every pixel, so no mask and no weights.
    """

    h00: float = 0.0
    name: ClassVar[str] = "telescoping"

    def check(self, problem: Problem) -> None:
        refuse_boundary_heights(problem, self.name)
        refuse_prior(problem, self.name)
        if problem.disc.scheme not in GRAPH_SCHEMES:
            works = "'fft' or 'cg'" if problem.disc.boundary == "wrap" else "'cg'"
            raise ValueError(
                f"method 'telescoping' is defined only for one-sided and centred differences, not "
                f"scheme={problem.disc.scheme!r}: its slopes are no differences of two heights to "
                f"sum along a row. Use method={works} (or 'auto') for least squares."
            )
        if problem.mask is not None or problem.weights_p is not None:
            raise ValueError(
                "Telescoping integrates every row and column, so it takes no mask or weights. "
                "Use method='cg' for masked or weighted maps."
            )

    def solve(self, problem: Problem) -> Reconstruction:
        h, constants, row_res, col_res = telescope(problem.p, problem.q, problem.disc, problem.free_constants, self.h00)
        gauge = f"h00 = {self.h00:g}; other constants by the seed's one-sided rule (Section 3.2)"
        return finish(
            h,
            problem,
            method=self.name,
            gauge=gauge,
            free_constants=constants,
            row_residuals=row_res,
            column_residuals=col_res,
        )


@functools.lru_cache(maxsize=128)
def _jump_table(scheme: str, boundary: str, n: int) -> tuple[np.ndarray, ...]:
    """The ancestor index arrays for each pointer-jumping round."""
    ancestor = forest_1d(scheme, boundary, n).parent.copy()
    rounds = []
    while np.any(ancestor != ancestor[ancestor]):  # some ancestor is not yet a root
        rounds.append(ancestor.copy())
        ancestor = ancestor[ancestor]
    return tuple(rounds)


def _path_sums(d: jax.Array, st: Stencil1D, scheme: str, boundary: str) -> jax.Array:
    """Heights along the last axis relative to each component's root, from raw differences `d`.

    ``h[k] - h[root(k)]``: the telescoping sum over the forest path from the root to ``k``.
    """
    n = st.n
    forest = forest_1d(scheme, boundary, n)
    is_child = forest.edge >= 0
    edge = np.where(is_child, forest.edge, 0)
    factor = np.where(is_child, forest.sign / st.coef[edge], 0.0)
    # Static indices are int32 whatever jax_enable_x64 says, so compiled programs never mix widths.
    total = d[..., edge.astype(np.int32)] * jnp.asarray(factor, dtype=d.dtype)
    for ancestor in _jump_table(scheme, boundary, n):
        total = total + total[..., ancestor.astype(np.int32)]
    return total


def _cycle_residuals(d: jax.Array, h: jax.Array, st: Stencil1D, cycles: np.ndarray) -> jax.Array:
    """``d[e] - coef[e] (h[plus[e]] - h[minus[e]])`` for the equations outside the forest."""
    coef = jnp.asarray(st.coef[cycles], dtype=d.dtype)
    cycles, plus, minus = (a.astype(np.int32) for a in (cycles, st.plus[cycles], st.minus[cycles]))
    return d[..., cycles] - coef * (h[..., plus] - h[..., minus])


def seed_constants(a: jax.Array, b: jax.Array, roots: tuple[tuple[int, int], ...], h00) -> jax.Array:
    """The seed's choice of the free constants (end of Section 3.2), in the y-down frame.

    ``h00`` is given; the others treat the normals at the corner as one-sided:
    ``h10 = h00 + A00``, ``h01 = h00 + B00`` and
    ``h11 = h00 + (A00 + A01 + B00 + B10)/2`` (seed indices ``h_{i,j}``, ``i`` the column).
    `a`, `b` are the raw differences indexed ``[row, column]``.
    """
    rules = {
        (0, 0): lambda: h00,
        (0, 1): lambda: h00 + a[0, 0],
        (1, 0): lambda: h00 + b[0, 0],
        (1, 1): lambda: h00 + (a[0, 0] + a[1, 0] + b[0, 0] + b[0, 1]) / 2,
    }
    return jnp.stack([jnp.asarray(rules[r](), dtype=a.dtype) for r in roots])


def telescope(
    p: jax.Array,
    q: jax.Array,
    disc: Discretization,
    constants: jax.Array | None = None,
    h00=0.0,
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """Integrate slopes ``(p, q)`` exactly along the telescoping forests.

    `constants` are the heights at `null_space(disc, shape).root_pixels`; if None they follow the
    seed (``h00`` then `seed_constants`). Returns ``(height, constants, row_residuals,
    column_residuals)``: ``row_residuals[r, k]`` is the k-th consistency condition of image row
    ``r`` and ``column_residuals[k, c]`` that of column ``c``, in height units (the seed's ``A``,
    ``B``). Zero residuals on exact data.
    """
    shape = p.shape[-2:]
    st_x, st_y = axis_stencils(disc, shape)
    height, width = shape
    sx, sy = disc.scale
    a = y_frame(disc, p / sx)
    b = y_frame(disc, q / sy)  # y-down frame from here on
    forest_x = forest_1d(disc.scheme, disc.boundary, width)
    forest_y = forest_1d(disc.scheme, disc.boundary, height)

    off_x = _path_sums(a, st_x, disc.scheme, disc.boundary)
    off_y = jnp.swapaxes(_path_sums(jnp.swapaxes(b, -1, -2), st_y, disc.scheme, disc.boundary), -1, -2)

    roots_y, roots_x = forest_y.roots, forest_x.roots
    frame_roots = tuple((int(ry), int(rx)) for ry in roots_y for rx in roots_x)
    if constants is None:
        constants = seed_constants(a, b, frame_roots, h00)
    else:
        # The user's constants are given at image pixels; reorder them into the y-down frame.
        image_roots = null_space(disc, shape).root_pixels
        to_frame = {(_frame_row(disc, height, r), c): k for k, (r, c) in enumerate(image_roots)}
        constants = jnp.stack([constants[..., to_frame[rc]] for rc in frame_roots], axis=-1)

    root_x_of = np.asarray(roots_x)[_labels(forest_x, width)]
    root_y_of = _labels(forest_y, height)
    table = constants.reshape((*constants.shape[:-1], len(roots_y), len(roots_x)))
    base = table[..., root_y_of[:, None], _labels(forest_x, width)[None, :]]
    h = base + off_y[..., :, root_x_of] + off_x

    row_res = _cycle_residuals(a, h, st_x, forest_x.cycles)
    col_res = jnp.swapaxes(
        _cycle_residuals(jnp.swapaxes(b, -1, -2), jnp.swapaxes(off_y, -1, -2), st_y, forest_y.cycles),
        -1,
        -2,
    )
    # Back to image rows.
    h = y_frame(disc, h)
    row_res = y_frame(disc, row_res)
    image_order = [frame_roots.index((_frame_row(disc, height, r), c)) for r, c in null_space(disc, shape).root_pixels]
    constants = constants[..., np.asarray(image_order)]
    return h, constants, row_res, col_res


def _frame_row(disc: Discretization, height: int, row: int) -> int:
    """Image row `row` in the frame where y grows with the row index (see `y_frame`)."""
    return height - 1 - row if disc.y_up else row


def _labels(forest, n: int) -> np.ndarray:
    """The index (into `forest.roots`) of each sample's root."""
    root = np.arange(n)
    while np.any(forest.parent[root] != root):
        root = forest.parent[root]
    return np.searchsorted(forest.roots, root)
