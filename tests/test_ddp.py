"""iLQR and DDP (``pgjax.lecture.ddp``) against independent references: on a linear system with quadratic
cost one iteration is the Riccati solution (``pgjax.lecture.lqr.riccati``, whose own tests check it
against scipy); the first-order back-propagation equals ``jax.grad`` of the rollout and, on the
linear system, the block-diagram adjoint of §11.3; DDP's quadratic model predicts the cost of a
step to third order in α while iLQR's (no second derivatives of the dynamics) predicts it to
second order only; on the pendulum swing-up both converge, monotonically, to the cost that
scipy's L-BFGS-B finds on the open-loop controls (with ``jax.grad``)."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pgjax.lecture import ddp
from pgjax.lecture import lqr

A = np.array([[1.0, 0.1], [0.0, 1.0]])
B = np.array([[0.0], [0.1]])
Q, R, QF = np.eye(2), 0.1 * np.eye(1), 5.0 * np.eye(2)
DT = 0.05


def lin(x, u):
    return jnp.asarray(A) @ x + jnp.asarray(B) @ u


def quad(x, u):
    return x @ jnp.asarray(Q) @ x + u @ jnp.asarray(R) @ u


def quad_final(x):
    return x @ jnp.asarray(QF) @ x


def pendulum(x, u):
    th, om = x[0], x[1]
    return jnp.stack([th + DT * om, om + DT * (-9.81 * jnp.sin(th) - 0.1 * om + u[0])])


def effort(x, u):
    return 0.01 * u @ u


def upright(x):
    return 100.0 * ((x[0] - jnp.pi) ** 2 + x[1] ** 2)


@pytest.mark.parametrize("second_order", [False, True])
def test_one_iteration_on_a_linear_quadratic_problem_is_the_riccati_solution(second_order):
    with jax.enable_x64(True):
        T, x0 = 30, jnp.array([1.0, -0.5])
        K, V = lqr.riccati(jnp.asarray(A), jnp.asarray(B), jnp.asarray(Q), jnp.asarray(R), T, jnp.asarray(QF))
        for u_init in (jnp.zeros((T, 1)), jnp.sin(jnp.arange(T, dtype=jnp.float64))[:, None]):
            s = ddp.solve(lin, quad, quad_final, x0, u_init, num_iterations=1, second_order=second_order)
            np.testing.assert_allclose(s.cost[1], x0 @ V[0] @ x0, rtol=1e-10)
            np.testing.assert_allclose(s.K, K, atol=1e-10)
            np.testing.assert_allclose(s.u[:, 0], jnp.einsum("tmn,tn->tm", K, s.x[:-1])[:, 0], atol=1e-10)
            assert float(s.alpha[0]) == 1.0


def test_first_order_back_propagation_is_the_gradient_of_the_rollout():
    with jax.enable_x64(True):
        T = 40
        u = 0.3 * jnp.cos(jnp.arange(T, dtype=jnp.float64) / 5.0)[:, None]
        g = ddp.adjoint_gradient(pendulum, effort, upright, jnp.zeros(2), u)
        ref = jax.grad(lambda v: ddp.total_cost(pendulum, effort, upright, jnp.zeros(2), v))(u)
        np.testing.assert_allclose(g, ref, rtol=1e-10, atol=1e-12)
        prob = lqr.LQRProblem(jnp.asarray(A), jnp.asarray(B), jnp.asarray(Q), jnp.asarray(R), T, jnp.asarray(QF))
        x0 = jnp.array([1.0, 0.2])
        np.testing.assert_allclose(ddp.adjoint_gradient(lin, quad, quad_final, x0, u),
                                   lqr.open_loop_adjoint_grad(prob, x0, u), rtol=1e-10)


def test_ddp_models_the_cost_of_a_step_to_third_order_and_ilqr_to_second():
    """|J(α) − J − (α·dV₁ + α²·dV₂)| shrinks 8× per halving of α for DDP (exact second-order model of
    the value function) and only 4× for iLQR (Gauss–Newton: no f_xx, f_ux, f_uu)."""
    with jax.enable_x64(True):
        T = 100
        u = 0.5 * jnp.sin(jnp.arange(T, dtype=jnp.float64) / 7.0)[:, None]
        x = ddp.rollout(pendulum, jnp.zeros(2), u)
        J = ddp.trajectory_cost(effort, upright, x, u)
        ratios = {}
        # jitted: eagerly, every primitive of the T-step Jacobians and scans compiles on its own (18 s)
        backward = jax.jit(ddp.backward_pass, static_argnums=(0, 1, 2, 6))
        cost_of_step = jax.jit(lambda k, K, a: ddp.trajectory_cost(effort, upright,
                                                                   *ddp.forward_pass(pendulum, x, u, k, K, a)))
        for so in (False, True):
            k, K, dv, ok = backward(pendulum, effort, upright, x, u, 0.0, so)
            assert bool(ok)
            err = []
            for a in (1e-2, 5e-3, 2.5e-3):
                err.append(abs(float(cost_of_step(k, K, a) - J - a * dv[0] - a * a * dv[1])))
            ratios[so] = (err[0] / err[1], err[1] / err[2])
        assert all(3.6 < r < 4.4 for r in ratios[False]), ratios
        assert all(7.2 < r < 8.8 for r in ratios[True]), ratios


def test_the_pendulum_swing_up_converges_to_scipys_optimum():
    scipy_optimize = pytest.importorskip("scipy.optimize")
    with jax.enable_x64(True):
        T = 100
        u0 = jnp.zeros((T, 1))
        f = jax.jit(jax.value_and_grad(lambda v: ddp.total_cost(pendulum, effort, upright, jnp.zeros(2),
                                                                v.reshape(T, 1))))
        ref = scipy_optimize.minimize(lambda v: tuple(np.asarray(y) for y in f(jnp.asarray(v))), np.zeros(T),
                                      jac=True, method="L-BFGS-B", options=dict(maxiter=5000))
        for so in (False, True):
            s = ddp.solve(pendulum, effort, upright, jnp.zeros(2), u0, num_iterations=60, second_order=so)
            c = np.asarray(s.cost)
            assert np.all(np.diff(c) <= 1e-12) and c[0] > 900                # monotone, from hanging down
            assert c[-1] <= ref.fun * (1 + 1e-6), (c[-1], ref.fun)          # at least as low as L-BFGS-B
            assert abs(c[-1] - ref.fun) < 1e-4 * ref.fun
            assert abs(float(s.x[-1, 0]) - np.pi) < 0.05 and abs(float(s.x[-1, 1])) < 0.05


def test_bad_inputs_are_refused_and_an_indefinite_q_uu_is_reported():
    x0, u = jnp.zeros(2), jnp.zeros((5, 1))
    with pytest.raises(ValueError, match="solve: x0 must have rank 1"):
        ddp.solve(lin, quad, quad_final, jnp.zeros((2, 1)), u)
    with pytest.raises(ValueError, match="solve: u must have rank 2"):
        ddp.solve(lin, quad, quad_final, x0, jnp.zeros(5))
    with pytest.raises(TypeError, match="solve: u must be floating point"):
        ddp.solve(lin, quad, quad_final, x0, jnp.zeros((5, 1), jnp.int32))
    with pytest.raises(ValueError, match="num_iterations"):
        ddp.solve(lin, quad, quad_final, x0, u, num_iterations=0)
    with pytest.raises(ValueError, match="alphas"):
        ddp.solve(lin, quad, quad_final, x0, u, alphas=(0.5, 1.0))
    concave = lambda x, u: x @ x - 10.0 * u @ u
    x = ddp.rollout(lin, jnp.ones(2), u)
    assert not bool(ddp.backward_pass(lin, concave, quad_final, x, u)[3])
