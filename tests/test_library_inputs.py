"""Library inputs (issue 27, item 6): the public estimator, policy and natural-gradient functions called
with random shapes, dtypes and values. Valid arguments (in any accepted form: float or integer
arrays, lists, Python or NumPy scalars) must give finite values of the documented shape; an argument
spoiled in one way the contract refuses (wrong length or rank, a complex or string value, NaN/inf
or an out-of-range γ, λ, flag, action, step size or iteration count, a bad key) must raise the
documented ``TypeError``/``ValueError`` in one line naming the function and that argument
(``pgjax.core.checks``). Shapes come from a small set (T ∈ {1, 5}) so that few programs compile.
"""
from __future__ import annotations

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from pgjax.core import estimators as E
from pgjax.core import natural as N
from pgjax.core import policies as P

LENGTHS = (1, 5)
OBS, ACTIONS, ACT_DIM = 3, 4, 2
CAT = P.categorical_mlp_policy(OBS, ACTIONS, hidden=(8,))
GAUSS = P.gaussian_mlp_policy(OBS, ACT_DIM, hidden=(8,))
CAT_PARAMS, GAUSS_PARAMS = CAT.init(jax.random.PRNGKey(0)), GAUSS.init(jax.random.PRNGKey(1))
GRAD = {"w": jnp.ones(3), "b": jnp.ones(())}
identity = lambda v: v   # an SPD Fisher-vector product

floats = lambda n: st.lists(st.floats(-10, 10, width=32), min_size=n, max_size=n)


def valid(kind: str, T: int):
    """Strategy of accepted values of an argument kind, for sequences of length ``T``."""
    if kind == "optseq":   # an optional sequence: None means "not given"
        return st.one_of(st.none(), valid("seq", T))
    if kind == "seq":
        return st.one_of(floats(T).map(lambda v: jnp.asarray(v, jnp.float32)), floats(T),
                         st.lists(st.integers(-5, 5), min_size=T, max_size=T).map(np.asarray))
    if kind == "flags":
        return st.lists(st.sampled_from([0, 1]), min_size=T, max_size=T).flatmap(
            lambda v: st.sampled_from([jnp.asarray(v, jnp.float32), np.asarray(v), np.asarray(v, bool)]))
    if kind == "unit":
        return st.floats(0, 1).flatmap(lambda g: st.sampled_from([g, np.float32(g), jnp.float32(g)]))
    if kind == "nonneg":
        return st.floats(0, 10).flatmap(lambda g: st.sampled_from([g, jnp.float32(g)]))
    if kind == "positive":
        return st.floats(1e-3, 10).flatmap(lambda g: st.sampled_from([g, jnp.float32(g)]))
    if kind == "obs":
        return floats(OBS).map(lambda v: jnp.asarray(v, jnp.float32))
    if kind == "cat_action":
        return st.integers(0, ACTIONS - 1).flatmap(lambda a: st.sampled_from([a, jnp.int32(a)]))
    if kind == "gauss_action":
        return floats(ACT_DIM).map(lambda v: jnp.asarray(v, jnp.float32))
    if kind == "logits":
        return floats(ACTIONS).map(lambda v: jnp.asarray(v, jnp.float32))
    if kind == "gauss_vec":
        return st.lists(st.floats(-3, 3, width=32), min_size=ACT_DIM, max_size=ACT_DIM).map(jnp.asarray)
    if kind == "key":
        return st.integers(0, 2**31 - 1).flatmap(lambda s: st.sampled_from([jax.random.PRNGKey(s),
                                                                         jax.random.key(s)]))
    if kind == "grad":
        return floats(3).map(lambda v: {"w": jnp.asarray(v, jnp.float32), "b": jnp.ones(())})
    if kind == "fvp":
        return st.just(identity)
    if kind == "iters":
        return st.integers(1, 12)
    raise AssertionError(kind)


