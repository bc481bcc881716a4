"""Depth discontinuities: least squares reweighted, at every pixel, between the two differences
along each axis that read its slope (bilateral weights, as in bilateral normal integration) or by
a robust loss (Huber, Cauchy)."""

from __future__ import annotations

import abc
import dataclasses
import functools
from collections.abc import Callable
from typing import ClassVar, Literal

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx

from .._gradient import gradient, image_stencils, valid_mask
from .._problem import Problem
from .._solution import AbstractMethod, Reconstruction
from .._stencil import Stencil1D
from ._common import finish, refuse_stack
from .cg import CG


@dataclasses.dataclass(frozen=True)
class _Sides:
    """Along one axis of the image, the two differences of a one-sided rule that read each pixel's
    slope: the one whose first sample (``minus``) it is, "ahead", and the one whose second
    (``plus``) it is, "behind". Index arrays along the axis; a pixel at a free boundary lacks one
    side (`has_ahead`, `has_behind`), and then its index is its own (never read)."""

    axis: int
    minus: np.ndarray
    plus: np.ndarray
    ahead: np.ndarray
    behind: np.ndarray
    has_ahead: np.ndarray
    has_behind: np.ndarray

    @classmethod
    def of(cls, st: Stencil1D, axis: int) -> _Sides:
        equations = np.nonzero(st.valid)[0]
        ahead = np.arange(st.n, dtype=st.minus.dtype)  # the stencil's own index type (int32)
        behind = np.arange(st.n, dtype=st.plus.dtype)
        ahead[st.minus[equations]] = equations
        behind[st.plus[equations]] = equations
        has_ahead = np.zeros(st.n, bool)
        has_behind = np.zeros(st.n, bool)
        has_ahead[st.minus[equations]] = True
        has_behind[st.plus[equations]] = True
        return cls(axis, st.minus, st.plus, ahead, behind, has_ahead, has_behind)

    def along(self, values: np.ndarray) -> np.ndarray:
        """A 1-D array along this axis, shaped to broadcast over the image."""
        return values if self.axis == -1 else values[:, None]

    def take(self, x: jax.Array | np.ndarray, index: np.ndarray) -> jax.Array:
        return jnp.take(x, index, axis=self.axis)


#: The early steps' tolerance of `Reweighted` (``early_step_rtol="auto"``) under the transform
#: preconditioner and under multigrid.
EARLY_STEP_RTOL = 1e-3
MULTIGRID_EARLY_STEP_RTOL = 3e-3

#: The weight floor of `Reweighted` on grids of up to `FLOOR_SIDE` pixels a side.
FLOOR = 1e-4
FLOOR_SIDE = 512

#: The weight floor of `Bilateral` on every grid, and its steps per run of the loop.
BILATERAL_FLOOR = 1e-6
BILATERAL_MAX_STEPS = 75


