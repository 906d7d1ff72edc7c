"""Back-propagation over a block diagram, with hand-derived module derivatives (§11.1–11.2).

A *module* is a pair of pure functions: ``forward(*inputs) -> tuple of outputs`` and
``backward(inputs, output_cotangents) -> tuple of input cotangents``, the vector–Jacobian product
``(∂y/∂x)ᵀ ∇_y J`` of each input, written out by hand from Eqs. 11.1.5–11.1.15 (no autodiff here).
A *graph* is a topologically ordered list of ``Node(module, inputs, outputs)`` whose entries
name variables. ``forward`` evaluates it; ``backward`` sweeps it in reverse, accumulating

    ∇_x J = Σ_{y ∈ Children(x)} (∂y/∂x)ᵀ ∇_y J                     (Eq. 11.1.4)

so each gradient is computed once and reused by every parent: the dynamic-programming view of
back-propagation. Gradient descent (Eq. 11.1.17) on these gradients fits linear regression and
a ReLU MLP (§11.2). Everything is pure JAX and traceable: ``jax.jit`` unrolls the sweep once.
"""
from __future__ import annotations

from typing import Callable, Mapping, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import optax

from pgjax.core import checks as ck
from pgjax.core.networks import Params


class Module(NamedTuple):
    """A block of the diagram: its forward map and its hand-written backward (VJP) map."""
    name: str
    num_inputs: int
    num_outputs: int
    forward: Callable[..., tuple]
    backward: Callable[[tuple, tuple], tuple]


class Node(NamedTuple):
    """One block in a graph: ``module`` applied to variables ``inputs``, defining ``outputs``."""
    module: Module
    inputs: tuple
    outputs: tuple


# ---------------------------------------------------------------------------------------------
# Modules (Eqs. 11.1.5–11.1.15). Each backward receives the forward inputs and the cotangents
# ∇_y J of the outputs, and returns ∇_x J for each input.
# ---------------------------------------------------------------------------------------------

def _linear_forward(w, x):
    # y = wᵀx; with w [n] this is the lecture's scalar module, with w [n, k] it is y = wᵀx ∈ R^k
    # (the layer x @ w of pgjax.core.networks).
    return (jnp.tensordot(w, x, axes=(0, 0)),)


def _linear_backward(inputs, cotangents):
    w, x = inputs
    (g,) = cotangents
    # Eqs. 11.1.6–11.1.7: ∇_w J = x (dL/dy), ∇_x J = w (dL/dy); outer products when y is a vector.
    return jnp.tensordot(x, g, axes=0), jnp.tensordot(w, g, axes=jnp.ndim(g))


LINEAR = Module("linear", 2, 1, _linear_forward, _linear_backward)
"""y = wᵀx, inputs ``(w [n] or [n, k], x [n])`` (Eqs. 11.1.5–11.1.7)."""


def _matvec_forward(W, x):
    return (W @ x,)


def _matvec_backward(inputs, cotangents):
    W, x = inputs
    (g,) = cotangents
    return jnp.outer(g, x), W.T @ g


MATVEC = Module("matvec", 2, 1, _matvec_forward, _matvec_backward)
"""y = W x, inputs ``(W [k, n], x [n])``: the matrix form of the linear module; ∇_W J = g xᵀ, ∇_x J = Wᵀg."""


def _squared_loss_forward(x, y):
    return (0.5 * jnp.sum((y - x) ** 2),)


def _squared_loss_backward(inputs, cotangents):
    x, y = inputs
    (g,) = cotangents
    return g * (x - y), g * (y - x)  # Eqs. 11.1.9–11.1.10


SQUARED_LOSS = Module("squared_loss", 2, 1, _squared_loss_forward, _squared_loss_backward)
"""z = ½‖y − x‖², inputs ``(x, y)`` of equal shape (Eqs. 11.1.8–11.1.10)."""


def _branch_forward(x):
    return x, x


def _branch_backward(inputs, cotangents):
    g1, g2 = cotangents
    return (g1 + g2,)  # Eq. 11.1.12: the gradients of the two copies add


BRANCH = Module("branch", 1, 2, _branch_forward, _branch_backward)
"""(y₁, y₂) = (x, x) (Eqs. 11.1.11–11.1.12)."""


def _add_forward(x, y):
    return (x + y,)


def _add_backward(inputs, cotangents):
    (g,) = cotangents
    return g, g  # Eqs. 11.1.14–11.1.15


ADD = Module("add", 2, 1, _add_forward, _add_backward)
"""z = x + y, inputs of equal shape (Eqs. 11.1.13–11.1.15)."""


def _relu_forward(x):
    return (jnp.maximum(x, 0.0),)


def _relu_backward(inputs, cotangents):
    (x,) = inputs
    (g,) = cotangents
    return (jnp.where(x > 0, g, jnp.zeros_like(g)),)  # diagonal Jacobian 1[x > 0]


