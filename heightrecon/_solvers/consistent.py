"""Quantization-consistent least squares: a height whose normal map re-encodes to the given codes."""

from __future__ import annotations

import dataclasses
import functools
from typing import ClassVar, cast

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._cells import (
    code_cells,
    counted_pixels,
    couple_copies,
    equalize,
    flat_groups,
    level_allowed,
    level_pixels,
    project,
    reencodes,
)
from .._discretization import GRAPH_SCHEMES, SMOOTHING, Rounding
from .._encoding import encode_codes
from .._feasible import feasible_heights
from .._gradient import gradient, valid_mask
from .._polish import polish
from .._problem import Problem
from .._solution import AbstractMethod, Reconstruction
from ._common import finish, refuse_prior, refuse_stack
from .cg import CG
from .fft import FFT


class _Search(eqx.Module):
    """The loop's outcome, from which the last pass and the result are made."""

    height: jax.Array  # level groups equal; 0, not NaN, outside a mask
    least_squares: jax.Array  # the first step's height, whose derivative the result takes
    reencoded: jax.Array  # per map
    fell_back: jax.Array  # per map: the loop's last iterate re-encoded fewer pixels than least squares
    steps: jax.Array
    residual: jax.Array
    wants_pass: jax.Array  # a map is left short of `fraction` that the next stage may move
    groups: jax.Array | None  # the level groups (`_level_groups`), found once on the host
    stage: int = eqx.field(static=True, default=0)  # 0 after the loop, 1 after the pass, 2 after the moves


