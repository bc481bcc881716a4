"""What every reconstruction method returns, the interface methods implement, and what is
measured of a result against its problem: the gradient residual and the checkerboard offsets."""

from __future__ import annotations

import abc
from typing import Any, ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._arrays import ColumnResiduals, Constants, Count, Flag, Height, RowResiduals, Scalar
from ._discretization import GRAPH_SCHEMES
from ._forward import slopes_of_normals
from ._gradient import apply_1d, gradient, image_stencils, valid_mask
from ._least_curvature import completes_by_curvature, least_curvature_shift
from ._null_space import (
    component_regions,
    component_sums,
    graph_null_space,
    objective_components,
    product_null_space,
)
from ._problem import Problem


class Reconstruction(eqx.Module):
    """A reconstructed height field and what is known about it.

    A pytree, so it can be returned from `jax.jit` and `jax.vmap`; `method`, `gauge` and
    `root_pixels` are static.

    - `height`: the heights, shape ``(..., H, W)``.
    - `free_constants`: the heights at `root_pixels`, one per free constant of the discretization
      (the null space of its gradient, see `null_space`), as the method fixed them.
    - `root_pixels`: the ``(row, column)`` of each free constant. With heights given on the boundary
      (`boundary_heights`) there is none: `free_constants` has length 0, `root_pixels` is ``()``
      and `checkerboard` and `checkerboard_limit` are 0.
    - `gauge`: how the free constants were fixed, in words.
    - `row_residuals`, `column_residuals`: the consistency conditions of each image row, shape
      ``(..., H, k)``, and of each column, shape ``(..., k, W)`` (Eq 13, 16, 18, 20, 22, 24 and their
      analogues), in height units; `None` for methods that do not telescope.
    - `gradient_residual`: root-mean-square of ``D h - g`` over the equations, in slope units;
      `None` unless asked for (``reconstruct(..., residual=True)``): it costs one more pass over
      the map, a third of an FFT solve's time.
    - `converged`, `iterations`, `solver_residual`: the state of an iterative solve (direct methods
      report `True`, 0 and 0).
    - `checkerboard`: the root-mean-square offset of the gradient's null-space components from
      their region's mean — for centred differences, the parity classes (Section 3.2's
      checkerboards), which the slopes cannot see; 0 where the null space is the mean alone.
      Under a mask or a rule that does not wrap around, where the classes' means differ on a
      true surface, the offset from the least-curvature choice (`checkerboard_offsets`).
    - `checkerboard_limit`: the largest such offset the map's slopes can justify,
      ``mean |p| / σx + mean |q| / σy``: neighbouring parity classes of a height field differ
      by at most a one-pixel step on average, about half the centred difference. A larger
      `checkerboard` is not the map's height (see `heightrecon.CheckerboardWarning`).
    - `method`: the name of the method that produced it.
    - `reencoded`: the fraction of the map's pixels whose codes the normal map of `height`
      reproduces exactly (re-encoded by the map's own rule); `None` for methods that do not
      measure it (only `Consistent` does).
    """

    height: Height
    free_constants: Constants
    gradient_residual: Scalar | None
    row_residuals: RowResiduals | None
    column_residuals: ColumnResiduals | None
    converged: Flag
    iterations: Count
    solver_residual: Scalar
    checkerboard: Scalar
    checkerboard_limit: Scalar
    method: str = eqx.field(static=True)
    gauge: str = eqx.field(static=True)
    root_pixels: tuple[tuple[int, int], ...] = eqx.field(static=True)
    reencoded: Scalar | None = None

    @property
    def max_consistency_residual(self) -> jax.Array | None:
        """The largest consistency residual over all rows and columns."""
        if self.row_residuals is None or self.column_residuals is None:
            return None
        parts = [jnp.max(jnp.abs(r), initial=0.0) for r in (self.row_residuals, self.column_residuals)]
        return jnp.maximum(*parts)