RELU = Module("relu", 1, 1, _relu_forward, _relu_backward)
"""y = max(x, 0) elementwise, the rectifier of §11.2 (derivative taken as 0 at x = 0)."""


MODULES = (LINEAR, MATVEC, SQUARED_LOSS, BRANCH, ADD, RELU)


# ---------------------------------------------------------------------------------------------
# The graph: forward evaluation and the reverse (dynamic-programming) sweep.
# ---------------------------------------------------------------------------------------------

def check_graph(graph: Sequence[Node], input_names) -> None:
    """Raise ValueError unless ``graph`` is topologically ordered over ``input_names`` (§11.1).

    Every node's inputs must be given inputs or outputs of earlier nodes, every variable is defined
    once, and the module arities match.
    """
    defined = set(input_names)
    for i, node in enumerate(graph):
        m = node.module
        if len(node.inputs) != m.num_inputs or len(node.outputs) != m.num_outputs:
            raise ValueError(f"check_graph: graph node {i} must match its module's arity ({m.name} takes "
                             f"{m.num_inputs} inputs and {m.num_outputs} outputs), got {node.inputs} -> "
                             f"{node.outputs}")
        missing = [n for n in node.inputs if n not in defined]
        if missing:
            raise ValueError(f"check_graph: graph must be topologically ordered, got node {i} ({m.name}) "
                             f"reading {missing} before they are defined")
        again = [n for n in node.outputs if n in defined]
        if again:
            raise ValueError(f"check_graph: graph must define each variable once, got node {i} ({m.name}), "
                             f"which redefines {again}")
        defined.update(node.outputs)


def forward(graph: Sequence[Node], inputs: Mapping[str, jax.Array]) -> dict:
    """Forward propagation (§11.1, "The Learning Algorithm"): the value of every variable.

    ``inputs`` maps the graph's free variables to arrays; returns a dict with those and every
    node output.
    """
    check_graph(graph, inputs.keys())
    values = dict(inputs)
    for node in graph:
        outs = node.module.forward(*(values[name] for name in node.inputs))
        values.update(zip(node.outputs, outs))
    return values


def backward(graph: Sequence[Node], values: Mapping[str, jax.Array], output: str) -> dict:
    """Reverse sweep: ∇_v J for every variable v that J = ``values[output]`` depends on (Eq. 11.1.4).

    ``values`` is the dict returned by ``forward``; ``output`` names a scalar variable. Nodes are
    visited in reverse topological order, so when a node is reached the gradients of all children
    of its outputs have been summed; its backward map turns them into contributions to its inputs.
    Variables J does not depend on are absent from the result.
    """
    ck.one_of("backward", "output", output, values)
    ck.rank("backward", f"values[{output!r}]", values[output], 0)
    grads = {output: jnp.ones_like(values[output])}
    for node in reversed(graph):
        if not any(name in grads for name in node.outputs):
            continue  # J does not depend on this block
        cotangents = tuple(grads[name] if name in grads else jnp.zeros_like(values[name])
                           for name in node.outputs)
        contributions = node.module.backward(tuple(values[name] for name in node.inputs),
                                             cotangents)
        for name, ct in zip(node.inputs, contributions):
            grads[name] = grads[name] + ct if name in grads else ct
    return grads


def value_and_grad(graph: Sequence[Node], inputs: Mapping[str, jax.Array], output: str,
                   wrt: Sequence[str] | None = None):
    """J and ``{name: ∇_name J}`` for the given inputs (default: all), by forward + reverse sweep.

    Inputs that J does not depend on get zero gradients.
    """
    values = forward(graph, inputs)
    grads = backward(graph, values, output)
    names = tuple(inputs) if wrt is None else tuple(wrt)
    unknown = [n for n in names if n not in inputs]
    if unknown:
        raise ValueError(f"value_and_grad: wrt must name graph inputs {tuple(inputs)}, got {unknown}")
    return values[output], {n: grads[n] if n in grads else jnp.zeros_like(inputs[n]) for n in names}


# ---------------------------------------------------------------------------------------------
# §11.2 system examples: linear regression and a ReLU network, trained by Eq. 11.1.17.
# ---------------------------------------------------------------------------------------------

LINEAR_REGRESSION = (
    Node(LINEAR, ("w", "x"), ("z",)),
    Node(SQUARED_LOSS, ("z", "y"), ("J",)),
)
"""Fig. 11.2.1: z = wᵀx, J = ½(z − y)² for one example (x [d], y scalar, w [d])."""


def linear_regression_loss_and_grad(w: jax.Array, X: jax.Array, y: jax.Array):
    """Mean over examples of ½(wᵀx − y)² and its gradient in w, by the sweep (§11.2, Fig. 11.2.1).

    ``w [d]``, ``X [N, d]``, ``y [N]``; per-example sweeps are vmapped and averaged.
    """
    fn = "linear_regression_loss_and_grad"
    ck.rank(fn, "w", w, 1)
    ck.rank(fn, "X", X, 2)
    ck.shape(fn, "y", y, (X.shape[0],), f"[N] = [{X.shape[0]}] (one target per row of X)")
    per_example = jax.vmap(lambda x, t: value_and_grad(LINEAR_REGRESSION, {"w": w, "x": x, "y": t},
                                                       "J", wrt=("w",)))
    losses, grads = per_example(X, y)
    return jnp.mean(losses), jnp.mean(grads["w"], axis=0)