class Consistent(AbstractMethod):
    """Least squares constrained to the map's quantization cells (`method="consistent"`).

    **Estimator.** Among the heights whose normal map, stored by the map's own rule (truncate or
    round, 8 or 16 bits), gives back the map's codes, the one whose slopes are nearest the decoded
    slopes ``g``::

        min ‖D h − g‖²  subject to  D h ∈ C,

    ``C`` the product of the pixels' cells (`heightrecon._cells`). Since ``g − D h_LS`` is orthogonal
    to the range of ``D``, this is also the consistent height nearest the least-squares one
    ``h_LS`` in the slopes' norm: the least-squares answer, moved no further than the codes demand.
    With the decoded centre of each cell as data, it is unbiased wherever the least-squares
    height already re-encodes; it adds no prior of its own.

    **Solve.** Over-relaxed ADMM on the split ``z = D h`` (scaled form, penalty ``ρ``,
    relaxation ``α``)::

        h ← argmin ‖D h − (z − u)‖² + (λ/ρ) R(h)    the problem's least-squares method (FFT, DCT, CG)
        r ← α D h + (1 − α) z
        z ← Π_C((g + ρ (r + u)) / (1 + ρ))          per pixel, `heightrecon._cells.project`
        u ← u + r − z

    from ``h = h_LS``; ``λ R`` is least squares' own regularizer (centred differences), so the
    objective is least squares' with the cells added. Where the forward model copies a
    derivative (a free boundary), the copied slope is held in both pixels' cells
    (`heightrecon._cells.couple_copies`). Pixels whose ``N2`` code means level slopes (the
    truncating rule's top code) are met exactly by equal heights across their equations
    (`heightrecon._cells.equalize`), which ``D h`` reaches only in the limit; every `SNAP_EVERY`
    steps and at the last, so are near-level equations at pixels whose cell holds level slopes at
    its edge (`level_snap`). The
    loop stops when a share `fraction` of the pixels re-encodes or after `max_steps` steps;
    `Reconstruction.reencoded` is the share that does, `converged` says it reached `fraction`,
    `iterations` counts the steps and `solver_residual` is ``‖D h − z‖ / ‖z‖``.

    **Last pass.** Where the loop ends short of `fraction` (near-level regions of rounded maps,
    16-bit maps), one-sided and centred differences have one more step, exact where it converges:
    each slope is a multiple of a difference of two heights, so the cells, read at the current
    slopes, are difference constraints, and the heights nearest the loop's that meet them are
    shortest paths (`heightrecon._feasible`, Bellman–Ford, run twice, the second time from the new
    slopes; where the slopes it reads first leave the constraints no solution, the heights are
    first moved into the cells' bounding boxes, which every consistent height meets), then its
    near-level equations are made level as in the loop. Its heights replace the
    loop's where the relaxation converged (no negative cycle within `feasibility_sweeps` sweeps)
    and they re-encode more pixels. Where a map is still short of `fraction`, its heights are then
    moved one at a time, each where that gives back more of the codes that read it
    (`heightrecon._polish`): exact by construction (a move is taken only where re-encoding counts
    more codes), and local, so it also moves the heights whose own pixels have a solution where
    the constraints of all the pixels together have none. The moves follow the loop under the
    smoothed operators too (Sobel's, Scharr's, Prewitt's), which have no pass; not under the
    spectral derivative, whose slopes read whole lines. Called eagerly, the pass and the moves
    are each a further compiled call, made only for maps that the stage before leaves short
    (halving the first call's compile time on the others); under `jax.jit` they are conditionals
    inside the one program.

    **Noisy maps.** The method is for maps whose only error is their quantization. The codes of a
    noisy map are no height's, the loop stops at `max_steps` short of `fraction`, and its last
    iterate re-encodes fewer pixels than least squares does (measured: 0.5–7 % against 2–18 % at
    8 bits, 0 against 0 at 16 bits, with noise 0.01–0.03 on the normals) while its error grows to
    3–22 times least squares'. There the result is least squares' heights (their level groups
    made level), with `converged` False and their own `reencoded`.

    **Gradients** are those of least squares (straight-through): the cells are constant between
    code boundaries, so the constrained solution moves with ``g`` only through the pixels that
    its cells leave free, and at a code boundary it jumps. ``jax.grad`` through this method
    returns the gradient of the least-squares height ``h_LS`` of the same problem, a smooth
    surrogate for pipelines; the heights themselves are the consistent ones.

    - `least_squares`: the method of each ``h`` step; `None` picks it as ``method="auto"`` does.
    - `penalty`: ``ρ``; the steps' regularizer weight (centred differences) is least squares'
      divided by it, so the objective stays least squares' own (CG lowers it where that weight
      would fall below what it resolves, see `_step_method`).
    - `relaxation`: the over-relaxation ``α`` of the projection step, in ``(0, 2)``.
    - `max_steps`: the most ADMM steps (each one least-squares solve).
    - `fraction`: the share of pixels that must re-encode: the loop stops there, and `converged`
      says it was reached (1 for every pixel that can).
    - `rtol`: go on until the ADMM residual ``‖D h − z‖ / ‖z‖`` is below it as well, towards the
      constrained optimum itself; `None` (the default) stops at the first step at which `fraction`
      is met, which is in the consistent set (or nearly) but short of its point nearest ``g``.
    - `level_snap`: every few steps and at the last, equations whose slope is within this part of
      a code step of level, at pixels whose cell holds level slopes, are made exactly level where
      that re-encodes more pixels.
    - `margin`: the part of a code step kept clear inside each end of a code's interval, so that
      the result re-encodes in the working precision.
    - `feasibility_sweeps`: the most Bellman–Ford sweeps of each relaxation of the last pass; 0
      leaves the pass out.
    - `polish_sweeps`: the most sweeps of single-height moves after the last pass (each visits
      every height once); 0 leaves them out, and maps of more than `POLISH_PIXELS` (1024²) pixels
      have none (their tables would cost seconds and gigabytes on the host).

    Needs the map's codes (integer input, or decoded normals with `bits` and `rounding`), no
    `boundary_heights`, and float64 for 16-bit maps (float32 cannot resolve their cells near
    level). Every scheme and boundary rule works, and weights (which weigh ``‖D h − g‖²`` pixel by
    pixel) and masks (not with the spectral derivative, which reads whole rows). Since it finds a
    height whose map is the given one, it also tells whether an operator explains a map's bytes at
    all: `reencoded` 1 under two operators means that the map cannot tell them apart.
    """

    least_squares: AbstractMethod | None = None
    penalty: float = 3.0
    relaxation: float = 1.5
    max_steps: int = eqx.field(default=50, static=True)
    fraction: float = 0.999
    margin: float = 0.01
    level_snap: float = 0.1
    rtol: float | None = None
    feasibility_sweeps: int = eqx.field(default=100, static=True)
    polish_sweeps: int = eqx.field(default=10, static=True)
    name: ClassVar[str] = "consistent"
    reads_codes: ClassVar[bool] = True
    staged: ClassVar[bool] = True

    def __check_init__(self):
        if not (np.isfinite(self.penalty) and self.penalty > 0):
            raise ValueError(f"penalty must be a positive number; got {self.penalty!r}.")
        if not 0 < self.relaxation < 2:
            raise ValueError(f"relaxation must lie in (0, 2); got {self.relaxation!r}.")
        if not (isinstance(self.max_steps, int) and self.max_steps >= 1):
            raise ValueError(f"max_steps must be a positive integer; got {self.max_steps!r}.")
        if not 0 <= self.fraction <= 1:
            raise ValueError(f"fraction must lie in [0, 1]; got {self.fraction!r}.")
        if self.rtol is not None and not (np.isfinite(self.rtol) and self.rtol > 0):
            raise ValueError(f"rtol must be a positive number or None; got {self.rtol!r}.")
        if not (isinstance(self.feasibility_sweeps, int) and self.feasibility_sweeps >= 0):
            raise ValueError(f"feasibility_sweeps must be a non-negative integer; got {self.feasibility_sweeps!r}.")
        if not (isinstance(self.polish_sweeps, int) and self.polish_sweeps >= 0):
            raise ValueError(f"polish_sweeps must be a non-negative integer; got {self.polish_sweeps!r}.")
        if not 0 <= self.margin < 0.5:
            raise ValueError(f"margin must lie in [0, 0.5); got {self.margin!r}.")
        if isinstance(self.least_squares, Consistent):
            raise ValueError("least_squares must be a least-squares method such as FFT() or CG(), not Consistent.")

    def check(self, problem: Problem) -> None:
        if problem.storage is None:
            raise ValueError(
                "method 'consistent' needs the map's codes: pass the integer codes (uint8, uint16), or "
                "the decoded normals with bits= (and rounding=) as they were stored."
            )
        if problem.boundary_heights is not None:
            raise ValueError("method 'consistent' takes no boundary_heights; use method='auto'.")
        refuse_prior(problem, self.name)
        if problem.storage[0] > 8 and jnp.dtype(problem.p.dtype) != jnp.float64:
            raise ValueError(
                f"method 'consistent' needs float64 for {problem.storage[0]}-bit maps: float32 tells N2 from 1 "
                "only for slopes above about 1e-3, a third of such a code's cell near level, so the cells "
                "cannot be met. Enable float64 (jax.config.update('jax_enable_x64', True)), or use method='auto'."
            )
        if problem.p.ndim < 2:
            raise ValueError("method 'consistent' needs a map of shape (..., H, W, 3).")
        inner = self.inner(problem)
        if problem.p.ndim > 2 and isinstance(inner, CG):
            reason = (
                "a mask"
                if problem.mask is not None
                else "weights"
                if problem.weights_p is not None
                else f"the {problem.disc.scheme}/{problem.disc.boundary} rule"
            )
            refuse_stack(problem, self.name, f" here: with {reason} its steps are CG solves")
        inner.check(_inner_outline(problem))

    def solve(self, problem: Problem) -> Reconstruction:
        search = self._search(problem)
        while self._passes(problem) and search.stage < LAST_STAGE:
            search = jax.lax.cond(
                search.wants_pass,
                lambda s: self._next(problem, s),
                lambda s: dataclasses.replace(s, stage=s.stage + 1),
                search,
            )
        return self._reconstruction(problem, search)

    def first_stage(self, problem: Problem) -> tuple[Reconstruction, _Search]:
        """The loop's result, and its state, whose `wants_pass` says whether `next_stage` has maps
        to move (`AbstractMethod.staged`)."""
        search = self._search(problem)
        return self._reconstruction(problem, search), search

    def next_stage(self, problem: Problem, stage: _Search) -> tuple[Reconstruction, _Search]:
        """The result after the stage that follows `stage` (the last pass after the loop, the
        single-height moves after the pass), and the state after it."""
        search = self._next(problem, stage)
        return self._reconstruction(problem, search), search

    def _next(self, problem: Problem, search: _Search) -> _Search:
        if search.stage == 0:
            moved = self._last_pass(problem, search) if self._relaxes(problem) else search
            wants = self._polishes(problem) & jnp.any((moved.reencoded < self.fraction) & ~moved.fell_back)
        else:
            moved = self._polished(problem, search) if self._polishes(problem) else search
            wants = jnp.asarray(False)
        return dataclasses.replace(moved, wants_pass=wants, stage=search.stage + 1)

    def _passes(self, problem: Problem) -> bool:
        """Whether a later stage exists for `problem`: the pass or the moves."""
        return self._relaxes(problem) or self._polishes(problem)

    def _relaxes(self, problem: Problem) -> bool:
        """Whether the last pass runs for `problem`: differences of two heights, and sweeps."""
        return problem.disc.scheme in GRAPH_SCHEMES and self.feasibility_sweeps > 0

    def _polishes(self, problem: Problem) -> bool:
        """Whether the single-height moves run for `problem`: a local operator (not the spectral
        derivative), sweeps, and at most `POLISH_PIXELS` pixels."""
        height, width = problem.shape
        local = problem.disc.scheme in GRAPH_SCHEMES or problem.disc.scheme in SMOOTHING
        return local and self.polish_sweeps > 0 and height * width <= POLISH_PIXELS

    def inner(self, problem: Problem) -> AbstractMethod:
        """The least-squares method of each step."""
        if self.least_squares is not None:
            return self.least_squares
        from .._reconstruct import choose_method

        return choose_method(_inner_outline(problem))

    def _codes(self, problem: Problem) -> jax.Array:
        """The map's codes: given, or (decoded normals given) the cells' centres re-encoded."""
        assert problem.storage is not None
        if problem.codes is not None:
            return problem.codes
        assert problem.normals is not None
        bits, rounding = problem.storage
        return encode_codes(problem.normals.astype(problem.p.dtype), bits, rounding)

    def _level_groups(self, problem: Problem, codes: jax.Array) -> jax.Array | None:
        """The groups of pixels whose codes mean level slopes, joined by their equations: equal
        heights over each meet those codes exactly. Only the truncating rule has a code of level
        slopes alone (the rounding rule has no groups to join before the snap), and equal heights
        make a difference level only for one-sided and centred differences (a smoothed or spectral
        operator's slope reads more samples than two, and is left to the iteration)."""
        assert problem.storage is not None
        bits, rounding = problem.storage[0], cast(Rounding, problem.storage[1])
        if rounding != "truncate" or problem.disc.scheme not in GRAPH_SCHEMES:
            return None
        level = level_pixels(codes, bits, rounding)
        return flat_groups(level, level, problem.disc, None if problem.mask is None else problem.mask.array)

    def _settling(self, problem: Problem, codes: jax.Array, groups: jax.Array | None):
        """The function that makes heights' level `groups` equal (and, asked to snap, their
        near-level equations level), returning them and the share of pixels they re-encode."""
        assert problem.storage is not None
        bits, rounding = problem.storage[0], cast(Rounding, problem.storage[1])
        disc, dtype = problem.disc, problem.p.dtype
        mask = None if problem.mask is None else problem.mask.array
        cells = code_cells(codes, bits, rounding, dtype, self.margin)
        level = level_pixels(codes, bits, rounding)
        joins = disc.scheme in GRAPH_SCHEMES
        quantization_step = 2 / (2**bits - 1)
        share_reencoded = functools.partial(self._share, problem, codes)

        allowed_x, allowed_y = level_allowed(cells)
        near = self.level_snap * quantization_step

        def settled(h, snap=True):
            """`h` with its level groups equal, and its share that re-encodes. Where a pixel's cell
            holds level slopes only at its edge (the rounding rule's code 2^(b-1)), or the loops of
            a flat region force them, ADMM reaches level only in the limit, a rounding error on
            the wrong side of the edge: with `snap`, equations within `level_snap` of a step of
            level there are made level exactly too, where that re-encodes more."""
            plain = equalize(h, groups)
            plain_share = share_reencoded(plain)

            def snapped(_):
                dp, dq = gradient(h, disc, fill=True)
                link_x = level | (allowed_x & (jnp.abs(dp) < near))
                link_y = level | (allowed_y & (jnp.abs(dq) < near))
                joined = equalize(h, flat_groups(link_x, link_y, disc, mask))
                share = share_reencoded(joined)
                better = share > plain_share
                return jnp.where(_over_maps(better, h), joined, plain), jnp.maximum(share, plain_share)

            if not joins:
                return plain, plain_share
            wanted = jnp.any(plain_share < self.fraction) & snap
            return jax.lax.cond(wanted, snapped, lambda _: (plain, plain_share), None)

        return settled

    def _search(self, problem: Problem) -> _Search:
        """The ADMM loop from least squares, to `fraction` or `max_steps`."""
        assert problem.storage is not None
        bits, rounding = problem.storage[0], cast(Rounding, problem.storage[1])
        disc, dtype = problem.disc, problem.p.dtype
        codes = self._codes(problem)
        mask = None if problem.mask is None else problem.mask.array
        cells = code_cells(codes, bits, rounding, dtype, self.margin)
        groups = self._level_groups(problem, codes)
        settled = self._settling(problem, codes, groups)
        inner = self.inner(problem)
        outline = _inner_outline(problem)
        stepper, penalty = _step_method(inner, outline, self.penalty)
        g_p, g_q = problem.p, problem.q
        w_p = jnp.ones((), dtype) if problem.weights_p is None else problem.weights_p
        w_q = jnp.ones((), dtype) if problem.weights_q is None else problem.weights_q
        rho = jnp.asarray(penalty, dtype)
        alpha = jnp.asarray(self.relaxation, dtype)
        sign = disc.normal_sign

        valid_x, valid_y = valid_mask(disc, problem.shape, mask)

        def least_squares(p, q, method=stepper):
            h = method.solve(dataclasses.replace(outline, p=p, q=q)).height
            return h if mask is None else jnp.where(mask, h, 0)  # no NaN outside into the steps

        def z_step(h, u_p, u_q, previous, alpha):
            dp, dq = gradient(h, disc, fill=True)
            if mask is not None:  # only counting equations enter the steps
                dp, dq = jnp.where(valid_x, dp, 0), jnp.where(valid_y, dq, 0)
            # Over-relaxation: the projection reads α D h + (1 − α) z, which reaches the same
            # fixed point in fewer steps (α = 1 at the start, where there is no z yet).
            r_p, r_q = alpha * dp + (1 - alpha) * previous[0], alpha * dq + (1 - alpha) * previous[1]
            target_p = (w_p * g_p + rho * (r_p + u_p)) / (w_p + rho)
            target_q = (w_q * g_q + rho * (r_q + u_q)) / (w_q + rho)
            z_p, z_q = couple_copies(*project(target_p, target_q, cells, sign), cells, sign, disc)
            if mask is not None:
                z_p, z_q = jnp.where(valid_x, z_p, 0), jnp.where(valid_y, z_q, 0)
            return dp, dq, r_p, r_q, z_p, z_q

        def relative_residual(dp, dq, z_p, z_q):
            primal = jnp.sqrt(_sum_squares(dp - z_p) + _sum_squares(dq - z_q))
            return primal / jnp.maximum(jnp.sqrt(_sum_squares(z_p) + _sum_squares(z_q)), jnp.finfo(dtype).tiny)

        h_ls = least_squares(g_p, g_q, inner)
        zero = jnp.zeros_like(g_p)

        # Step 0 is least squares' own: its height h_ls, its projection (α = 1, u = 0) and its
        # settling. It runs in the loop's body, so that the projection and the settling (the
        # largest parts of the program) are compiled once, not once before the loop and again in it.
        def step(state):
            k, h, z_p, z_q, u_p, u_q, *_, settled_ls, ls_share = state
            first = k == 0
            h = jax.lax.cond(first, lambda: h_ls, lambda: least_squares(z_p - u_p, z_q - u_q))
            dp, dq, r_p, r_q, z_p, z_q = z_step(h, u_p, u_q, (z_p, z_q), jnp.where(first, 1, alpha))
            u_p, u_q = jnp.where(first, 0, u_p + r_p - z_p), jnp.where(first, 0, u_q + r_q - z_q)
            # The snap joins components on the host: at the start, every SNAP_EVERY steps (not
            # each one), and on the last (the loop ends short of `fraction` only at max_steps).
            settled_h, share = settled(h, first | (k % SNAP_EVERY == 0) | (k >= self.max_steps))
            settled_ls = jnp.where(first, settled_h, settled_ls)
            ls_share = jnp.where(first, share, ls_share)
            residual = relative_residual(dp, dq, z_p, z_q)
            return k + 1, h, z_p, z_q, u_p, u_q, settled_h, share, residual, settled_ls, ls_share

        def unfinished(state):
            k, share, residual = state[0], state[7], state[8]
            going = jnp.any(share < self.fraction)
            if self.rtol is not None:
                going = going | jnp.any(residual > self.rtol)
            return (k == 0) | ((k <= self.max_steps) & going)

        none = jnp.zeros(g_p.shape[:-2], dtype)  # per map, filled by step 0
        start = (jnp.asarray(0), h_ls, zero, zero, zero, zero, h_ls, none, none, h_ls, none)
        k, _, _, _, _, _, h, share, residual, settled_ls, ls_share = jax.lax.while_loop(unfinished, step, start)
        steps = k - 1
        # Codes that no height gives (a noisy map) leave the loop short of `fraction` with fewer
        # pixels re-encoding than least squares gives: then least squares is the answer.
        fell_back = (share < self.fraction) & (share <= ls_share)
        h, share = jnp.where(_over_maps(fell_back, h), settled_ls, h), jnp.where(fell_back, ls_share, share)
        wants = jnp.any((share < self.fraction) & ~fell_back) if self._passes(problem) else jnp.asarray(False)
        return _Search(h, h_ls, share, fell_back, steps, residual, wants, groups)

    def _stage_inputs(self, problem: Problem, search: _Search):
        """What the last pass and the moves read: the map's storage rule, its mask, its codes,
        their cells with the pass's margin (`FEASIBLE_MARGIN`; none at a level end), and the maps
        still short of `fraction` (not those given back to least squares)."""
        assert problem.storage is not None
        bits, rounding = problem.storage[0], cast(Rounding, problem.storage[1])
        mask = None if problem.mask is None else problem.mask.array
        codes, dtype = self._codes(problem), search.height.dtype
        cells = code_cells(codes, bits, rounding, dtype, FEASIBLE_MARGIN[np.dtype(dtype)], zero_ends=True)
        wanted = (search.reencoded < self.fraction) & ~search.fell_back
        return bits, rounding, mask, codes, cells, wanted

    def _last_pass(self, problem: Problem, search: _Search) -> _Search:
        """`search` with its heights moved into their cells as difference constraints
        (`heightrecon._feasible`), for the maps the loop left short of `fraction` (not those it gave
        back to least squares), then settled (near-level equations made level): where the
        relaxation converges and that re-encodes more pixels. The cells keep their ends at a level
        component without a margin (a slope of exactly 0 meets them in any precision, and the snap
        makes them exactly 0)."""
        _, _, mask, codes, cells, wanted = self._stage_inputs(problem, search)
        h, share = search.height, search.reencoded
        shape = h.shape[-2:]
        flat_cells = jax.tree.map(lambda x: x.reshape((-1, *shape)), cells)
        one = lambda heights, cell: feasible_heights(  # noqa: E731
            heights, cell, problem.disc, mask, max_sweeps=self.feasibility_sweeps
        )
        # One map at a time: under vmap the relaxation's conditional steps would all run.
        moved, solved = jax.lax.map(lambda pair: one(*pair), (h.reshape((-1, *shape)), flat_cells))
        moved, solved = moved.reshape(h.shape), solved.reshape(share.shape)
        moved, moved_share = self._settling(problem, codes, search.groups)(moved)
        better = wanted & solved & (moved_share > share)
        h, share = jnp.where(_over_maps(better, h), moved, h), jnp.where(better, moved_share, share)
        return dataclasses.replace(search, height=h, reencoded=share)

    def _polished(self, problem: Problem, search: _Search) -> _Search:
        """`search` with the heights of the maps still short of `fraction` (not those given back to
        least squares) moved one at a time where that re-encodes more pixels
        (`heightrecon._polish`), and the share that then does."""
        bits, rounding, mask, codes, cells, wanted = self._stage_inputs(problem, search)
        h, share = search.height, search.reencoded
        shape = h.shape[-2:]
        flat = lambda x, inner: x.reshape((-1, *shape, *inner))  # noqa: E731

        def one(args):
            heights, map_codes, cell, go = args
            move = lambda x: polish(  # noqa: E731
                x, map_codes, cell, problem.disc, mask, bits, rounding, max_sweeps=self.polish_sweeps
            )
            return jax.lax.cond(go, move, lambda x: x, heights)

        flat_cells = jax.tree.map(lambda x: flat(x, ()), cells)
        map_codes = jnp.broadcast_to(codes, (*h.shape, 3))
        polished = jax.lax.map(one, (flat(h, ()), flat(map_codes, (3,)), flat_cells, wanted.reshape(-1)))
        polished = polished.reshape(h.shape)
        share = jnp.where(wanted, self._share(problem, codes, polished), share)
        return dataclasses.replace(search, height=polished, reencoded=share)

    def _share(self, problem: Problem, codes: jax.Array, h: jax.Array) -> jax.Array:
        """The share of the counted pixels (`counted_pixels`) whose codes heights `h` give back."""
        assert problem.storage is not None
        bits, rounding = problem.storage[0], cast(Rounding, problem.storage[1])
        mask = None if problem.mask is None else problem.mask.array
        counted = counted_pixels(problem.disc, problem.shape, mask)
        exact = reencodes(h, codes, problem.disc, bits, rounding)
        if counted is None:
            return jnp.mean(exact, axis=(-2, -1), dtype=h.dtype)
        return jnp.sum(exact & counted, axis=(-2, -1), dtype=h.dtype) / int(counted.sum())

    def _reconstruction(self, problem: Problem, search: _Search) -> Reconstruction:
        h, h_ls = search.height, search.least_squares
        mask = None if problem.mask is None else problem.mask.array
        if mask is not None:
            h, h_ls = jnp.where(mask, h, jnp.nan), jnp.where(mask, h_ls, jnp.nan)
        h = h_ls + jax.lax.stop_gradient(h - h_ls)  # straight-through: least squares' derivative
        batch = problem.p.shape[:-2]
        return finish(
            h,
            problem,
            method=self.name,
            gauge=f"{self.inner(problem).name} least squares' gauge, moved into the codes' cells",
            converged=search.reencoded >= self.fraction,
            iterations=jnp.broadcast_to(search.steps, batch).astype(jnp.int32),
            solver_residual=search.residual,
            reencoded=search.reencoded,
        )