class Reweighted(AbstractMethod):
    """Least squares whose equations are reweighted from the current heights until they stop
    changing: the common loop of `Bilateral` and `Robust`.

    **Model.** Slopes are samples at the pixels (rendering, photometric stereo and networks give
    them so). Along each axis a one-sided difference ``h[plus] − h[minus]`` of `disc` is read by
    two samples, the slopes at ``minus`` and at ``plus``, each with its own weight::

        E(h) = Σ_e  w_ahead[minus_e] (D h − g[minus_e])²_e  +  w_behind[plus_e] (D h − g[plus_e])²_e .

    With every weight ½ this is the trapezoid rule (`reconstruct_slopes`' ``"pixel-centred"``);
    the rules of the subclasses make the weights small on the side of a pixel where the surface
    jumps, so that a jump is left out of the fit instead of being smeared over its neighbours.
    Each equation's two terms are one weighted equation, weight ``a = w_ahead + w_behind`` and
    datum the weighted mean of the two samples, so each step is a weighted least-squares solve.

    **Loop.** ``h₀`` is the trapezoid rule's least squares; then ``h ← solve(weights(h))``,
    each solve by `CG` warm-started from the last ``h`` (user weights, masks and a depth prior
    enter every step), until the root-mean-square change of ``h`` is below `rtol` times the
    root-mean-square of ``h₀``, or for `max_steps` steps. The steps run twice: with the solves
    stopped at `early_step_rtol`, which finds the cuts, then from there at `step_rtol`, which
    resolves the offset across them (CG's slowest mode: stopped early, it leaves a cut soft while
    the loop's changes look small); `early_step_rtol=None` runs the second alone, and ``"auto"``
    (the default) takes `EARLY_STEP_RTOL` under the transform preconditioner and the looser
    `MULTIGRID_EARLY_STEP_RTOL` under multigrid, whose cycle reduces the error across a cut as
    fast as any other (see `early_tolerance`). The last
    weights are then solved to the tolerance of `least_squares`. All of it is one
    `optimistix.fixed_point` whose solver steps through these phases, every solve the same
    function of its phase: the method compiles one CG solve (one multigrid cycle), not one for
    each phase. `Reconstruction.iterations` counts the reweighting steps of both
    runs (one CG solve each, besides the first and the last), `converged` says that the change
    fell below `rtol` and the last CG solve met its tolerance, and `solver_residual` is the last
    relative change.

    **Gradients** are implicit, through the fixed point (`optimistix.ImplicitAdjoint`, solved by
    GMRES): the derivative of the reweighted heights themselves, not of the iterations.

    The weight of each sample is kept at least `floor` (a jump is cut to that weight, not
    removed), so that the regions of the grid stay connected and their gauge stays that of CG.
    What a cut lets through grows with its length times that weight, so by default the floor falls
    as the grid grows (`weight_floor`): 1e-4 up to 512 pixels a side, ``1e-4 · 512 / n`` beyond
    (`Bilateral` keeps 1e-6 on every grid: see its `weight_floor`).
    Measured on the benchmark's ledge (a cliff down a third of the grid) at 1024², a floor of 1e-4
    loses 22 % of the jump and 5e-5 keeps it within 1.5 %, at 1.5 times the time (the solves
    converge more slowly as the weights spread).

    Each solve is as slow as its cuts make it: the transform preconditioner of `CG` does not see
    them, and its steps grow with the grid (hundreds per solve at 1024²). So from
    `heightrecon._solvers.cg.MULTIGRID_PIXELS` (1024²) on a free boundary the solves are
    preconditioned by multigrid, a V-cycle built from each step's own weights, which takes a
    few steps per solve (`CG`'s ``preconditioner="auto"``; ``"transform"`` or ``"multigrid"``
    choose either at any size). Under ``"auto"`` the first solve, every weight ½, keeps the
    transform, that problem's exact inverse on an unmasked map, as a solve of its own.

    Needs one-sided differences, under the free (``"free"``) or wrap-around rule: the grid's own
    edges, read by the samples at both ends.
    """

    least_squares: CG = CG(throw=False, preconditioner="auto")
    max_steps: int = eqx.field(default=30, static=True)
    rtol: float = 1e-3
    step_rtol: float = 1e-4
    early_step_rtol: float | Literal["auto"] | None = eqx.field(default="auto", static=True)
    floor: float | None = None
    reads_both_samples: ClassVar[bool] = True

    def __check_init__(self):
        if not isinstance(self.least_squares, CG):
            raise ValueError(f"least_squares must be a heightrecon.CG; got {type(self.least_squares).__name__}.")
        if not (isinstance(self.max_steps, int) and self.max_steps >= 1):
            raise ValueError(f"max_steps must be a positive integer; got {self.max_steps!r}.")
        if not (np.isfinite(self.rtol) and self.rtol > 0):
            raise ValueError(f"rtol must be a positive number; got {self.rtol!r}.")
        if not 0 < self.step_rtol < 1:
            raise ValueError(f"step_rtol must lie in (0, 1); got {self.step_rtol!r}.")
        early = self.early_step_rtol
        if not (early is None or early == "auto" or (isinstance(early, (int, float)) and 0 < early < 1)):
            raise ValueError(f"early_step_rtol must lie in (0, 1), or be 'auto' or None; got {early!r}.")
        if self.floor is not None and not 0 < self.floor <= 1:
            raise ValueError(f"floor must lie in (0, 1] or be None; got {self.floor!r}.")

    def weight_floor(self, shape: tuple[int, int]) -> float:
        """`floor`, or by default `FLOOR` on grids of up to `FLOOR_SIDE` pixels a side and
        ``FLOOR · FLOOR_SIDE / n`` on larger ones, ``n`` the longer side: the most a cut can
        grow with the grid, so that what it lets through does not."""
        if self.floor is not None:
            return self.floor
        return FLOOR * min(1.0, FLOOR_SIDE / max(shape))

    def early_tolerance(self, multigrid: bool) -> float | None:
        """`early_step_rtol`, with ``"auto"`` resolved for steps solved under multigrid or not.

        Measured on the benchmark's ledge (`benchmarks/jumps.py`): at 1024², under the cycle, the
        early steps solved to 3e-3 take two to four CG steps each instead of three to five, and
        the method 4.96–5.26 s instead of 5.41–5.84 s (four calls each, taken in turn), with a
        jump error of 1.6 % against 1.7 %. At 512², under the transform, steps solved to 1e-2
        leave the cuts soft (CG's slowest mode): 22 steps and a jump error of 2.5 % in 2.9 s,
        against 17 steps, 1.9 % and 1.7 s at 1e-3."""
        if self.early_step_rtol != "auto":
            return self.early_step_rtol
        return MULTIGRID_EARLY_STEP_RTOL if multigrid else EARLY_STEP_RTOL

    @abc.abstractmethod
    def sample_weights(self, ahead: jax.Array, behind: jax.Array, sample: jax.Array) -> tuple[jax.Array, jax.Array]:
        """The weights ``(w_ahead, w_behind)`` of each pixel's slope `sample` on its two
        differences, whose current values are `ahead` and `behind` (0 where the pixel lacks that
        side; such a side's weight is never read)."""

    @property
    @abc.abstractmethod
    def description(self) -> str:
        """The weights in words, for the gauge text."""

    @abc.abstractmethod
    def rescaled(self, factor: float) -> Reweighted:
        """The same method for slopes multiplied by `factor` (its threshold moved with them)."""

    def check(self, problem: Problem) -> None:
        disc = problem.disc
        if disc.scheme != "one-sided" or disc.boundary not in ("free", "wrap"):
            raise ValueError(
                f"method {self.name!r} reads the slopes as samples at the pixels, on the grid's own edges: it "
                f"needs scheme='one-sided' with boundary='free' (or 'wrap'); got {disc.scheme!r}, "
                f"{disc.boundary!r}. From slopes, reconstruct_slopes(gx, gy, method={self.name!r}) reads them so."
            )
        if problem.boundary_heights is not None:
            raise ValueError(f"method {self.name!r} takes no boundary_heights; use method='cg'.")
        if problem.free_constants is not None:
            raise ValueError(
                f"method {self.name!r} takes no free_constants: a jump it finds separates what they would "
                "join. Shift the result afterwards."
            )
        refuse_stack(problem, self.name, " (its steps are weighted CG solves)")
        self.least_squares.check(problem)

    def solve(self, problem: Problem) -> Reconstruction:
        disc, shape, dtype = problem.disc, problem.shape, problem.p.dtype
        st_x, st_y = image_stencils(disc, shape)
        sides = (_Sides.of(st_x, -1), _Sides.of(st_y, -2))
        valid = valid_mask(disc, shape, None if problem.mask is None else problem.mask.array)
        samples = (problem.p, problem.q)
        # Which pixels have a counting difference ahead and behind: fixed by the problem's structure.
        present = [
            (
                np.take(counts, side.ahead, axis=side.axis) & side.along(side.has_ahead),
                np.take(counts, side.behind, axis=side.axis) & side.along(side.has_behind),
            )
            for side, counts in zip(sides, valid, strict=True)
        ]
        final = dataclasses.replace(self.least_squares, outside=0.0)
        floor = self.weight_floor(shape)

        plain = dataclasses.replace(problem, normals=None, decode=None, codes=None)

        def step_problem(weights) -> Problem:
            data, equation_weights = [], []
            for side, counts, sample, (w_ahead, w_behind) in zip(sides, valid, samples, weights, strict=True):
                # The weights of the samples at minus (its side ahead) and at plus (behind).
                at_minus = jnp.maximum(side.take(w_ahead, side.minus), floor)
                at_plus = jnp.maximum(side.take(w_behind, side.plus), floor)
                a = at_minus + at_plus
                datum = (at_minus * side.take(sample, side.minus) + at_plus * side.take(sample, side.plus)) / a
                data.append(jnp.where(counts, datum, 0))
                equation_weights.append(a)
            wp, wq = equation_weights
            if problem.weights_p is not None and problem.weights_q is not None:
                wp, wq = wp * problem.weights_p, wq * problem.weights_q
            return dataclasses.replace(plain, p=data[0], q=data[1], weights_p=wp, weights_q=wq)

        def weights_of(h):
            differences = gradient(h, disc)
            weights = []
            for side, (has_ahead, has_behind), d, sample in zip(sides, present, differences, samples, strict=True):
                ahead = jnp.where(has_ahead, side.take(d, side.ahead), 0)
                behind = jnp.where(has_behind, side.take(d, side.behind), 0)
                weights.append(self.sample_weights(ahead, behind, sample))
            return weights

        half = jnp.full(shape, 0.5, dtype)
        uniform_problem = step_problem(((half, half), (half, half)))
        multigrid = final.uses_multigrid(uniform_problem)
        # By phase: the first solve and the early steps need only find the cuts; the late steps
        # resolve the offset across them (CG's slowest mode: stopped early, it leaves a cut soft
        # while the loop's changes look small); the last solve is to CG's own tolerance.
        early_step_rtol = self.early_tolerance(multigrid)
        final_tolerance = final.tolerance(problem, regularized=False)
        early_tolerance = max(early_step_rtol or self.step_rtol, final_tolerance)
        late_tolerance = max(self.step_rtol, final_tolerance)
        tolerances = jnp.asarray([early_tolerance, early_tolerance, late_tolerance, final_tolerance], dtype)
        # Every weight ½: the transform inverts the nearest problem exactly, where "auto" would
        # otherwise give this first solve a cycle of its own. Anywhere else the first solve is the
        # loop's own, and the whole method compiles one solve.
        separate_first = final.preconditioner == "auto" and multigrid

        def solve(h, phase):
            weights = weights_of(h)
            if not separate_first:
                weights = jax.tree.map(lambda w: jnp.where(phase == _FIRST, half, w), weights)
            solved = final.solve(step_problem(weights), start=h, rtol=tolerances[phase])
            return solved.height, solved.converged

        after_first = _EARLY if early_step_rtol is not None else _LATE
        if separate_first:
            uniform = dataclasses.replace(final, rtol=early_tolerance, preconditioner="transform")
            start, start_phase = uniform.solve(uniform_problem).height, after_first
        else:
            start, start_phase = jnp.zeros(shape, dtype), _FIRST
        solution = optx.fixed_point(
            solve,
            _Phases(rtol=self.rtol, max_steps=self.max_steps, start_phase=start_phase, after_first=after_first),
            start,
            args=_phase(_LAST),
            has_aux=True,
            max_steps=2 * self.max_steps + 2,
            throw=False,
            adjoint=optx.ImplicitAdjoint(linear_solver=lx.GMRES(rtol=1e-8, atol=1e-8, restart=20, stagnation_iters=40)),
        )
        state = solution.state
        h = solution.value
        converged = (solution.result == optx.RESULTS.successful) & state.settled & state.converged
        if problem.mask is not None:
            h = jnp.where(problem.mask.array, h, jnp.asarray(self.least_squares.outside, dtype))
        gauge = f"{final.graph_gauge(uniform_problem)}; {self.description}"
        return finish(
            h,
            problem,
            method=self.name,
            gauge=gauge,
            converged=converged,
            iterations=state.early_steps + state.late_steps,
            solver_residual=state.change,
        )


