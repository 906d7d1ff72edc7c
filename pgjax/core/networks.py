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


def conv_init(key: jax.Array, image_shape: Sequence[int], channels: Sequence[int], hidden: Sequence[int],
              out: int, kernel: int = 3, final_scale: float = 1.0) -> dict:
    """A small conv net over one image ``[H, W, C]``: ``len(channels)`` stride-1 ``kernel``×``kernel``
    ReLU convolutions ('SAME' padding), flattened into an MLP ``(H·W·channels[-1], *hidden, out)``.

    Params ``{"conv": [{"w": [k, k, c_in, c_out], "b": [c_out]}, ...], "mlp": <mlp_init params>}``;
    orthogonal weights (gain sqrt(2)) as ``mlp_init``."""
    h, w, c = (int(n) for n in image_shape)
    keys = jax.random.split(key, len(channels) + 1)
    conv, c_in = [], c
    for k, c_out in zip(keys[:-1], channels):
        wk = jax.nn.initializers.orthogonal(scale=jnp.sqrt(2.0), column_axis=-1)(
            k, (kernel, kernel, c_in, int(c_out)), jnp.float32)
        conv.append({"w": wk, "b": jnp.zeros((int(c_out),), jnp.float32)})
        c_in = int(c_out)
    return {"conv": conv, "mlp": mlp_init(keys[-1], (h * w * c_in, *hidden, out), final_scale)}


def conv_apply(params: dict, x: jax.Array, image_shape: Sequence[int]) -> jax.Array:
    """Apply ``conv_init``'s net to one flat observation ``x [H·W·C]`` (reshaped to ``image_shape``)."""
    x = jnp.reshape(x, (1, *image_shape))
    for layer in params["conv"]:
        x = jax.lax.conv_general_dilated(x, layer["w"], (1, 1), "SAME",
                                         dimension_numbers=("NHWC", "HWIO", "NHWC"))
        x = jax.nn.relu(x + layer["b"])
    return mlp_apply(params["mlp"], jnp.reshape(x, (-1,)), activation=jax.nn.relu)