class AbstractMethod(eqx.Module):
    """A way to turn slopes into heights. Subclasses are small immutable configuration objects."""

    name: ClassVar[str]  # each method's name in `heightrecon.METHODS`
    #: Reads the slope at both pixels of each difference (as samples at the pixels), not only
    #: at the one the rule assigns it to.
    reads_both_samples: ClassVar[bool] = False
    #: Reads the map's codes (its quantization cells), not only the slopes they decode to.
    reads_codes: ClassVar[bool] = False
    #: Every height depends on every slope of the inner pixels (a transform solve), so that one
    #: non-finite slope makes every height non-finite: `reconstruct` then checks its input by
    #: reading one height and the map's edge.
    spreads_every_slope: ClassVar[bool] = False
    #: `solve` ends with stages that few maps need (`Consistent`'s last pass and its single-height
    #: moves). An eager call then runs `first_stage`, and `next_stage` only while the last state
    #: asks for it, so that the other maps neither compile nor run them.
    staged: ClassVar[bool] = False

    @property
    def solves_from_divergence(self) -> bool:
        """Reads the slopes only through ``Dᵀ (p, q)`` (`Problem.slope_divergence`), so that a
        first pass may compute it and free the map before the solve."""
        return False

    @abc.abstractmethod
    def solve(self, problem: Problem) -> Reconstruction:
        """Reconstruct the heights of `problem`."""

    def check(self, problem: Problem) -> None:
        """Raise `ValueError` if this method cannot solve `problem` (wrong rule, mask, weights)."""

    def first_stage(self, problem: Problem) -> tuple[Reconstruction, Any]:
        """A `staged` method's solve without its later stages: the result, and the state that
        `next_stage` starts from, with a flag ``wants_pass`` that says whether one has work."""
        raise NotImplementedError(f"{type(self).__name__} is not staged")

    def next_stage(self, problem: Problem, stage: Any) -> tuple[Reconstruction, Any]:
        """The result after the stage that follows the state `stage`, and the state after it
        (``wants_pass`` False after the last); each stage is its own compiled program."""
        raise NotImplementedError(f"{type(self).__name__} is not staged")


class NotConvergedError(ValueError):
    """An iterative solve stopped before meeting its tolerance."""


class CheckerboardWarning(UserWarning):
    """A reconstruction carries more energy in the centred checkerboard modes than the map's
    slopes can justify: an artefact of the solve, not the map's height."""


def checkerboard_offsets(
    h: jax.Array, problem: Problem, phase_sums: jax.Array | None = None
) -> tuple[jax.Array, jax.Array]:
    """`Reconstruction.checkerboard` and `Reconstruction.checkerboard_limit` of `h`.

    Each null-space component of the gradient lies in one region of the objective, so the
    offsets come from the component sums alone (one reduction over the grid): component ``k`` of
    ``n_k`` pixels and mean ``m_k`` in region ``r`` contributes ``n_k (m_k − M_r)²``. An unmasked
    wrap-around solve by FFT passes the sums of `h` over its parity classes (`phase_sums`, read off
    its spectrum), and the grid is not read.

    Where the curvature chooses the centred offsets (`completes_by_curvature`: a mask, or a rule
    that does not wrap around), component ``k`` contributes ``n_k c_k²`` instead, ``c`` the shift
    to the least-curvature offsets (`least_curvature_shift`). Under wrap-around without a mask the
    two are the same; elsewhere the classes' means differ on a true surface (by half a pixel's
    rise on a plane, and by whole blocks' on a mask whose gaps split the classes), which the
    slopes and the surface's smoothness account for, and a regularized solve's offsets are its
    least curved ones, up to what the solve left unresolved: that is what this measures.
    """
    disc, shape = problem.disc, problem.shape
    mask = None if problem.mask is None else problem.mask.array
    if disc.scheme not in GRAPH_SCHEMES and mask is None:
        return _product_offsets(h, problem)
    zero = jnp.zeros(h.shape[:-2], h.dtype)
    if completes_by_curvature(disc, shape, mask):
        labels, count = objective_components(disc, shape, mask, 0.0)
        regions, region_count = objective_components(disc, shape, mask, 1.0)
        sizes = component_regions(labels, count, regions, region_count)[0]
        shift = least_curvature_shift(h, disc, shape, mask)
        energy = jnp.sum(jnp.asarray(sizes, h.dtype) * shift**2, axis=-1) / int(sizes.sum())
        return jnp.sqrt(energy), mean_slope_steps(problem, mask).astype(h.dtype)
    if mask is not None and disc.scheme not in GRAPH_SCHEMES:
        # A mask leaves no closed form of a smoothed operator's null space, but its four parity
        # classes in each region are in it, as for centred differences.
        region_labels, region_count = objective_components(disc, shape, mask, 1.0)
        rows, cols = np.indices(shape)
        null_labels = np.where(mask, 4 * region_labels + 2 * (rows % 2) + cols % 2, -1)
        present, null_labels[mask] = np.unique(null_labels[mask], return_inverse=True)
        sizes, region_of, region_sizes = component_regions(null_labels, present.size, region_labels, region_count)
        sums = component_sums(h, null_labels, present.size)
    elif mask is None:  # one region, whatever the gauge of an unmasked wrap-around rule takes
        ns = graph_null_space(disc, shape)  # sums from its two factors: no image of labels
        if ns.dimension == 1:
            return zero, zero
        sizes, sums = ns.sizes(), (ns.sums(h) if phase_sums is None else ns.sums_of_phases(phase_sums))
        region_of, region_sizes, region_count = np.zeros(ns.dimension, int), np.asarray([sizes.sum()], np.float64), 1
    else:
        null_labels, null_count = objective_components(disc, shape, mask, 0.0)
        region_labels, region_count = objective_components(disc, shape, mask, 1.0)
        if null_count == region_count:
            return zero, zero
        sizes, region_of, region_sizes = component_regions(null_labels, null_count, region_labels, region_count)
        sums = component_sums(h, null_labels, null_count)
    region_sums = jnp.zeros((*h.shape[:-2], region_count), h.dtype).at[..., region_of].add(sums)
    offsets = sums / sizes - (region_sums / region_sizes)[..., region_of]
    energy = jnp.sum(jnp.asarray(sizes, h.dtype) * offsets**2, axis=-1) / int(sizes.sum())
    return jnp.sqrt(energy), mean_slope_steps(problem, mask).astype(h.dtype)