#: The phases of `_Phases`: the first solve, the early and the late reweighting steps, the last solve.
_FIRST, _EARLY, _LATE, _LAST, _DONE = range(5)


def _phase(value) -> jax.Array:
    return jnp.asarray(value, jnp.int32)


class _PhasesState(eqx.Module):
    phase: jax.Array
    early_steps: jax.Array
    late_steps: jax.Array
    scale: jax.Array  # the first solve's root-mean-square height
    change: jax.Array  # the late steps' last relative change
    settled: jax.Array  # whether it was below rtol
    converged: jax.Array  # whether the last solve met its tolerance


class _Phases(optx.AbstractFixedPointSolver):
    """Fixed-point iteration of ``h ← F_k(h)`` through the phases ``k`` of `Reweighted`'s loop:
    the first solve (every weight ½; skipped when the start is its answer), the early steps, the
    late steps, each run until the change (`norm`, root-mean-square) is below `atol` plus `rtol`
    times the first solve's root-mean-square height, or for `max_steps` steps, and the last solve.

    ``fn(h, k)`` is the solve of phase ``k``; the ``args`` of `optimistix.fixed_point` name the
    phase whose solve the fixed point is of (the last), which its implicit gradient reads. One
    function for every phase is one compiled solve, where a loop for each would compile one each,
    each with its own multigrid cycle."""

    rtol: float
    max_steps: int = eqx.field(static=True)
    start_phase: int = eqx.field(static=True)
    after_first: int = eqx.field(static=True)
    atol: float = 0.0
    norm: Callable[[jax.Array], jax.Array] = optx.rms_norm

    def init(self, fn, y, args, options, f_struct, aux_struct, tags):
        del fn, args, options, f_struct, aux_struct, tags
        none, false = jnp.zeros((), jnp.int32), jnp.asarray(False)
        scale = jnp.maximum(self.norm(y), jnp.finfo(y.dtype).tiny)
        return _PhasesState(_phase(self.start_phase), none, none, scale, jnp.asarray(jnp.inf, y.dtype), false, false)

    def step(self, fn, y, args, options, state, tags):
        del args, options, tags
        new, converged = fn(y, state.phase)
        first, early, late = state.phase == _FIRST, state.phase == _EARLY, state.phase == _LATE
        scale = jnp.where(first, jnp.maximum(self.norm(new), jnp.finfo(new.dtype).tiny), state.scale)
        change = self.norm(new - y)
        relative = change / scale
        settled = change < self.atol + self.rtol * scale
        early_steps = state.early_steps + early
        late_steps = state.late_steps + late
        phase = jnp.select(
            [first, early, late],
            [
                _phase(self.after_first),
                jnp.where(settled | (early_steps >= self.max_steps), _LATE, _EARLY),
                jnp.where(settled | (late_steps >= self.max_steps), _LAST, _LATE),
            ],
            _phase(_DONE),
        )
        state = _PhasesState(
            _phase(phase),
            early_steps,
            late_steps,
            scale,
            jnp.where(late, relative, state.change),
            jnp.where(late, settled, state.settled),
            converged,
        )
        return new, state, converged

    def terminate(self, fn, y, args, options, state, tags):
        del fn, y, args, options, tags
        return state.phase == _DONE, optx.RESULTS.successful

    def postprocess(self, fn, y, aux, args, options, state, tags, result):
        del fn, args, options, state, tags, result
        return y, aux, {}