def spoiled(kind: str, T: int) -> list:
    """``(value, error)`` pairs the contract refuses for an argument kind."""
    common = [("text", TypeError), (jnp.zeros(T, jnp.complex64), TypeError)]
    if kind == "optseq":
        return [(v, e) for v, e in spoiled("seq", T) if v is not None]
    if kind == "seq":
        return common + [(jnp.zeros(T + 1), ValueError), (jnp.zeros((T, 2)), ValueError),
                         (jnp.float32(1.0), ValueError), (None, TypeError)]
    if kind == "flags":
        return common + [(jnp.full(T, 2.0), ValueError), (jnp.full(T, 0.5), ValueError),
                         (jnp.full(T, jnp.nan), ValueError), (jnp.zeros(T + 1), ValueError)]
    if kind in ("unit", "nonneg", "positive"):
        bad = [(np.nan, ValueError), (np.inf, ValueError), (-np.inf, ValueError), (-0.5, ValueError),
               ("0.5", TypeError), (True, TypeError)]
        return bad + ([(1.5, ValueError)] if kind == "unit" else []) + ([(0.0, ValueError)] if kind == "positive"
                                                                       else [])
    if kind == "obs":
        return common + [(jnp.zeros(OBS + 1), ValueError), (jnp.zeros((2, OBS + 1)), ValueError)]
    if kind == "cat_action":
        return [(ACTIONS, ValueError), (-1, ValueError), (1.0, TypeError), (True, TypeError), ("a", TypeError)]
    if kind == "gauss_action":
        return common + [(jnp.zeros(ACT_DIM + 1), ValueError)]
    if kind == "logits":
        return common + [(jnp.zeros(ACTIONS + 1), ValueError), (jnp.float32(0.0), ValueError)]
    if kind == "gauss_vec":
        return common + [(jnp.zeros(ACT_DIM + 1), ValueError)]
    if kind == "key":
        return [(jnp.zeros(3, jnp.uint32), TypeError), (0, TypeError), ("key", TypeError),
                (jax.random.split(jax.random.key(0), 2), ValueError)]
    if kind == "grad":
        return [({"w": jnp.full(3, jnp.nan), "b": jnp.ones(())}, ValueError),
                ({"w": jnp.ones(3, jnp.int32), "b": jnp.ones(())}, TypeError), ({}, ValueError)]
    if kind == "fvp":
        return [(3, TypeError), ("fvp", TypeError)]
    if kind == "iters":
        return [(0, ValueError), (-1, ValueError), (2.5, ValueError), (True, ValueError)]
    raise AssertionError(kind)


SEQ, SCALAR = "[T]", "[]"
FUNCTIONS = {   # name: (function, ((argument, kind), ...), documented output shape)
    "reward_to_go": (E.reward_to_go, (("rewards", "seq"), ("discount", "unit")), SEQ),
    "episode_returns": (E.episode_returns, (("rewards", "seq"), ("done", "flags"), ("discount", "unit")), SEQ),
    "policy_gradient_loss": (E.policy_gradient_loss, (("log_probs", "seq"), ("weights", "seq")), SCALAR),
    "reinforce_loss": (E.reinforce_loss, (("log_probs", "seq"), ("rewards", "seq"), ("done", "flags"),
                                          ("discount", "unit")), SCALAR),
    "reward_to_go_loss": (E.reward_to_go_loss, (("log_probs", "seq"), ("rewards", "seq"), ("done", "flags"),
                                                ("discount", "unit"), ("step_weights", "optseq")), SCALAR),
    "baseline_loss": (E.baseline_loss, (("log_probs", "seq"), ("rewards", "seq"), ("done", "flags"),
                                        ("baseline", "seq"), ("discount", "unit")), SCALAR),
    "eligibility_trace_loss": (E.eligibility_trace_loss, (("log_probs", "seq"), ("rewards", "seq"),
                                                          ("done", "flags"), ("gamma", "unit")), SCALAR),
    "td_errors": (E.td_errors, (("rewards", "seq"), ("values", "seq"), ("next_values", "seq"),
                                ("terminated", "flags"), ("gamma", "unit")), SEQ),
    "gae_advantages": (E.gae_advantages, (("rewards", "seq"), ("values", "seq"), ("next_values", "seq"),
                                          ("terminated", "flags"), ("truncated", "flags"), ("gamma", "unit"),
                                          ("lam", "unit")), SEQ),
    "actor_critic_loss": (E.actor_critic_loss, (("log_probs", "seq"), ("advantages", "seq")), SCALAR),
    "q_actor_critic_loss": (E.q_actor_critic_loss, (("log_probs", "seq"), ("q_values", "seq"),
                                                    ("baseline", "optseq")), SCALAR),
    "value_loss": (E.value_loss, (("values", "seq"), ("targets", "seq")), SCALAR),
    "ppo_clip_loss": (E.ppo_clip_loss, (("log_probs", "seq"), ("old_log_probs", "seq"), ("advantages", "seq"),
                                        ("clip_eps", "nonneg")), SCALAR),
    "categorical.log_prob": (lambda obs, action: CAT.log_prob(CAT_PARAMS, obs, action),
                             (("obs", "obs"), ("action", "cat_action")), SCALAR),
    "categorical.sample": (lambda obs, key: CAT.sample(CAT_PARAMS, obs, key), (("obs", "obs"), ("key", "key")),
                           SCALAR),
    "categorical.entropy": (lambda obs: CAT.entropy(CAT_PARAMS, obs), (("obs", "obs"),), SCALAR),
    "gaussian.log_prob": (lambda obs, action: GAUSS.log_prob(GAUSS_PARAMS, obs, action),
                          (("obs", "obs"), ("action", "gauss_action")), SCALAR),
    "gaussian.sample": (lambda obs, key: GAUSS.sample(GAUSS_PARAMS, obs, key), (("obs", "obs"), ("key", "key")),
                        (ACT_DIM,)),
    "gaussian.mode": (lambda obs: GAUSS.mode(GAUSS_PARAMS, obs), (("obs", "obs"),), (ACT_DIM,)),
    "categorical_kl": (N.categorical_kl, (("logits_p", "logits"), ("logits_q", "logits")), SCALAR),
    "diag_gaussian_kl": (N.diag_gaussian_kl, (("mean_p", "gauss_vec"), ("log_std_p", "gauss_vec"),
                                              ("mean_q", "gauss_vec"), ("log_std_q", "gauss_vec")), SCALAR),
    "natural_gradient": (N.natural_gradient, (("grad", "grad"), ("fvp", "fvp"), ("cg_iters", "iters")), "grad"),
    "trust_region_step": (N.trust_region_step, (("grad", "grad"), ("fvp", "fvp"), ("max_kl", "positive"),
                                                ("cg_iters", "iters")), "grad"),
}