#: The part of a code step the difference constraints keep clear inside each end of a cell. The
#: truth's own slopes lie that close to an end at a share of pixels a few times the margin, and
#: those constraints exclude it (rounded 8-bit peaks, 128²: 3.1 % at the loop's 0.01, 0.4 % at
#: 1e-3), which the relaxation must find other heights for; too thin a margin leaves a height on a
#: cell's end to the working precision. The relaxed heights of such a map at 256² re-encoded in
#: float32 at 99.976 % (1e-2), 99.988 % (1e-3) and 99.980 % (1e-5), from the loop's 99.600 %.
#: Float64 resolves far thinner margins (a code step at 16 bits is 1e11 of its rounding units),
#: and there the margin's exclusions decided: on the 16-bit sphere cap (one-sided, extrapolating,
#: 512²) the truth's slopes lay within 1e-3 of 826 box ends and the constraints had no solution
#: (99.80 % re-encoded); at 1e-4, 1e-5 and 1e-6 the pass converges: 99.983 %, 99.962 %, 99.948 %.
#: Over the consistency suite's 16-bit maps, 1e-4 cost the others at most 0.006 points at 512² and
#: 0.043 on the 96² sphere cap (1e-6: 0.035 and 0.043).
FEASIBLE_MARGIN = {np.dtype(np.float32): 1e-3, np.dtype(np.float64): 1e-4}