#: Equations the checkerboard limit averages over on larger plain maps. A mean of ``|slope|``
#: that sets a warning's threshold needs a sample, not a pass over the map (which costs a fifth of
#: an FFT solve at 2048²). Over 65536 draws its standard error is 1 % of the map's mean where
#: ``|slope|`` varies with a coefficient of variation of 2.5; they take 1 ms at 2048², where four
#: times as many took 5.
LIMIT_SAMPLE = 1 << 16


def mean_slope_steps(problem: Problem, mask) -> jax.Array:
    """`Reconstruction.checkerboard_limit`: ``mean |p| / σx + mean |q| / σy`` over the equations;
    on plain maps of more than `LIMIT_SAMPLE` pixels, over the equations of a sample of that many
    pixels drawn at random (`_sampled_slope_steps`); or as a first pass computed it."""
    if problem.slope_steps is not None:
        return problem.slope_steps
    height, width = problem.shape
    if _plain(problem) and problem.normals is not None and height * width > LIMIT_SAMPLE:
        return _sampled_slope_steps(problem)
    if _plain(problem):
        sx, sy = problem.disc.scale
        (_, abs_p, count_p), (_, abs_q, count_q) = _equation_sums(None, problem)
        return abs_p / (sx * max(count_p, 1)) + abs_q / (sy * max(count_q, 1))
    valid_p, valid_q = valid_mask(problem.disc, problem.shape, mask)
    sx, sy = problem.disc.scale
    steps = [
        jnp.sum(jnp.where(valid, jnp.abs(slope), 0), axis=(-2, -1)) / (s * max(int(valid.sum()), 1))
        for slope, valid, s in ((problem.p, valid_p, sx), (problem.q, valid_q, sy))
    ]
    return steps[0] + steps[1]