def fit_linear_regression(X: jax.Array, y: jax.Array, learning_rate: float, num_steps: int,
                          w0: jax.Array | None = None):
    """Full-batch gradient descent w ← w − α∇_w J (Eq. 11.1.17) with back-propagated gradients.

    ``X [N, d]``, ``y [N]``; returns ``(w [d], losses [num_steps])`` (the loss before each step).
    Converges to the least-squares solution for ``learning_rate < 2 / λ_max(XᵀX / N)``.
    """
    ck.rank("fit_linear_regression", "X", X, 2)
    ck.rank("fit_linear_regression", "y", y, 1)
    w0 = jnp.zeros(X.shape[1], X.dtype) if w0 is None else w0
    opt = optax.sgd(learning_rate)

    def step(carry, _):
        w, opt_state = carry
        loss, g = linear_regression_loss_and_grad(w, X, y)
        updates, opt_state = opt.update(g, opt_state)
        return (optax.apply_updates(w, updates), opt_state), loss

    (w, _), losses = jax.lax.scan(step, (w0, opt.init(w0)), None, length=num_steps)
    return w, losses


def mlp_graph(num_layers: int) -> tuple:
    """Fig. 11.2.2: a ReLU network x → ... → ŷ with J = ½‖ŷ − y‖², as a block diagram.

    Layer i is ``linear(w{i}, h{i}) → add(·, b{i}) → relu`` (no ReLU after the last layer); the
    input is ``h0``, the target ``y``, the loss ``J``. Weights use pgjax.core.networks' layout
    ``w [n_in, n_out]`` (so the linear module's y = wᵀx is ``x @ w``).
    """
    ck.python_int("mlp_graph", "num_layers", num_layers)
    nodes = []
    for i in range(num_layers):
        last = i == num_layers - 1
        nodes.append(Node(LINEAR, (f"w{i}", f"h{i}"), (f"z{i}",)))
        nodes.append(Node(ADD, (f"z{i}", f"b{i}"), ("yhat" if last else f"a{i}",)))
        if not last:
            nodes.append(Node(RELU, (f"a{i}",), (f"h{i + 1}",)))
    nodes.append(Node(SQUARED_LOSS, ("yhat", "y"), ("J",)))
    return tuple(nodes)


def mlp_loss_and_grad(params: Params, x: jax.Array, y: jax.Array):
    """½‖mlp(x) − y‖² for one example and its gradient, by the sweep (Eqs. 11.2.1–11.2.3).

    ``params`` is a pgjax.core.networks MLP (``[{"w": [n_in, n_out], "b": [n_out]}, ...]``) evaluated
    with ReLU activations; ``x [n_in]``, ``y [n_out]``. Returns ``(loss, grads)`` with ``grads``
    in the layout of ``params``.
    """
    ck.rank("mlp_loss_and_grad", "x", x, 1)
    ck.rank("mlp_loss_and_grad", "y", y, 1)
    graph = mlp_graph(len(params))
    inputs = {"h0": x, "y": y}
    for i, layer in enumerate(params):
        inputs[f"w{i}"], inputs[f"b{i}"] = layer["w"], layer["b"]
    wrt = [f"{k}{i}" for i in range(len(params)) for k in ("w", "b")]
    loss, g = value_and_grad(graph, inputs, "J", wrt=wrt)
    return loss, [{"w": g[f"w{i}"], "b": g[f"b{i}"]} for i in range(len(params))]


def fit_mlp(params: Params, X: jax.Array, Y: jax.Array, learning_rate: float, num_steps: int):
    """Full-batch gradient descent (Eq. 11.1.17) on the mean squared loss of a ReLU MLP.

    ``X [N, n_in]``, ``Y [N, n_out]``; returns ``(params, losses [num_steps])`` (loss before each step).
    """
    ck.rank("fit_mlp", "X", X, 2)
    ck.shape("fit_mlp", "Y", Y, (X.shape[0], None), f"[N, n_out] with N = {X.shape[0]} (one row per row of X)")
    opt = optax.sgd(learning_rate)

    def step(carry, _):
        p, opt_state = carry
        losses, grads = jax.vmap(mlp_loss_and_grad, in_axes=(None, 0, 0))(p, X, Y)
        g = jax.tree_util.tree_map(lambda a: jnp.mean(a, axis=0), grads)
        updates, opt_state = opt.update(g, opt_state)
        return (optax.apply_updates(p, updates), opt_state), jnp.mean(losses)

    (params, _), losses = jax.lax.scan(step, (params, opt.init(params)), None, length=num_steps)
    return params, losses
