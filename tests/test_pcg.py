"""`PreconditionedCG` on small dense systems against `numpy.linalg.solve`: the answer, the stopping
rule, the reported failures and implicit differentiation through `lineax.linear_solve`."""

import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import pytest

from heightrecon._solvers.pcg import PreconditionedCG

pytestmark = pytest.mark.usefixtures("x64")


def spd_system(n=12, seed=0):
    rng = np.random.default_rng(seed)
    q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    a = q @ np.diag(np.logspace(0, 3, n)) @ q.T
    return a, rng.standard_normal(n)


def operators(a, preconditioner):
    tag = lx.positive_semidefinite_tag
    return (lx.MatrixLinearOperator(jnp.asarray(a), tag), lx.MatrixLinearOperator(jnp.asarray(preconditioner), tag))


@pytest.mark.parametrize("preconditioner", ("identity", "jacobi", "exact"))
def test_solves_against_dense(preconditioner):
    a, b = spd_system()
    m = {"identity": np.eye(len(b)), "jacobi": np.diag(1 / np.diag(a)), "exact": np.linalg.inv(a)}
    operator, m_operator = operators(a, m[preconditioner])
    solution = lx.linear_solve(
        operator,
        jnp.asarray(b),
        PreconditionedCG(rtol=1e-12, max_steps=100),
        options={"preconditioner": m_operator},
        throw=False,
    )
    assert solution.result == lx.RESULTS.successful
    np.testing.assert_allclose(solution.value, np.linalg.solve(a, b), rtol=1e-9)
    if preconditioner == "exact":  # M = A⁻¹: the first step is the answer
        assert int(solution.stats["num_steps"]) == 1


def test_stopping_rule_is_the_preconditioned_residual():
    """It stops at the first step with ‖r‖_M ≤ rtol ‖b‖_M, computed here from the dense matrices."""
    a, b = spd_system(seed=1)
    m = np.diag(1 / np.diag(a))
    operator, preconditioner = operators(a, m)
    rtol = 1e-4
    solution = lx.linear_solve(
        operator,
        jnp.asarray(b),
        PreconditionedCG(rtol=rtol, max_steps=100),
        options={"preconditioner": preconditioner},
        throw=False,
    )
    r = b - a @ np.asarray(solution.value)
    assert np.sqrt(r @ m @ r) <= rtol * np.sqrt(b @ m @ b) * (1 + 1e-6)
    steps = int(solution.stats["num_steps"])
    fewer = lx.linear_solve(
        operator,
        jnp.asarray(b),
        PreconditionedCG(rtol=rtol, max_steps=steps - 1),
        options={"preconditioner": preconditioner},
        throw=False,
    )
    r = b - a @ np.asarray(fewer.value)
    assert fewer.result == lx.RESULTS.max_steps_reached
    assert np.sqrt(r @ m @ r) > rtol * np.sqrt(b @ m @ b)


def _warm_solve(a, b, m, start, rtol, max_steps=100):
    operator, preconditioner = operators(a, m)
    return lx.linear_solve(
        operator,
        jnp.asarray(b),
        PreconditionedCG(rtol=rtol, max_steps=max_steps),
        options={"preconditioner": preconditioner, "y0": jnp.asarray(start)},
        throw=False,
    )


def test_a_warm_start_tests_against_the_energy_it_bounds():
    """From a start ``y₀`` the reference is ``2 y₀ᵀb − y₀ᵀA y₀``, which is at most ``bᵀA⁻¹b``
    (both from the dense matrices): it stops at the first step within rtol of that, and where
    the bound is not positive (a start on the wrong side, no nearer the answer than 0) it starts
    from 0 and tests against ``‖b‖_M``."""
    a, b = spd_system(seed=2)
    m = np.diag(1 / np.diag(a))
    exact = np.linalg.solve(a, b)
    rng = np.random.default_rng(3)
    start = exact + 0.05 * np.linalg.norm(exact) * rng.standard_normal(len(b)) / np.sqrt(len(b))
    bound = 2 * start @ b - start @ a @ start
    assert 0 < bound <= b @ exact
    rtol = 1e-4
    solution = _warm_solve(a, b, m, start, rtol)
    assert solution.result == lx.RESULTS.successful
    steps = int(solution.stats["num_steps"])
    r = b - a @ np.asarray(solution.value)
    assert np.sqrt(r @ m @ r) <= rtol * np.sqrt(bound) * (1 + 1e-6)
    r = b - a @ np.asarray(_warm_solve(a, b, m, start, rtol, max_steps=steps - 1).value)
    assert np.sqrt(r @ m @ r) > rtol * np.sqrt(bound)

    wrong_side = -exact  # 2 y₀ᵀb − y₀ᵀA y₀ = −3 bᵀA⁻¹b
    solution = _warm_solve(a, b, m, wrong_side, rtol)
    steps = int(solution.stats["num_steps"])
    r = b - a @ np.asarray(solution.value)
    assert np.sqrt(r @ m @ r) <= rtol * np.sqrt(b @ m @ b) * (1 + 1e-6)
    r = b - a @ np.asarray(_warm_solve(a, b, m, wrong_side, rtol, max_steps=steps - 1).value)
    assert np.sqrt(r @ m @ r) > rtol * np.sqrt(b @ m @ b)
    # From 0, its first step is the preconditioned steepest descent step from 0.
    first = _warm_solve(a, b, m, wrong_side, rtol, max_steps=1).value
    z = m @ b
    np.testing.assert_allclose(first, (z @ b) / (z @ a @ z) * z, rtol=1e-10)


def test_zero_rhs_and_nonfinite_input():
    a, b = spd_system(seed=2)
    operator, preconditioner = operators(a, np.eye(len(b)))
    solver = PreconditionedCG(rtol=1e-10, max_steps=50)
    zero = lx.linear_solve(operator, jnp.zeros(len(b)), solver, options={"preconditioner": preconditioner}, throw=False)
    assert zero.result == lx.RESULTS.successful and int(zero.stats["num_steps"]) == 0
    np.testing.assert_array_equal(zero.value, 0)
    broken = lx.linear_solve(
        operator, jnp.asarray(b).at[0].set(jnp.nan), solver, options={"preconditioner": preconditioner}, throw=False
    )
    assert broken.result == lx.RESULTS.breakdown and int(broken.stats["num_steps"]) == 0


def test_gradient_through_the_solve():
    """d/db of c·A⁻¹b is A⁻¹c, and d/dA is -(A⁻¹c)(A⁻¹b)ᵀ: implicit differentiation, checked
    against the dense formulas."""
    a, b = spd_system(seed=3)
    c = np.random.default_rng(4).standard_normal(len(b))
    m = jnp.asarray(np.diag(1 / np.diag(a)))

    def objective(a, b):
        tag = lx.positive_semidefinite_tag
        solution = lx.linear_solve(
            lx.MatrixLinearOperator(a, tag),
            b,
            PreconditionedCG(rtol=1e-13, max_steps=200),
            options={"preconditioner": lx.MatrixLinearOperator(m, tag)},
        )
        return jnp.dot(jnp.asarray(c), solution.value)

    grad_a, grad_b = jax.grad(objective, argnums=(0, 1))(jnp.asarray(a), jnp.asarray(b))
    adjoint = np.linalg.solve(a, c)
    np.testing.assert_allclose(grad_b, adjoint, rtol=1e-8)
    np.testing.assert_allclose(grad_a, -np.outer(adjoint, np.linalg.solve(a, b)), rtol=1e-7, atol=1e-12)