class Bilateral(Reweighted):
    """Bilateral normal integration (`method="bilateral"`): each pixel's slope is shared between
    its two differences along an axis by a sigmoid of how much they differ::

        w_ahead = 1 / (1 + exp(−k (behind² − ahead²))),   w_behind = 1 − w_ahead,

    so a pixel next to a jump puts its weight on the side away from it, and the difference
    across the jump is read by neither of its pixels. On smooth surfaces both sides are nearly
    equal and the weights stay near ½: the trapezoid rule. One parameter, `k`, in the inverse
    squared units of the differences (height per pixel, times `σ`; for `reconstruct_depth`, log
    depth per pixel, in which a relative depth jump ``r`` is ``log(1 + r)``): a jump ``J`` is cut
    once ``k J² ≫ 1``. The default ``k = 2`` is bilateral normal integration's (Cao et al., 2022).
    See `Reweighted` for the loop, the stopping rule and the gradients.

    **Rounding moves the result.** Which side each pixel by a cliff settles on can turn on the
    last bits of its slopes, so the loop can end in different cuts for inputs that differ by
    rounding alone. On the clean ledge at 192², its slopes multiplied by ``1 + 1e-6 ε`` (8
    draws, `benchmarks/rounding_sensitivity.py`), the jump error ranged 0.4–11.6 % in float32
    (0.8–7.0 % in float64), and 4 of the 8 draws (6 in float64) stopped at `max_steps`;
    `Robust` gave 3.1–3.2 % on every draw, in 19 steps: where the cut must not depend on
    rounding, use `Robust`. Neither method's heights are reproducible bit for bit across
    compilers: on 24² ledges and spirals a change of XLA's code splitting alone moved `Robust`'s
    heights by up to 2e-3 of the largest, and its steps by one.
    """

    k: float = 2.0
    max_steps: int = eqx.field(default=BILATERAL_MAX_STEPS, static=True)
    name: ClassVar[str] = "bilateral"

    def __check_init__(self):
        super().__check_init__()
        if not (np.isfinite(self.k) and self.k > 0):
            raise ValueError(f"k must be a positive number; got {self.k!r}.")

    def sample_weights(self, ahead, behind, sample):
        w_ahead = jax.nn.sigmoid(self.k * (behind**2 - ahead**2))
        return w_ahead, 1 - w_ahead

    def weight_floor(self, shape: tuple[int, int]) -> float:
        """`floor`, or by default `BILATERAL_FLOOR` (1e-6). The sigmoid moves a pixel's weight to
        one side only as the cut deepens, step by step, and a floor of 1e-4 stopped that short:
        on the benchmark's clean ledge at 512², bilateral normal integration's own code kept the
        jump (0.0 %, MADE 0.025), and this method with `Reweighted`'s floor and 30 steps a run lost
        87 % of it (MADE 10.1, not converged); with 1e-6 and `BILATERAL_MAX_STEPS` (75) a run it
        keeps it within 0.7 % (MADE 0.14, 106 steps)."""
        return BILATERAL_FLOOR if self.floor is None else self.floor

    @property
    def description(self) -> str:
        return f"bilateral weights (k = {self.k:g})"

    def rescaled(self, factor: float) -> Bilateral:
        return dataclasses.replace(self, k=self.k / factor**2)


