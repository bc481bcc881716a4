"""The discrete gradient of a `Discretization`: one definition, every derived form.

``D h = (p, q)`` with ``p = σx · dx(h)`` and ``q = σy · dy(h)``, the raw differences ``dx``, ``dy``
given by the tables of `_stencil`. From that one table come the matrix-free application (slices for
the interior, a few boundary rows), its exact transpose ``Dᵀ`` (the same table read backwards; a
negative divergence), the divergence of slopes computed window by window (`divergence_of`), the
dense matrix for tests and the lineax operator. The null space of ``D`` is in `_null_space`.

The y table is written for y growing with the row index; `y_frame` maps rows between the image
and that frame, and `image_stencils` gives the tables in the image frame.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np

from ._arrays import Height, Slope
from ._discretization import GRAPH_SCHEMES, Discretization, difference_scheme
from ._slabs import add_rows, pad_along, padded_rows, row_at
from ._stencil import Smoothing1D, Stencil1D, smoothing_1d, spectral_matrix, spectral_symbol, stencil_1d
from ._validate import check_slope_pair


def _boundary_rows(st: Stencil1D, lo: int, hi: int) -> list[int]:
    return [*range(lo), *range(hi, st.n)]


# The run of regular rows is one padded difference of two slices and the boundary rows a small
# update in place at each end: XLA fuses these into a few vectorized loops, where concatenated or
# reversed pieces of the whole array are not.
def apply_1d(st: Stencil1D, x: jax.Array, axis: int, *, fill: bool = False) -> jax.Array:
    """Raw differences of `x` along `axis` by the table `st`.

    Rows without an equation (free boundary) are zero, or with `fill` copy their `fill` row: the
    forward model's duplication of the neighbouring derivative.
    """
    axis = axis % x.ndim
    lo, hi, plus, minus = st.interior()
    run = jax.lax.slice_in_dim(x, lo + plus, hi + plus, axis=axis) - jax.lax.slice_in_dim(
        x, lo + minus, hi + minus, axis=axis
    )
    rows = {}
    for e in _boundary_rows(st, lo, hi):
        source = e if st.valid[e] or not fill else int(st.fill[e])
        if st.valid[source]:
            d = row_at(x, int(st.plus[source]), axis) - row_at(x, int(st.minus[source]), axis)
            # A Python float is weakly typed: the coefficient keeps the dtype of `x`.
            rows[e] = [d if st.coef[source] == 1 else float(st.coef[source]) * d]
    return add_rows(pad_along(run, lo, st.n - hi, axis), rows, axis)


def _transpose_parts(st: Stencil1D, d: jax.Array, axis: int) -> tuple[jax.Array, dict]:
    """The exact transpose of `apply_1d` (without `fill`) along `axis`, in two parts: the run's
    contribution (a whole array) and the boundary rows' (for `add_rows`). Row ``e`` of `d` adds
    ``coef[e] d[e]`` to sample ``plus[e]`` and subtracts it from sample ``minus[e]``."""
    lo, hi, plus, minus = st.interior()
    run = jax.lax.slice_in_dim(d, lo, hi, axis=axis)
    run = pad_along(run, lo + plus, st.n - hi - plus, axis) - pad_along(run, lo + minus, st.n - hi - minus, axis)
    rows = {}
    for e in _boundary_rows(st, lo, hi):
        if st.valid[e]:
            value = row_at(d, e, axis)
            value = value if st.coef[e] == 1 else float(st.coef[e]) * value
            rows.setdefault(int(st.plus[e]), []).append(value)
            rows.setdefault(int(st.minus[e]), []).append(-value)
    return run, rows


# The operators other tools use (issue 16): a centred difference along one axis and a smoothing
# across it (`Smoothing1D`), or the spectral derivative. Their gradient is no graph's incidence
# matrix, so it is applied here as the product of its two 1-D factors, by padded slices.


def smooth_1d(sm: Smoothing1D, x: jax.Array, axis: int, *, fill: bool = False) -> jax.Array:
    """The smoothing `sm` of `x` along `axis`; rows without an equation are zero, or with `fill`
    copy their `fill` row (the forward model on a free boundary)."""
    axis = axis % x.ndim
    b, a, _ = sm.taps
    zero = jnp.zeros_like(row_at(x, 0, axis))
    ghosts = [sum((c * row_at(x, k, axis) for k, c in rule), zero) for rule in (sm.low, sm.high)]
    padded = jnp.concatenate([ghosts[0], x, ghosts[1]], axis=axis)
    n = sm.n
    out = (
        b * jax.lax.slice_in_dim(padded, 0, n, axis=axis)
        + a * x
        + b * jax.lax.slice_in_dim(padded, 2, n + 2, axis=axis)
    )
    if sm.valid.all():
        return out
    if fill:
        return jnp.take(out, jnp.asarray(sm.fill, jnp.int32), axis=axis)
    shape = [1] * x.ndim
    shape[axis] = n
    return jnp.where(sm.valid.reshape(shape), out, 0)


def smooth_1d_transpose(sm: Smoothing1D, d: jax.Array, axis: int) -> jax.Array:
    """The exact transpose of `smooth_1d` (without `fill`) along `axis`."""
    axis = axis % d.ndim
    b, a, _ = sm.taps
    n = sm.n
    if not sm.valid.all():
        shape = [1] * d.ndim
        shape[axis] = n
        d = jnp.where(sm.valid.reshape(shape), d, 0)
    padded = pad_along(d, 1, 1, axis)
    out = (
        b * jax.lax.slice_in_dim(padded, 0, n, axis=axis)
        + a * d
        + b * jax.lax.slice_in_dim(padded, 2, n + 2, axis=axis)
    )
    rows = {}
    for rule, e in ((sm.low, 0), (sm.high, n - 1)):
        for k, c in rule:
            rows.setdefault(int(k), []).append(b * c * row_at(d, e, axis))
    return add_rows(out, rows, axis) if rows else out


def spectral_1d(x: jax.Array, axis: int) -> jax.Array:
    """The spectral derivative ``iω`` of `x` along `axis` (periodic; Nyquist frequency 0)."""
    axis = axis % x.ndim
    n = x.shape[axis]
    spectrum = jnp.fft.rfft(x, axis=axis)
    shape = [1] * x.ndim
    shape[axis] = n // 2 + 1
    symbol = jnp.asarray(spectral_symbol(n).reshape(shape), spectrum.dtype)
    return jnp.fft.irfft(spectrum * symbol, n=n, axis=axis).astype(x.dtype)


def smoothings(disc: Discretization, shape: tuple[int, ...]) -> tuple[Smoothing1D, Smoothing1D]:
    """The smoothing along a row (length W, smoothing the y slope) and along a column (length H,
    smoothing the x slope) of a smoothed operator. Symmetric taps and ghosts: the same in both y
    frames."""
    height, width = disc.check_shape(shape)
    return smoothing_1d(disc.scheme, disc.boundary, width), smoothing_1d(disc.scheme, disc.boundary, height)


def _other_gradient(h: jax.Array, disc: Discretization, fill: bool) -> tuple[jax.Array, jax.Array]:
    sx, sy = disc.scale
    if disc.scheme == "spectral":
        disc.check_shape(h.shape[-2:])
        return sx * spectral_1d(h, -1), sy * y_frame(disc, spectral_1d(y_frame(disc, h), -2))
    st_x, st_y = image_stencils(disc, h.shape[-2:])
    sm_x, sm_y = smoothings(disc, h.shape[-2:])
    p = smooth_1d(sm_y, apply_1d(st_x, h, axis=-1, fill=fill), -2, fill=fill)
    q = smooth_1d(sm_x, apply_1d(st_y, h, axis=-2, fill=fill), -1, fill=fill)
    return sx * p, sy * q


def _other_divergence(p: jax.Array, q: jax.Array, disc: Discretization) -> jax.Array:
    sx, sy = disc.scale
    if disc.scheme == "spectral":  # the spectral derivative is antisymmetric: Kᵀ = -K
        return -(sx * spectral_1d(p, -1) + sy * y_frame(disc, spectral_1d(y_frame(disc, q), -2)))
    st_x, st_y = image_stencils(disc, p.shape[-2:])
    sm_x, sm_y = smoothings(disc, p.shape[-2:])
    x_part = _transpose_1d(st_x, smooth_1d_transpose(sm_y, sx * p, p.ndim - 2), p.ndim - 1)
    y_part = _transpose_1d(st_y, smooth_1d_transpose(sm_x, sy * q, p.ndim - 1), p.ndim - 2)
    return x_part + y_part


def axis_stencils(disc: Discretization, shape: tuple[int, ...]) -> tuple[Stencil1D, Stencil1D]:
    """The x table (along a row, length W) and the y table (along a column, length H).

    The y table is written for y increasing with the row index; for ``y_axis="up"`` it applies to
    the rows in reverse order.
    """
    height, width = disc.check_shape(shape)
    if disc.scheme == "spectral":
        raise ValueError("the spectral derivative has no difference table; see heightrecon._gradient.spectral_1d.")
    scheme = difference_scheme(disc.scheme)
    return (
        stencil_1d(scheme, disc.boundary, width),
        stencil_1d(scheme, disc.boundary, height),
    )


def y_frame(disc: Discretization, x):
    """Map rows between the image frame and the frame where y grows with the row index: the rows
    of `x` ``(..., H, W)``, a JAX or NumPy array, reversed when y grows up the image."""
    return x[..., ::-1, :] if disc.y_up else x


def image_stencils(disc: Discretization, shape: tuple[int, ...]) -> tuple[Stencil1D, Stencil1D]:
    """`axis_stencils` with the y table in the image frame (reflected when y grows upwards)."""
    st_x, st_y = axis_stencils(disc, shape)
    return st_x, (st_y.reflected if disc.y_up else st_y)


def gradient(h: jax.Array, disc: Discretization, *, fill: bool = False) -> tuple[jax.Array, jax.Array]:
    """``(p, q) = (σx dx(h), σy dy(h))`` on the image grid: Eq 3 (one-sided) or Eq 5 (centred).

    Works on any leading batch dimensions: `h` has shape ``(..., H, W)``. With `fill`, derivatives
    the free boundary leaves undefined copy their neighbour, as the forward model needs.
    """
    if disc.scheme not in GRAPH_SCHEMES:
        return _other_gradient(h, disc, fill)
    st_x, st_y = image_stencils(disc, h.shape[-2:])
    sx, sy = disc.scale
    return sx * apply_1d(st_x, h, axis=-1, fill=fill), sy * apply_1d(st_y, h, axis=-2, fill=fill)


def valid_mask(disc: Discretization, shape: tuple[int, int], mask=None) -> tuple[np.ndarray, np.ndarray]:
    """Which slope equations count: the rule defines them (not so on a free boundary) and, given
    a pixel `mask`, all their samples lie inside it. Boolean ``(H, W)`` arrays for `p` and `q`."""
    if disc.scheme not in GRAPH_SCHEMES:
        return _other_valid_mask(disc, shape, mask)
    st_x, st_y = axis_stencils(disc, shape)
    m = np.ones(shape, bool) if mask is None else np.asarray(mask, bool)
    mx = st_x.valid[None, :] & m[:, st_x.plus] & m[:, st_x.minus]
    m_frame = y_frame(disc, m)
    my = st_y.valid[:, None] & m_frame[st_y.plus, :] & m_frame[st_y.minus, :]
    return mx, y_frame(disc, my)


def _other_valid_mask(disc: Discretization, shape, mask) -> tuple[np.ndarray, np.ndarray]:
    """`valid_mask` of the operators other tools use: an x slope exists where the centred x
    difference and the y smoothing both do (and the other way round), and under a mask where
    every sample it reads is inside (`smoothed_reads`)."""
    height, width = disc.check_shape(shape)
    if mask is not None:
        check_takes_mask(disc)
    if disc.scheme == "spectral":
        everywhere = np.ones((height, width), bool)
        return everywhere, everywhere.copy()
    (valid_x, reads_x), (valid_y, reads_y) = smoothed_reads(disc, shape)
    if mask is None:
        return valid_x.copy(), valid_y.copy()
    m = np.asarray(mask, bool)
    inside = [
        valid & np.all([m[rows, cols] for rows, cols in reads], axis=0)
        for valid, reads in ((valid_x, reads_x), (valid_y, reads_y))
    ]
    return inside[0], inside[1]


def check_takes_mask(disc: Discretization) -> None:
    """Raise `ValueError` for a scheme no mask can be applied to: the spectral derivative."""
    if disc.scheme == "spectral":
        raise ValueError(
            "the spectral derivative reads every pixel of its row or column, so under a mask no "
            "equation would count; for a masked map choose another scheme (sobel, scharr, prewitt "
            "or centred), or drop the mask."
        )


def smoothed_reads(disc: Discretization, shape) -> tuple[tuple[np.ndarray, list], tuple[np.ndarray, list]]:
    """For the x and the y slopes of a smoothed operator: where the rule defines an equation
    (``(H, W)``, image frame) and the pixels each equation reads with a nonzero coefficient, as
    index pairs ``(rows, cols)`` broadcasting to ``(H, W)``: the two samples of the centred
    difference on each of the three the smoothing reads (`Smoothing1D.reads`)."""
    st_x, st_y = image_stencils(disc, shape)
    sm_x, sm_y = smoothings(disc, shape)
    across_x, across_y = sm_y.reads(), sm_x.reads()
    reads_x = [(across_x[:, k, None], cols[None, :]) for k in range(3) for cols in (st_x.plus, st_x.minus)]
    reads_y = [(rows[:, None], across_y[None, :, k]) for k in range(3) for rows in (st_y.plus, st_y.minus)]
    valid_x = sm_y.valid[:, None] & st_x.valid[None, :]
    valid_y = st_y.valid[:, None] & sm_x.valid[None, :]
    return (valid_x, reads_x), (valid_y, reads_y)


def pixels_read(disc: Discretization, shape: tuple[int, int], mask) -> np.ndarray:
    """The pixels whose measured slopes enter an equation that counts under `mask` (see
    `valid_mask`). A centred difference at a pixel reads its neighbours' heights, so a pixel
    outside the mask is read while its neighbours are inside."""
    valid_p, valid_q = valid_mask(disc, shape, mask)
    return valid_p | valid_q


def transpose_core(st: Stencil1D) -> tuple[int, int]:
    """The output samples ``a <= k < b`` where the transpose is the plain run
    ``d[k - plus] - d[k - minus]``: both run rows exist and no boundary row adds to ``k``.

    Empty (``a >= b``) on grids too small to have such samples.
    """
    lo, hi, plus, minus = st.interior()
    a, b = lo + max(plus, minus), hi + min(plus, minus)
    for e in _boundary_rows(st, lo, hi):
        if not st.valid[e]:
            continue
        for k in (int(st.plus[e]), int(st.minus[e])):
            if a <= k < b:
                a, b = (k + 1, b) if k - a < b - k else (a, k)
    return a, b


def _transpose_at(st: Stencil1D, lines_of, indices: range, axis: int) -> jax.Array:
    """Samples `indices` of the transpose along `axis`, each the sum of the rows of the input
    that the table sends there: a frame sample outside `transpose_core`. ``lines_of(lines)``
    returns the input's rows `lines` (increasing indices), in that order along `axis`: all that
    the samples read are read at once, so rows decoded on the fly are decoded once."""
    terms = {k: _frame_terms(st, k) for k in indices}
    lines = sorted({e for read in terms.values() for e, _ in read})
    block = lines_of(tuple(lines or (0,)))
    position = {e: i for i, e in enumerate(lines)}

    def line(e: int) -> jax.Array:
        return jax.lax.slice_in_dim(block, position[e], position[e] + 1, axis=axis)

    pieces = []
    for k in indices:
        total = jnp.zeros_like(jax.lax.slice_in_dim(block, 0, 1, axis=axis))
        for e, weight in terms[k]:
            total = total + weight * line(e)
        pieces.append(total)
    return jnp.concatenate(pieces, axis=axis)


def _frame_terms(st: Stencil1D, k: int) -> list[tuple[int, float]]:
    """The rows ``e`` that sample `k` of the transpose sums, each with its weight: ``+coef`` where
    ``plus[e] = k``, ``-coef`` where ``minus[e] = k`` (none where both are)."""
    terms = []
    for e in np.nonzero(st.valid & ((st.plus == k) | (st.minus == k)))[0]:
        sign = float(st.plus[e] == k) - float(st.minus[e] == k)
        if sign:
            terms.append((int(e), sign * float(st.coef[e])))
    return terms


def _transpose_1d(st: Stencil1D, d: jax.Array, axis: int) -> jax.Array:
    """The whole transpose along `axis` as one fusable expression of padded slices: for thin
    strips and tiny grids, where its per-sample selects cost nothing."""
    run, rows = _transpose_parts(st, d, axis)
    return run + padded_rows(rows, st.n, axis)


def divergence(
    p: Slope, q: Slope, disc: Discretization, weights: tuple[jax.Array | None, jax.Array | None] = (None, None)
) -> Height:
    """The exact transpose ``Dᵀ(p, q)`` of `gradient` (a negative divergence), row by row of the
    same tables (see `_transpose_parts`). `p` and `q` have shape ``(..., H, W)``.

    With `weights` ``(wp, wq)`` (either may be `None`), ``Dᵀ(wp p, wq q)``: the products are formed
    where the divergence reads its windows. Formed first, they would be a grid that the core's run
    of pixels reads through a reshape, which XLA does not vectorize (3–4× slower at 1024²).
    """
    check_slope_pair(p, q)
    present = tuple(w is not None for w in weights)
    fields = (p, q, *tuple(w for w in weights if w is not None))
    return _compiled_divergence(fields, disc, present)


def _weighted_slopes(present: tuple[bool, bool]):
    """``(p, q, *weights) -> (wp p, wq q)`` for the weights `present`."""

    def slopes(p, q, *weights):
        weights = iter(weights)
        return tuple(next(weights) * x if on else x for x, on in zip((p, q), present, strict=True))

    return slopes


@functools.partial(jax.custom_jvp, nondiff_argnums=(1, 2))
def _divergence(fields: tuple[jax.Array, ...], disc: Discretization, present) -> jax.Array:
    return divergence_of(_weighted_slopes(present), fields, fields[0].shape, disc)


def padded_divergence(p: jax.Array, q: jax.Array, disc: Discretization) -> jax.Array:
    """`divergence` as one expression of padded slices: slower than `divergence_of` forwards,
    but its automatic transpose is a few slices (a gradient), where that of `divergence_of` pads
    every window it reads to the whole grid. The tangent rule of the divergences."""
    if disc.scheme not in GRAPH_SCHEMES:
        return _other_divergence(p, q, disc)
    st_x, st_y = image_stencils(disc, p.shape[-2:])
    sx, sy = disc.scale
    return _transpose_1d(st_x, sx * p, p.ndim - 1) + _transpose_1d(st_y, sy * q, p.ndim - 2)


#: `_divergence` compiled once per shape and rule where it is called eagerly (its windows would
#: each be compiled and run on their own); inside a trace, a call that is inlined.
_compiled_divergence = jax.jit(_divergence, static_argnums=(1, 2))


@_divergence.defjvp
def _divergence_jvp(disc, present, primals, tangents):
    (fields,), (dfields,) = primals, tangents
    _, (dp, dq) = jax.jvp(_weighted_slopes(present), fields, dfields)
    return _divergence(fields, disc, present), padded_divergence(dp, dq, disc)


def _window(field: jax.Array, ndim: int, rows: slice | tuple[int, ...], cols: slice | tuple[int, ...]) -> jax.Array:
    """The pixels ``rows × cols`` of `field`, whose pixel axes are ``ndim - 2`` and ``ndim - 1``;
    each a slice or increasing indices (read as the runs of consecutive ones)."""
    for axis, lines in ((ndim - 2, rows), (ndim - 1, cols)):
        if isinstance(lines, tuple):
            field = _lines(field, axis, lines)
    picked = tuple(slice(None) if isinstance(lines, tuple) else lines for lines in (rows, cols))
    return field[(Ellipsis, *picked) + (slice(None),) * (field.ndim - ndim)]


def _lines(field: jax.Array, axis: int, lines: tuple[int, ...]) -> jax.Array:
    """Rows `lines` (increasing) of `field` along `axis`, its runs of consecutive rows sliced."""
    runs, start = [], 0
    for k in range(1, len(lines) + 1):
        if k == len(lines) or lines[k] != lines[k - 1] + 1:
            runs.append(jax.lax.slice_in_dim(field, lines[start], lines[k - 1] + 1, axis=axis))
            start = k
    return runs[0] if len(runs) == 1 else jnp.concatenate(runs, axis=axis)


def _run(field: jax.Array, ndim: int, start: int, stop: int) -> jax.Array:
    """The pixels ``start <= k < stop`` of `field` in row-major order, as one axis (a view)."""
    height, width = field.shape[ndim - 2 : ndim]
    flat = field.reshape((*field.shape[: ndim - 2], height * width, *field.shape[ndim:]))
    return jax.lax.slice_in_dim(flat, start, stop, axis=ndim - 2)


# The rows of the core are one loop over whole rows, computed as a run of pixels in row-major
# order: the x differences become shifts of that run by a pixel, so no sample needs a bounds
# test, and the loop vectorizes and splits over threads. Its samples outside the core's columns
# are overwritten in place by the frame's columns; the frame's rows are concatenated around it.
def divergence_of(slopes_of, fields: tuple[jax.Array, ...], shape: tuple[int, ...], disc: Discretization) -> jax.Array:
    """`divergence` of the slopes that per-pixel `fields` encode, read window by window:
    ``slopes_of(*windows)`` returns ``(p, q)`` on windows of `fields`, whose leading axes are
    `shape` ``(..., H, W)`` and whose trailing ones (channels) are kept.

    Each window is read once where it is needed, so slopes computed on the fly (from normals)
    fuse into the loop that reads them instead of being stored whole first: XLA stores a
    division that several loops read.
    """
    height, width = shape[-2:]
    ndim = len(shape)
    if disc.scheme not in GRAPH_SCHEMES:  # slopes first, then the padded transpose
        p, q = slopes_of(*fields)
        return padded_divergence(p, q, disc)
    st_x, st_y = image_stencils(disc, (height, width))
    sx, sy = disc.scale
    x_axis, y_axis = ndim - 1, ndim - 2
    whole = slice(None)

    def scaled(p, q):
        return (p if sx == 1 else sx * p), (q if sy == 1 else sy * q)

    def slopes_at(rows, cols):
        return scaled(*slopes_of(*(_window(f, ndim, rows, cols) for f in fields)))

    def slopes_along(start, stop):
        return scaled(*slopes_of(*(_run(f, ndim, start, stop) for f in fields)))

    (x0, x1), (y0, y1) = transpose_core(st_x), transpose_core(st_y)
    if x0 >= x1 or y0 >= y1 or min(height, width) < 3:  # no core to fuse (a strip)
        p, q = slopes_of(*fields)
        return padded_divergence(p, q, disc)
    _, _, px, mx = st_x.interior()
    _, _, py, my = st_y.interior()
    core_rows = slice(y0, y1)
    start, stop = y0 * width, y1 * width
    # The core's run of pixels, shifted by -px and -mx, stays on the grid: the x differences reach
    # one pixel, and the core's rows never include the first or the last row.
    assert start - max(px, mx) >= 0 and stop - min(px, mx) <= height * width

    def run_y(cols):
        return slopes_at(slice(y0 - py, y1 - py), cols)[1] - slopes_at(slice(y0 - my, y1 - my), cols)[1]

    def rows_of_core():
        plus, minus = slopes_along(start - px, stop - px)[0], slopes_along(start - mx, stop - mx)[0]
        run_x = (plus - minus).reshape((*plus.shape[:-1], y1 - y0, width))
        return run_x + run_y(whole)

    def frame_rows(first, last):
        rows = slice(first, last)
        return _transpose_1d(st_x, slopes_at(rows, whole)[0], x_axis) + _transpose_at(
            st_y, lambda lines: slopes_at(lines, whole)[1], range(first, last), y_axis
        )

    parts = [frame_rows(0, y0)] if y0 > 0 else []
    parts.append(rows_of_core())
    if y1 < height:
        parts.append(frame_rows(y1, height))
    out = jnp.concatenate(parts, axis=y_axis) if len(parts) > 1 else parts[0]
    corner = (0,) * (ndim - 2)
    for first, last in ((0, x0), (x1, width)):
        if first < last:
            strip = _transpose_at(
                st_x, lambda lines: slopes_at(core_rows, lines)[0], range(first, last), x_axis
            ) + run_y(slice(first, last))
            out = jax.lax.dynamic_update_slice(out, strip, (*corner, y0, first))
    return out


def gradient_operator(
    disc: Discretization, shape: tuple[int, int], dtype: jax.typing.DTypeLike | None = None
) -> lx.FunctionLinearOperator:
    """``D`` as a matrix-free `lineax` operator from ``(H, W)`` heights to ``(p, q)``."""
    disc.check_shape(shape)
    dtype = jnp.result_type(float) if dtype is None else dtype
    structure = jax.ShapeDtypeStruct(tuple(shape), dtype)
    return lx.FunctionLinearOperator(functools.partial(gradient, disc=disc), structure)


def _reversal(n: int) -> np.ndarray:
    return np.eye(n)[::-1]


def gradient_matrix(disc: Discretization, shape: tuple[int, int]) -> np.ndarray:
    """The dense ``(2 H W) × (H W)`` matrix of `gradient`, rows ``[p.ravel(), q.ravel()]``.

    Assembled from the tables with Kronecker products, independently of the matrix-free code;
    meant for tests and small problems.
    """
    if disc.scheme not in GRAPH_SCHEMES:
        return _other_gradient_matrix(disc, shape)
    st_x, st_y = axis_stencils(disc, shape)
    height, width = shape
    mx = st_x.matrix()
    my = st_y.matrix()
    if disc.y_up:
        j = _reversal(height)
        my = j @ my @ j
    sx, sy = disc.scale
    return np.vstack([sx * np.kron(np.eye(height), mx), sy * np.kron(my, np.eye(width))])


def _other_gradient_matrix(disc: Discretization, shape: tuple[int, int]) -> np.ndarray:
    """`gradient_matrix` of the operators other tools use: ``Dx = Sy ⊗ Mx``, ``Dy = My ⊗ Sx``
    with the smoothing matrices ``S`` (identity for the spectral derivative)."""
    height, width = disc.check_shape(shape)
    if disc.scheme == "spectral":
        mx, my = spectral_matrix(width), spectral_matrix(height)
        smooth_x, smooth_y = np.eye(width), np.eye(height)
    else:
        st_x, st_y = axis_stencils(disc, shape)
        mx, my = st_x.matrix(), st_y.matrix()
        sm_x, sm_y = smoothings(disc, shape)
        smooth_x, smooth_y = sm_x.matrix(), sm_y.matrix()
    if disc.y_up:
        j = _reversal(height)
        my = j @ my @ j
        smooth_y = j @ smooth_y @ j
    sx, sy = disc.scale
    return np.vstack([sx * np.kron(smooth_y, mx), sy * np.kron(my, smooth_x)])