#: The largest map (pixels) whose last pass ends with single-height moves. Their tables are
#: built on the host once per rule and shape: for one-sided differences with linear extrapolation,
#: 1.9 s and 112 MiB at 1024² (417 MiB at the peak), 9.9 s and 448 MiB at 2048² (1.7 GiB at the
#: peak), 47 s and 1.8 GiB at 4096² (9 GiB at the peak).
POLISH_PIXELS = 1 << 20

#: The stages after the loop: the last pass, then the single-height moves (`_Search.stage`).
LAST_STAGE = 2

#: The ADMM steps between two level snaps (each joins components on the host).
SNAP_EVERY = 5


def _step_method(method: AbstractMethod, problem: Problem, penalty: float) -> tuple[AbstractMethod, float]:
    """The method of each step and the penalty ``ρ`` it allows.

    Each step minimizes ``‖D h − v‖² + (λ/ρ) R(h)``, so that the ADMM's objective is
    ``½‖z − g‖² + ½ λ R(h)``, least squares' own. CG resolves no weight below its floor in the
    working precision (`CG.weight_floor`): there ``ρ`` is lowered until ``λ/ρ`` meets it (to 1
    where ``λ`` is at the floor, in float32)."""
    if not isinstance(method, (FFT, CG)):
        return method, penalty
    weight = method.weight(problem)
    if weight == 0:
        return method, penalty
    if isinstance(method, CG):
        penalty = max(1.0, min(penalty, weight / method.weight_floor(problem)))
    if penalty == 1:
        return method, penalty
    return dataclasses.replace(method, regularization=weight / penalty), penalty


def _inner_outline(problem: Problem) -> Problem:
    """The unweighted least-squares problem of each step, on the same grid, mask and rule."""
    return dataclasses.replace(
        problem, weights_p=None, weights_q=None, free_constants=None, normals=None, decode=None, codes=None
    )


def _over_maps(flag: jax.Array, h: jax.Array) -> jax.Array:
    """A per-map flag ``(...)`` broadcast over the map's pixels ``(..., H, W)``."""
    return flag[..., None, None]


def _sum_squares(x: jax.Array) -> jax.Array:
    return jnp.sum(x * x, axis=(-2, -1))
