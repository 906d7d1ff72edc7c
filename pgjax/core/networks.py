"""Multi-layer perceptrons as pure functions over a list-of-layers pytree (§11.2, "Neural Networks").

Params are ``[{"w": [n_in, n_out], "b": [n_out]}, ...]``; no classes, no hidden state.
"""
from __future__ import annotations

from typing import Callable, Sequence

import jax
import jax.numpy as jnp

Params = list


def mlp_init(key: jax.Array, sizes: Sequence[int], final_scale: float = 1.0) -> Params:
    """Initialise an MLP with layer widths ``sizes`` = (in, hidden..., out).

    Orthogonal weights with gain sqrt(2) on hidden layers and ``final_scale`` on the last one
    (a small final scale makes the initial policy close to uniform / the initial value close to 0).
    """
    if len(sizes) < 2:
        raise ValueError(f"mlp_init: sizes must name at least an input and an output width, got {sizes}")
    keys = jax.random.split(key, len(sizes) - 1)
    layers = []
    for i, (k, n_in, n_out) in enumerate(zip(keys, sizes[:-1], sizes[1:])):
        gain = final_scale if i == len(sizes) - 2 else jnp.sqrt(2.0)
        w = jax.nn.initializers.orthogonal(scale=gain)(k, (n_in, n_out), jnp.float32)
        layers.append({"w": w, "b": jnp.zeros((n_out,), jnp.float32)})
    return layers


def mlp_apply(params: Params, x: jax.Array, activation: Callable = jnp.tanh) -> jax.Array:
    """Apply the MLP to one input ``x`` of shape ``[in]`` (vmap for batches); returns ``[out]``."""
    for layer in params[:-1]:
        x = activation(x @ layer["w"] + layer["b"])
    last = params[-1]
    return x @ last["w"] + last["b"]


def value_init(key: jax.Array, obs_size: int, hidden: Sequence[int] = (64, 64)) -> Params:
    """A state-value network V(s): obs ``[obs_size]`` -> scalar."""
    return mlp_init(key, (obs_size, *hidden, 1), final_scale=1.0)


def value_apply(params: Params, obs: jax.Array) -> jax.Array:
    """V(s) for one flat observation ``[obs_size]``; returns a scalar."""
    return mlp_apply(params, obs)[0]