@st.composite
def calls(draw, name: str):
    """``(kwargs, spoiled argument or None, expected error or None, T)`` for one call of ``name``."""
    _, args, _ = FUNCTIONS[name]
    T = draw(st.sampled_from(LENGTHS))
    kwargs = {arg: draw(valid(kind, T)) for arg, kind in args}
    bad = draw(st.sampled_from([None] + [a for a, _ in args]))
    error = None
    if bad is not None:
        refused = spoiled(dict(args)[bad], T)
        if sum(kind in ("seq", "optseq", "flags") for _, kind in args) == 1:   # no other sequence: any length T is one
            refused = [(v, e) for v, e in refused
                       if np.shape(v) != (T + 1,) or dict(args)[bad] not in ("seq", "optseq")]
        kwargs[bad], error = draw(st.sampled_from(refused))
    return kwargs, bad, error, T


def check(name: str, call) -> None:
    fn, _, out_shape = FUNCTIONS[name]
    kwargs, bad, error, T = call
    if error is None:
        out = fn(**kwargs)
        want = {SEQ: (T,), SCALAR: (), "grad": None}.get(out_shape, out_shape)
        leaves = jax.tree.leaves(out)
        if want is None:   # a pytree laid out like grad
            assert jax.tree.structure(out) == jax.tree.structure(GRAD), (name, out)
        else:
            assert np.shape(out) == want, (name, np.shape(out), want)
        assert all(np.all(np.isfinite(np.asarray(x, np.float64))) for x in leaves), (name, kwargs, out)
        return
    with pytest.raises((TypeError, ValueError)) as e:
        fn(**kwargs)
    msg = str(e.value)
    assert isinstance(e.value, error), (name, bad, kwargs[bad], type(e.value), msg)
    assert "\n" not in msg and re.match(r"^[\w.]+: ", msg) and bad in msg, (name, bad, msg)


PROFILE = dict(deadline=None, database=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])


def _property(name: str, **profile):
    """``check`` as a hypothesis test over ``calls(name)`` (a fresh function each: hypothesis decorates once)."""
    def prop(call):
        check(name, call)
    return given(calls(name))(settings(**profile)(prop))


@pytest.mark.parametrize("name", FUNCTIONS)
def test_library_calls(name):
    """About 0.3-1 s per function with a warm cache."""
    _property(name, max_examples=20, **PROFILE)()


@pytest.mark.long
@pytest.mark.parametrize("name", FUNCTIONS)
def test_library_calls_long(name):
    """The same with 300 random examples per function (about 5-20 s each)."""
    _property(name, max_examples=300, **dict(PROFILE, derandomize=False))()


_ANY = st.sampled_from(sorted(FUNCTIONS)).flatmap(lambda n: calls(n).map(lambda c: (n, c)))
_ZERO = jnp.zeros(1)


# a required sequence given as None passed the door and failed later in an unnamed TypeError
@example(("value_loss", ({"values": None, "targets": _ZERO}, "values", TypeError, 1)))
@example(("td_errors", ({"rewards": None, "values": _ZERO, "next_values": _ZERO, "terminated": _ZERO,
                         "gamma": 0.9}, "rewards", TypeError, 1)))
@example(("policy_gradient_loss", ({"log_probs": None, "weights": _ZERO}, "log_probs", TypeError, 1)))
@given(_ANY)
@settings(max_examples=10, **PROFILE)
def test_found_library_calls(case):
    check(*case)