def _sampled_slope_steps(problem: Problem) -> jax.Array:
    """`mean_slope_steps` over `LIMIT_SAMPLE` pixels drawn at random (with replacement, the same pixels
    for every map of a shape): each equation's ``|slope|`` an unbiased draw of the map's mean. Whole
    rows, or every k-th pixel, would alias with a texture whose edges run along rows (the mortar
    lines of bricks)."""
    assert problem.normals is not None
    disc, (height, width) = problem.disc, problem.shape
    st_x, st_y = image_stencils(disc, problem.shape)
    # In memory order, the draws are read in one sweep of the map (the mean is the same).
    pixels = np.sort(np.random.default_rng(0).integers(0, height * width, size=LIMIT_SAMPLE))
    rows, cols = np.divmod(pixels, width)
    flat = problem.normals.reshape((*problem.normals.shape[:-3], height * width, problem.normals.shape[-1]))
    stored = jnp.take(flat, jnp.asarray(pixels, jnp.int32), axis=-2)
    p, q = slopes_of_normals(stored if problem.decode is None else problem.decode(stored), disc)
    valid_p, valid_q = np.asarray(st_x.valid)[cols], np.asarray(st_y.valid)[rows]
    sx, sy = disc.scale
    abs_p = jnp.sum(jnp.where(valid_p, jnp.abs(p), 0), axis=-1)
    abs_q = jnp.sum(jnp.where(valid_q, jnp.abs(q), 0), axis=-1)
    return abs_p / (sx * max(int(valid_p.sum()), 1)) + abs_q / (sy * max(int(valid_q.sum()), 1))


def _product_offsets(h: jax.Array, problem: Problem) -> tuple[jax.Array, jax.Array]:
    """`checkerboard_offsets` of the operators other tools use (no mask): the root-mean-square
    of the projection of `h` on the gradient's null space less its mean, from the coordinates of
    that projection (``‖P h‖² − N mean²``, the constant being one of the modes)."""
    ns = product_null_space(problem.disc, problem.shape)
    size = problem.shape[0] * problem.shape[1]
    mean = jnp.mean(h, axis=(-2, -1))
    energy = jnp.maximum(ns.projection_energy(h) - size * mean**2, 0) / size
    return jnp.sqrt(energy), mean_slope_steps(problem, None).astype(h.dtype)


def _plain(problem: Problem) -> bool:
    """The seed's schemes on the whole grid with equal weights: every equation of a row counts."""
    return problem.disc.scheme in GRAPH_SCHEMES and problem.mask is None and problem.weights_p is None


def _equation_sums(h: jax.Array | None, problem: Problem) -> tuple[tuple, tuple]:
    """Per axis, over the equations of a `_plain` problem: ``(Σ (D h − g)², Σ |g|, count)``
    (the first 0 without `h`). Which rows of an axis have equations is a vector along it, not an
    ``(H, W)`` mask. From the map itself where the problem holds it (`_row_block_sums`); else each
    sum reduces a whole-grid array (a reduction over shifted slices would store each slice first)."""
    st_x, st_y = image_stencils(problem.disc, problem.shape)
    if problem.normals is not None:
        return _row_block_sums(h, problem)
    slopes = (problem.p, problem.q) if h is None else gradient(h, problem.disc)
    sums = []
    for st, slope, fitted, rows in ((st_x, problem.p, slopes[0], (1, -1)), (st_y, problem.q, slopes[1], (-1, 1))):
        other = problem.shape[0] if rows == (1, -1) else problem.shape[1]
        valid = jnp.asarray(st.valid).reshape(rows)
        square = 0.0 if h is None else jnp.sum(jnp.where(valid, fitted - slope, 0) ** 2, axis=(-2, -1))
        absolute = jnp.sum(jnp.where(valid, jnp.abs(slope), 0), axis=(-2, -1))
        sums.append((square, absolute, int(st.valid.sum()) * other))
    return sums[0], sums[1]


#: Pixels per block of rows in `_row_block_sums`: large enough that each step keeps both cores
#: busy, small enough that its temporaries are a sliver of the map.
BLOCK_PIXELS = 1 << 18


