"""Tests for pgjax.lecture.backprop: hand-written VJPs vs jax.vjp, the sweep vs jax.grad, §11.2 training."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pgjax.lecture import backprop as bp
from pgjax.core.networks import mlp_apply, mlp_init


def _normal(key, shape):
    return jax.random.normal(key, shape, jnp.float32)


def _module_inputs(name, key):
    k = jax.random.split(key, 3)
    n, kk = 4, 3
    return {
        "linear": (_normal(k[0], (n,)), _normal(k[1], (n,))),           # scalar output
        "linear_matrix": (_normal(k[0], (n, kk)), _normal(k[1], (n,))),  # y = wᵀx ∈ R^k
        "matvec": (_normal(k[0], (kk, n)), _normal(k[1], (n,))),
        "squared_loss": (_normal(k[0], (n,)), _normal(k[1], (n,))),
        "branch": (_normal(k[0], (n,)),),
        "add": (_normal(k[0], (n,)), _normal(k[1], (n,))),
        "relu": (_normal(k[0], (n,)),),
    }[name]


_CASES = [("linear", bp.LINEAR), ("linear_matrix", bp.LINEAR), ("matvec", bp.MATVEC),
          ("squared_loss", bp.SQUARED_LOSS), ("branch", bp.BRANCH), ("add", bp.ADD),
          ("relu", bp.RELU)]


@pytest.mark.parametrize("case,module", _CASES, ids=[c for c, _ in _CASES])
def test_module_backward_equals_jax_vjp(case, module):
    inputs = _module_inputs(case, jax.random.PRNGKey(0))
    outputs, vjp = jax.vjp(module.forward, *inputs)
    assert len(outputs) == module.num_outputs and len(inputs) == module.num_inputs
    keys = jax.random.split(jax.random.PRNGKey(1), len(outputs))
    cotangents = tuple(_normal(k, jnp.shape(o)) for k, o in zip(keys, outputs))
    expected = vjp(cotangents)
    got = module.backward(inputs, cotangents)
    assert len(got) == len(expected)
    for g, e in zip(got, expected):
        np.testing.assert_allclose(g, e, rtol=1e-5, atol=1e-6)


def test_relu_backward_is_zero_at_zero():
    (g,) = bp.RELU.backward((jnp.array([-1.0, 0.0, 2.0]),), (jnp.ones(3),))
    np.testing.assert_array_equal(g, [0.0, 0.0, 1.0])


# A diagram with a branch (x feeds both a linear block and a skip connection), a shared weight
# read by two blocks without an explicit branch, and a matrix block:
#   (x1, x2) = branch(x); h = wᵀx1; s = h + x2; r = relu(s); q = M r; q2 = M s; J = ½‖(q + q2) − y‖²
_GRAPH = (
    bp.Node(bp.BRANCH, ("x",), ("x1", "x2")),
    bp.Node(bp.LINEAR, ("w", "x1"), ("h",)),
    bp.Node(bp.ADD, ("h", "x2"), ("s",)),
    bp.Node(bp.RELU, ("s",), ("r",)),
    bp.Node(bp.MATVEC, ("M", "r"), ("q",)),
    bp.Node(bp.MATVEC, ("M", "s"), ("q2",)),
    bp.Node(bp.ADD, ("q", "q2"), ("o",)),
    bp.Node(bp.SQUARED_LOSS, ("o", "y"), ("J",)),
)


def _graph_fn(w, M, x, y):
    s = w.T @ x + x
    o = M @ jax.nn.relu(s) + M @ s
    return 0.5 * jnp.sum((o - y) ** 2)


def _graph_inputs():
    k = jax.random.split(jax.random.PRNGKey(3), 4)
    return {"w": _normal(k[0], (4, 4)), "M": _normal(k[1], (2, 4)), "x": _normal(k[2], (4,)),
            "y": _normal(k[3], (2,))}


@pytest.mark.parametrize("jit", [False, True])
def test_sweep_equals_jax_grad_with_branch(jit):
    inputs = _graph_inputs()
    fn = lambda inp: bp.value_and_grad(_GRAPH, inp, "J")
    J, grads = (jax.jit(fn) if jit else fn)(inputs)
    names = ("w", "M", "x", "y")
    J_ref = _graph_fn(*(inputs[n] for n in names))
    refs = jax.grad(_graph_fn, argnums=(0, 1, 2, 3))(*(inputs[n] for n in names))
    np.testing.assert_allclose(J, J_ref, rtol=1e-5)
    for n, r in zip(names, refs):
        np.testing.assert_allclose(grads[n], r, rtol=1e-4, atol=1e-5, err_msg=n)
    # Eq. 11.1.12: ∇_x J is the sum of the gradients of the two branch outputs.
    values = bp.forward(_GRAPH, inputs)
    all_grads = bp.backward(_GRAPH, values, "J")
    np.testing.assert_allclose(all_grads["x"], all_grads["x1"] + all_grads["x2"], rtol=1e-6)
    assert not np.allclose(all_grads["x1"], 0) and not np.allclose(all_grads["x2"], 0)


def test_unused_inputs_get_zero_gradient_and_bad_graphs_raise():
    graph = (bp.Node(bp.SQUARED_LOSS, ("a", "b"), ("J",)),)
    _, g = bp.value_and_grad(graph, {"a": jnp.ones(2), "b": jnp.zeros(2), "c": jnp.ones(3)}, "J")
    np.testing.assert_array_equal(g["c"], jnp.zeros(3))
    with pytest.raises(ValueError, match="topologically"):
        bp.forward((bp.Node(bp.ADD, ("a", "z"), ("J",)),), {"a": jnp.ones(2)})
    with pytest.raises(ValueError, match="takes 2 inputs"):
        bp.forward((bp.Node(bp.ADD, ("a",), ("J",)),), {"a": jnp.ones(2)})
    with pytest.raises(ValueError, match="redefines"):
        bp.forward((bp.Node(bp.RELU, ("a",), ("a",)),), {"a": jnp.ones(2)})


def test_linear_regression_converges_to_lstsq():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(200, 5)).astype(np.float32)
    y = (X @ rng.normal(size=5) + 0.3 * rng.normal(size=200)).astype(np.float32)
    w_ref = np.linalg.lstsq(X.astype(np.float64), y.astype(np.float64), rcond=None)[0]
    lr = 1.0 / np.linalg.eigvalsh(X.T @ X / len(X)).max()
    loss, grad = bp.linear_regression_loss_and_grad(jnp.zeros(5), X, y)
    np.testing.assert_allclose(grad, -X.T @ y / len(X), rtol=1e-4, atol=1e-5)
    w, losses = jax.jit(bp.fit_linear_regression, static_argnums=(2, 3))(X, y, float(lr), 300)
    np.testing.assert_allclose(w, w_ref, rtol=1e-4, atol=1e-4)
    assert losses[-1] <= losses[0]


def test_mlp_gradients_equal_jax_grad_and_training_reduces_loss():
    key = jax.random.PRNGKey(0)
    params = mlp_init(key, (1, 32, 32, 1))
    X = jnp.linspace(-2.0, 2.0, 64)[:, None]
    Y = jnp.sin(2.0 * X)
    ref_loss = lambda p, x, y: 0.5 * jnp.sum((mlp_apply(p, x, activation=jax.nn.relu) - y) ** 2)
    loss, grads = bp.mlp_loss_and_grad(params, X[5], Y[5])
    ref_grads = jax.grad(ref_loss)(params, X[5], Y[5])
    np.testing.assert_allclose(loss, ref_loss(params, X[5], Y[5]), rtol=1e-5)
    for g, r in zip(jax.tree_util.tree_leaves(grads), jax.tree_util.tree_leaves(ref_grads)):
        np.testing.assert_allclose(g, r, rtol=1e-4, atol=1e-6)
    _, losses = jax.jit(bp.fit_mlp, static_argnums=(3, 4))(params, X, Y, 0.05, 1500)
    assert losses[-1] < 0.01 * losses[0], (losses[0], losses[-1])
