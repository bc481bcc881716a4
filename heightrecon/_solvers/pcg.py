"""Preconditioned conjugate gradients as a `lineax` solver: one operator and one preconditioner
application per step, stopping on the preconditioned residual."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import lineax as lx


class PreconditionedCG(lx.AbstractLinearSolver):
    """Conjugate gradients for ``A y = b``, ``A`` symmetric positive definite, preconditioned by a
    symmetric positive definite ``M ≈ A⁻¹`` (the `options` entry ``"preconditioner"``, a lineax
    operator).

    Stops when ``‖r‖_M ≤ rtol ‖b‖_M``, with ``‖r‖²_M = rᵀ M r``: the quantity the iteration already
    forms (``γ = zᵀ r``), and when ``M`` is close to ``A⁻¹`` close to the ``A``-norm of the error, so
    that smooth error modes with a small residual are not taken for converged. The start is
    ``y = 0``, or the `options` entry ``"y0"``: from there the reference ``‖b‖²_M``, the estimate
    of ``‖b‖²_{A⁻¹}``, is replaced by the lower bound of that the start gives,
    ``2 y₀ᵀb − y₀ᵀA y₀``, short of it by ``‖y₀ − y‖²_A`` (so the test is at least as strict as
    against ``‖b‖_{A⁻¹}`` itself, the stricter the further the start is off), which saves an
    application of ``M`` (a multigrid cycle). Where the bound is not positive the start is no
    nearer ``y`` in the ``A``-norm than 0 is, and the iteration starts from 0 instead (so ``M``
    is traced once, in the loop: a second trace of a multigrid cycle compiles as long as the
    first). The tolerance is tested before each step, so `max_steps` steps that end within it
    still report ``max_steps_reached``. The residual is updated by the recurrence: a few tens of
    steps do not drift in float32, and the caller checks the true residual of the answer.

    Used through `lineax.linear_solve`, which differentiates the solve implicitly (a second solve
    with the transposed system and the same preconditioner), never through the iterations.

    - `rtol`: relative tolerance on the preconditioned residual.
    - `max_steps`: iteration limit; reaching it is reported as ``max_steps_reached``.
    """

    rtol: float
    max_steps: int

    def init(self, operator: lx.AbstractLinearOperator, options: dict[str, Any]):
        if not lx.is_positive_semidefinite(operator):
            raise ValueError("PreconditionedCG needs an operator tagged positive (semi)definite.")
        if "preconditioner" not in options:
            raise ValueError("PreconditionedCG needs options={'preconditioner': M}.")
        return operator

    def compute(self, state, vector, options):
        operator, precondition = state, options["preconditioner"]
        zero = jnp.zeros((), vector.dtype)
        warm = options.get("y0")

        # Each step preconditions its residual first and tests it, so one trace of each operator
        # serves the whole loop; the step that meets the tolerance changes nothing.
        def step_once(carry):
            y, r, p, gamma_before, threshold, _, step = carry
            z = precondition.mv(r)
            gamma = jnp.vdot(z, r)
            threshold = jnp.where(cold & (step == 0), self.rtol**2 * gamma, threshold)
            done = (gamma <= threshold) | ~jnp.isfinite(gamma)
            p = z + jnp.where(step == 0, zero, gamma / gamma_before) * p
            a_p = operator.mv(p)
            alpha = jnp.where(done, zero, gamma / jnp.vdot(p, a_p))
            return y + alpha * p, r - alpha * a_p, p, gamma, threshold, done, step + (~done).astype(step.dtype)

        def keep_going(carry):
            *_, done, step = carry
            return ~done & (step < self.max_steps)

        if warm is None:
            y0, r0, threshold0, cold = jnp.zeros_like(vector), vector, zero, jnp.asarray(True)
        else:
            y0 = jax.lax.stop_gradient(warm).astype(vector.dtype)
            r0 = vector - operator.mv(y0)
            # ‖b‖²_M estimates ‖b‖²_{A⁻¹}, which the start bounds from below without applying M:
            # 2 y₀ᵀb − y₀ᵀA y₀ = y₀ᵀ(b + r₀), short of it by the start's error in the A-norm.
            energy = jnp.vdot(y0, vector + r0)
            cold = ~(energy > 0)
            y0, r0 = jnp.where(cold, 0, y0), jnp.where(cold, vector, r0)
            threshold0 = jnp.where(cold, zero, self.rtol**2 * energy)
        start = (y0, r0, jnp.zeros_like(vector), zero, threshold0, jnp.asarray(False), jnp.asarray(0, jnp.int32))
        y, _, _, gamma, threshold, _, steps = jax.lax.while_loop(keep_going, step_once, start)
        result = lx.RESULTS.where(
            gamma <= threshold,
            lx.RESULTS.successful,
            lx.RESULTS.where(jnp.isfinite(gamma), lx.RESULTS.max_steps_reached, lx.RESULTS.breakdown),
        )
        return y, result, {"num_steps": steps, "max_steps": self.max_steps}

    def transpose(self, state, options):
        return state.transpose(), {"preconditioner": options["preconditioner"].transpose()}

    def conj(self, state, options):
        return lx.conj(state), {"preconditioner": lx.conj(options["preconditioner"])}

    def assume_full_rank(self) -> bool:
        return True