def _row_block_sums(h: jax.Array | None, problem: Problem) -> tuple[tuple, tuple]:
    """`_equation_sums` from the stored map (`Problem.normals`, decoded by `Problem.decode`), a
    block of rows at a time: each block decodes its slopes, takes the differences of `h` that its
    equations read (the y table's rows ``plus`` and ``minus``, whatever the boundary rule) and adds
    its sums. No slope or difference grid of the whole map is formed: the measures cost a block's
    temporaries, not four maps'."""
    assert problem.normals is not None
    disc, (height, width) = problem.disc, problem.shape
    st_x, st_y = image_stencils(disc, problem.shape)
    sx, sy = disc.scale
    block = max(1, min(height, BLOCK_PIXELS // max(width, 1)))
    count = -(-height // block)
    last = height - 1

    def padded(values, fill):
        return jnp.asarray(np.concatenate([values, np.full(count * block - height, fill, values.dtype)]))

    rows_ok = padded(np.ones(height, bool), False)
    y_valid = padded(np.asarray(st_y.valid), False)
    y_plus, y_minus = padded(np.asarray(st_y.plus), last), padded(np.asarray(st_y.minus), last)
    y_coef = padded(np.asarray(st_y.coef, np.float64), 0.0)
    x_valid = jnp.asarray(st_x.valid)
    normals, decode = problem.normals, problem.decode
    dtype = problem.p.dtype
    batch = normals.shape[:-3]

    def step(k, totals):
        start = k * block
        rows = jnp.minimum(jax.lax.dynamic_slice_in_dim(jnp.arange(count * block), start, block), last)
        ok = jax.lax.dynamic_slice_in_dim(rows_ok, start, block)[:, None]
        stored = jnp.take(normals, rows, axis=-3)
        p, q = slopes_of_normals(stored if decode is None else decode(stored), disc)
        valid_x = ok & x_valid[None, :]
        valid_y = ok & jax.lax.dynamic_slice_in_dim(y_valid, start, block)[:, None]
        abs_p = jnp.sum(jnp.where(valid_x, jnp.abs(p), 0), axis=(-2, -1))
        abs_q = jnp.sum(jnp.where(valid_y, jnp.abs(q), 0), axis=(-2, -1))
        if h is None:
            return totals[0], totals[1], totals[2] + abs_p, totals[3] + abs_q
        h_rows = jnp.take(h, rows, axis=-2)
        fitted_p = sx * apply_1d(st_x, h_rows, axis=-1)
        plus = jnp.take(h, jax.lax.dynamic_slice_in_dim(y_plus, start, block), axis=-2)
        minus = jnp.take(h, jax.lax.dynamic_slice_in_dim(y_minus, start, block), axis=-2)
        coef = jax.lax.dynamic_slice_in_dim(y_coef, start, block).astype(dtype)[:, None]
        fitted_q = sy * coef * (plus - minus)
        square_p = jnp.sum(jnp.where(valid_x, fitted_p - p, 0) ** 2, axis=(-2, -1))
        square_q = jnp.sum(jnp.where(valid_y, fitted_q - q, 0) ** 2, axis=(-2, -1))
        return totals[0] + square_p, totals[1] + square_q, totals[2] + abs_p, totals[3] + abs_q

    zero = jnp.zeros(batch, dtype)
    square_p, square_q, abs_p, abs_q = jax.lax.fori_loop(0, count, step, (zero, zero, zero, zero))
    count_p, count_q = int(st_x.valid.sum()) * height, int(st_y.valid.sum()) * width
    return (square_p, abs_p, count_p), (square_q, abs_q, count_q)


def gradient_rms(h: jax.Array, problem: Problem) -> jax.Array:
    """Root-mean-square of ``D h - g`` over the weighted equations that count."""
    if _plain(problem):
        (square_p, _, count_p), (square_q, _, count_q) = _equation_sums(h, problem)
        return jnp.sqrt((square_p + square_q) / max(count_p + count_q, 1))
    p, q = gradient(h, problem.disc)
    mask = None if problem.mask is None else problem.mask.array
    valid_p, valid_q = valid_mask(problem.disc, problem.shape, mask)
    # Sums over constant masks are computed here, not in the compiled graph, which would fold them.
    wp = jnp.asarray(valid_p, p.dtype)
    wq = jnp.asarray(valid_q, q.dtype)
    if problem.weights_p is None or problem.weights_q is None:  # both or neither (`reconstruct`)
        count = int(valid_p.sum() + valid_q.sum())
    else:
        wp, wq = wp * problem.weights_p, wq * problem.weights_q
        count = jnp.maximum(jnp.sum(wp > 0, axis=(-2, -1)) + jnp.sum(wq > 0, axis=(-2, -1)), 1)
    dp = jnp.where(valid_p, p - problem.p, 0)
    dq = jnp.where(valid_q, q - problem.q, 0)
    total = jnp.sum(wp * dp**2, axis=(-2, -1)) + jnp.sum(wq * dq**2, axis=(-2, -1))
    return jnp.sqrt(total / max(count, 1) if isinstance(count, int) else total / count)