def _huber(r: jax.Array, c: float) -> jax.Array:
    return jnp.minimum(1.0, c / jnp.maximum(jnp.abs(r), jnp.finfo(r.dtype).tiny))


def _cauchy(r: jax.Array, c: float) -> jax.Array:
    return 1 / (1 + (r / c) ** 2)


class Robust(Reweighted):
    """A robust loss by iteratively reweighted least squares (`method="robust"`): each pixel's
    slope is fitted to both of its differences along an axis with the weight
    ``ψ(r)/r`` of its residual ``r = D h − g`` there, half of it for each side::

        huber:   min(1, c / |r|)            (ρ(r) = r²/2 for |r| ≤ c, c |r| − c²/2 beyond)
        cauchy:  1 / (1 + (r / c)²)          (ρ(r) = c²/2 · log(1 + (r / c)²))

    With small residuals every weight is ½, the trapezoid rule; a difference across a jump has a
    large residual for both its samples and drops out of the fit. One parameter, `scale` ``c``,
    in the units of the slopes. See `Reweighted` for the loop, the stopping rule and the
    gradients; the loop is the minimization of ``Σ ρ`` by majorization (Huber's is convex).
    """

    loss: Literal["huber", "cauchy"] = eqx.field(default="cauchy", static=True)
    scale: float = 0.2
    name: ClassVar[str] = "robust"

    def __check_init__(self):
        super().__check_init__()
        if self.loss not in ("huber", "cauchy"):
            raise ValueError(f"Unknown loss {self.loss!r}. Use loss='huber' or 'cauchy'.")
        if not (np.isfinite(self.scale) and self.scale > 0):
            raise ValueError(f"scale must be a positive number; got {self.scale!r}.")

    def sample_weights(self, ahead, behind, sample):
        weight = functools.partial(_huber if self.loss == "huber" else _cauchy, c=self.scale)
        return 0.5 * weight(ahead - sample), 0.5 * weight(behind - sample)

    @property
    def description(self) -> str:
        return f"{self.loss} loss (scale = {self.scale:g}), reweighted"

    def rescaled(self, factor: float) -> Robust:
        return dataclasses.replace(self, scale=self.scale * factor)
