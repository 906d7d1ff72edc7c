"""Environments, all in Brax's protocol (``reset(key) -> State``, ``step(state, action) -> State``).

``ENVS`` is the one env table: each row says how to build the bare env, what kind of action
space it has, which policy family fits it (a factory), which Brax physics backends it builds
with, and whether its dynamics are differentiable (what ``apg`` needs). ``make(name, **kw)``
returns an *unbatched* env wrapped with a time limit, auto-reset and the true-next-observation
record (``pgjax.envs.wrappers``); the rollout batches it with ``jax.vmap``.
"""
from __future__ import annotations

import difflib
import functools
import hashlib
import importlib
import inspect
from typing import Callable, Dict, NamedTuple, Optional, Sequence, Tuple

import jax
import jax.numpy as jnp

from pgjax.core.policies import (categorical_mlp_policy, clip_to_box, gaussian_mlp_policy, gibbs, gibbs_policy,
                                 linear_gaussian_policy, tanh_to_box)
from pgjax.envs._quiet import import_mjx_quietly
from pgjax.lecture.exact import finite_horizon_gradient
from pgjax.lecture.lqr import LQRProblem, gaussian_policy_gradient

import_mjx_quietly()  # before brax pulls in mujoco.mjx

from brax import envs as brax_envs  # noqa: E402

from brax.envs.base import Wrapper  # noqa: E402

from pgjax.envs import gymnax as _gymnax  # noqa: E402
from pgjax.envs.differentiable import differentiable as make_differentiable  # noqa: E402
from pgjax.envs.protocol import ProtocolError, check_reset, check_step  # noqa: E402
from pgjax.envs.wrappers import RecordNextObs, wrap_for_training  # noqa: E402

BRAX_BACKENDS = ("mjx", "spring", "positional", "generalized")
DEFAULT_EPISODE_LENGTH = 1000

# action-space kinds of the env table
FEATURES = "discrete, described by features"  # a choice among actions given as feature vectors (Gibbs)
DISCRETE = "discrete"      # a discrete choice, flat observation (categorical MLP)
CONTINUOUS = "continuous"  # a real vector


class EnvSpec(NamedTuple):
    """One row of the env table.

    build          ``(**kw) -> bare env`` (Brax rows also take ``backend`` and ``differentiable``)
    action_space   ``FEATURES``, ``DISCRETE`` or ``CONTINUOUS``
    policy         ``(bare_env, hidden[, squash]) -> (Policy, action_to_env or None)`` (``squash``:
                   Brax rows only)
    backends       the Brax physics backends it builds with (first = default); () for pgjax's envs
    differentiable reverse-mode autodiff through ``step`` works (``apg``)
    mlp_policy     the policy reads ``hidden`` (MLP); Gibbs and linear-Gaussian policies do not
    help           one line for ``pgjax list``
    unavailable    why the env cannot run under the pinned versions ("" = it can); every method
                   is then refused on it with this reason
    exact_gradient ``(bare_env, policy_params, horizon, gamma) -> ∇J`` (a pytree like the params) of
                   J = E Σ_{t<T} γᵗ r_t from the env's start distribution, or None where no exact
                   gradient is known (``pgjax.studies.diagnostics`` reads it)
    """
    build: Callable
    action_space: str
    policy: Callable
    backends: Tuple[str, ...]
    differentiable: bool
    mlp_policy: bool
    help: str
    unavailable: str = ""
    exact_gradient: Optional[Callable] = None


def _obs_shape(env):
    return jax.eval_shape(lambda k: env.reset(k).obs, jax.random.PRNGKey(0))


def gibbs_for(env, hidden: Sequence[int] = ()):
    """Gibbs policy over the env's per-action features ``obs["features"] [A, d]`` (Eq. 11.4.4)."""
    return gibbs_policy(_obs_shape(env)["features"].shape[-1]), None


SQUASHES = ("clip", "tanh")
"""How a Gaussian MLP policy meets Brax's [-1, 1] action box: ``clip`` = tanh-bounded mean, the
sample clipped; ``tanh`` = a tanh-squashed Gaussian (the sample u recorded, tanh(u) sent)."""


def box_gaussian_for(env, hidden: Sequence[int] = (64, 64), squash: str = "clip", init_log_std: float = 0.0):
    """Gaussian MLP policy for Brax's [-1, 1] box, by ``squash`` (``SQUASHES``), log σ from ``init_log_std``."""
    if squash not in SQUASHES:
        raise ValueError(f"unknown squash {squash!r}; valid: {', '.join(SQUASHES)}")
    return (gaussian_mlp_policy(_obs_shape(env).shape[-1], env.action_size, tuple(hidden),
                                init_log_std=float(init_log_std), bounded_mean=squash == "clip",
                                tanh_squashed=squash == "tanh"),
            clip_to_box if squash == "clip" else tanh_to_box)


def linear_gaussian_for(env, hidden: Sequence[int] = (), sigma: float = 0.5):
    """u = Kx + σε from K = 0 (the LQR policy class, u = Kx as in §11.3)."""
    n = _obs_shape(env).shape[-1]
    return linear_gaussian_policy(jnp.zeros((env.action_size, n), jnp.float32), sigma), None


def categorical_for(env, hidden: Sequence[int] = (64, 64)):
    """Categorical MLP policy over the env's ``action_size`` discrete actions, from its flat obs."""
    return categorical_mlp_policy(_obs_shape(env).shape[-1], env.action_size, tuple(hidden)), None


def tabular_exact_gradient(env, theta, horizon: int, gamma):
    """∇J of the tabular MDP's finite-horizon objective at Gibbs weights θ (``pgjax.lecture.exact``)."""
    return finite_horizon_gradient(env.mdp, theta, horizon, gamma)


def bandit_exact_gradient(env, theta, horizon: int, gamma):
    """∇J = Σ_a π(a) ∇log π(a) r(a) of the one-step bandit (§11.8's worked example; horizon 1)."""
    if horizon != 1:
        raise ValueError(f"the two-action bandit has episodes of one step, got horizon {horizon}")
    acts = jnp.arange(env.features.shape[0])
    pi = jax.nn.softmax(env.features @ theta)
    scores = jax.vmap(lambda a: gibbs.score(theta, env.features, a))(acts)
    return jnp.einsum("a,ad,a->d", pi, scores, env.rewards)


def lqr_exact_gradient(env, params, horizon: int, gamma):
    """∇J of u = Kx + σε on the LQR env (``pgjax.lecture.lqr.gaussian_policy_gradient``, its noise W)."""
    W = env.noise_cov if env.noise_cov is not None else jnp.zeros_like(env.A)
    problem = LQRProblem(env.A, env.B, env.Q, env.R, horizon, W=W)
    return gaussian_policy_gradient(problem, params, env.sigma0, gamma)


def _brax(name: str):
    def build(backend: str = "mjx", differentiable: bool = False, **kw):
        if backend not in BRAX_BACKENDS:
            raise ValueError(f"unknown backend {backend!r}; valid backends: {', '.join(BRAX_BACKENDS)}")
        env = brax_envs.get_environment(name, backend=backend, **kw)
        if differentiable:
            env = make_differentiable(env)
        return env
    return build


def _own(module: str, attr: str) -> Callable:
    """A constructor that imports ``pgjax.envs.<module>`` only when the env is built."""
    def build(**kw):
        return getattr(importlib.import_module(f"pgjax.envs.{module}"), attr)(**kw)
    return build


def _brax_row(name: str, backends=BRAX_BACKENDS, help: str = "", unavailable: str = "") -> EnvSpec:
    return EnvSpec(_brax(name), CONTINUOUS, box_gaussian_for, tuple(backends), True, True,
                   help or f"Brax {name}", unavailable)


SWIMMER_BROKEN = ("Brax 0.14.2 builds swimmer with the generalized backend only, whose fluid model "
                  "(brax/fluid.py) calls jnp.clip(..., a_min=...), a keyword jax 0.10 removed")


ENVS: Dict[str, EnvSpec] = {
    "inverted_pendulum": _brax_row("inverted_pendulum", help="Brax/MuJoCo cart-pole, 1000-step balance"),
    "inverted_double_pendulum": _brax_row("inverted_double_pendulum",
                                          help="Brax/MuJoCo double pendulum on a cart"),
    "reacher": _brax_row("reacher", help="Brax/MuJoCo 2-link arm reaching a target"),
    "hopper": _brax_row("hopper", help="Brax/MuJoCo one-legged hopper (locomotion)"),
    "walker2d": _brax_row("walker2d", help="Brax/MuJoCo planar biped (locomotion)"),
    "halfcheetah": _brax_row("halfcheetah", help="Brax/MuJoCo planar cheetah (locomotion)"),
    "ant": _brax_row("ant", help="Brax/MuJoCo quadruped (locomotion)"),
    "swimmer": _brax_row("swimmer", ("generalized",), help="Brax/MuJoCo 3-link swimmer (generalized "
                                                            "backend only; cannot step under the pins)",
                         unavailable=SWIMMER_BROKEN),
    "pusher": _brax_row("pusher", help="Brax/MuJoCo arm pushing an object"),
    "humanoid": _brax_row("humanoid", help="Brax/MuJoCo humanoid (locomotion)"),
    "humanoidstandup": _brax_row("humanoidstandup", help="Brax/MuJoCo humanoid standing up"),
    "two_action": EnvSpec(_own("bandit", "TwoActionBandit"), FEATURES, gibbs_for, (), False, False,
                          "the two-action bandit of §11.8 (features 3 and 1, rewards 1 and 100)",
                          exact_gradient=bandit_exact_gradient),
    "tabular": EnvSpec(_own("tabular", "random_env"), FEATURES, gibbs_for, (), False, False,
                       "a random 4-state, 3-action MDP with exact J and ∇J (pgjax.envs.tabular)",
                       exact_gradient=tabular_exact_gradient),
    "lqr": EnvSpec(_own("lqr", "LQREnv"), CONTINUOUS, linear_gaussian_for, (), True, False,
                   "the double-integrator LQR, u = Kx + σε (§11.3; exact ∇J in pgjax.lecture.lqr)",
                   exact_gradient=lqr_exact_gradient),
    "tetris": EnvSpec(_own("tetris", "Tetris"), FEATURES, gibbs_for, (), False, False,
                      "10×20 Tetris with afterstate features (Bertsekas–Ioffe / Dellacherie)"),
}
"""The env table: ``pgjax list``, the CLI, validation and the README's env table derive from it."""


def _gymnax_row(name: str, help: str) -> EnvSpec:
    """gymnax task ``name``'s row; refused with how to install gymnax where it is missing."""
    return EnvSpec(_gymnax.builder(name), DISCRETE, categorical_for, (), False, True, help, _gymnax.missing())


ENVS.update({name: _gymnax_row(name, help) for name, help in _gymnax.TASKS.items()})

BRAX_ENVS = tuple(n for n, s in ENVS.items() if s.backends)

from pgjax.envs import playground  # noqa: E402  (imports no Playground module until a row is built)


def _playground_row(name: str, what: str) -> EnvSpec:
    """MuJoCo Playground's DM Control task ``name``; its backends are MJX implementations."""
    return EnvSpec(playground.builder(name), CONTINUOUS, box_gaussian_for, playground.IMPLS, False, True,
                   f"DM Control {what} (MuJoCo Playground)", playground.not_installed_reason())


ENVS.update({name: _playground_row(name, what) for name, what in playground.TASKS.items()})


def env_names():
    """All names ``make`` accepts."""
    return tuple(ENVS)


def brax_registered() -> Dict[str, type]:
    """The names registered with Brax (``brax.envs.register_environment``) that ``ENVS`` lacks: each
    gets a row on first use (``spec``). Brax keeps its registry in the module's ``_envs`` dict."""
    return {n: c for n, c in getattr(brax_envs, "_envs", {}).items() if n not in ENVS}


def spec(name: str) -> EnvSpec:
    """The env table row of ``name``; a name registered with Brax but not in ``ENVS`` gets its row
    derived and registered here (``brax_row_for``). ``ValueError`` naming the close matches
    (or the valid envs) otherwise."""
    if name in ENVS:
        return ENVS[name]
    foreign = brax_registered()
    if isinstance(name, str) and name in foreign:
        return _register(name, brax_row_for(name, foreign[name]), _source_digest(foreign[name]))
    if isinstance(name, str) and playground.other_task(name):
        raise ValueError(f"env {name!r} is a MuJoCo Playground task without a pgjax row (only the DM Control "
                         f"tasks {', '.join(playground.TASKS)} have one); build it with pgjax.envs.playground.load "
                         f"and register it (docs/extending.md)")
    known = list(ENVS) + list(foreign)
    by_lower = {n.lower(): n for n in known}
    close = [by_lower[c] for c in difflib.get_close_matches(str(name).lower(), by_lower, n=3, cutoff=0.7)]
    if close:
        raise ValueError(f"unknown env {name!r}; close matches: {', '.join(close)} (`pgjax list` shows every env)")
    raise ValueError(f"unknown env {name!r}; valid envs: {', '.join(known)}")


def brax_row_for(name: str, cls: type) -> EnvSpec:
    """The row of a class registered with Brax as ``name``: a continuous Gaussian MLP policy over
    Brax's [-1, 1] box (``box_gaussian_for``). A class whose constructor takes ``backend`` (a
    ``PipelineEnv``) lists Brax's backends, its own default first, and is differentiable as pgjax's
    Brax rows are; any other builds as ``brax.envs.get_environment(name)`` does, with no backend to
    choose and not differentiable, since pgjax cannot know what its step is made of."""
    try:
        default = inspect.signature(cls).parameters.get("backend")
    except (TypeError, ValueError):   # no inspectable signature: build it as Brax would
        default = None
    where = f"{cls.__module__}.{cls.__qualname__}"
    if default is None:
        return EnvSpec(functools.partial(brax_envs.get_environment, name), CONTINUOUS, box_gaussian_for, (),
                       False, True, f"registered with Brax ({where}); its own physics")
    first = default.default if default.default in BRAX_BACKENDS else BRAX_BACKENDS[0]
    return EnvSpec(_brax(name), CONTINUOUS, box_gaussian_for,
                   (first,) + tuple(b for b in BRAX_BACKENDS if b != first), True, True,
                   f"registered with Brax ({where})")


_FOREIGN: Dict[str, Tuple[EnvSpec, Optional[str]]] = {}
"""Rows whose code lives outside pgjax (``register``, ``spec``'s Brax rows, ``adopt``): the row and a
sha256 of the file that defines it (None: none can be read, or an env object)."""


def _source_digest(obj) -> Optional[str]:
    """sha256 of the source file defining ``obj`` (a class, function or ``functools.partial``), else None."""
    obj = obj.func if isinstance(obj, functools.partial) else obj
    try:
        with open(inspect.getsourcefile(obj), "rb") as f:
            return hashlib.sha256(f.read()).hexdigest()
    except (TypeError, OSError):
        return None


def _register(name: str, row: EnvSpec, digest: Optional[str]) -> EnvSpec:
    ENVS[name] = row
    _FOREIGN[name] = (row, digest)
    return row


def foreign(name: str) -> bool:
    """``name``'s row was registered from outside pgjax (``register``, a Brax-registered name, an env
    object): ``check_protocol`` checks it at the door and its code joins the cache key."""
    entry = _FOREIGN.get(name)
    return entry is not None and entry[0] is ENVS.get(name)


def code_digest(name: str) -> Optional[str]:
    """sha256 of the file defining a ``foreign`` row's env (what the program cache key adds to pgjax's
    own source digest); None for an env object, whose constructor's arguments no key can hold."""
    return _FOREIGN[name][1] if foreign(name) else None


def register(name: str, spec_row: EnvSpec) -> EnvSpec:
    """Add ``spec_row`` to the env table as ``name`` (research code's own env; docs/extending.md), so
    ``make``, ``pgjax list``, the presets and every method's refusal rules see it. ``ValueError`` for
    a taken name or a row that is not an ``EnvSpec``."""
    if name in ENVS:
        raise ValueError(f"cannot register env {name!r}: the name is taken")
    if not isinstance(spec_row, EnvSpec):
        raise ValueError(f"env {name!r}: expected an EnvSpec row, got {type(spec_row).__name__}")
    if spec_row.action_space not in (FEATURES, DISCRETE, CONTINUOUS):
        raise ValueError(f"env {name!r}: action_space must be FEATURES, DISCRETE or CONTINUOUS")
    return _register(name, spec_row, _source_digest(spec_row.build))


def _given(env, **kw):
    if kw:
        raise ValueError(f"an env object is built already and takes no arguments, got {sorted(kw)}")
    return env


def adopt(env) -> str:
    """The name of a row for the env *object* ``env`` (a bare env in Brax's protocol), registering one
    the first time: ``type(env).__name__`` (``-2``, ``-3``, … when taken), a Gaussian MLP policy over
    Brax's box, no backends, not differentiable. ``ValueError`` for what is not a bare env."""
    if not (callable(getattr(env, "reset", None)) and callable(getattr(env, "step", None))):
        raise ValueError("expected an env name or an env object with reset(key) and step(state, action); "
                         f"got {type(env).__name__}")
    if isinstance(env, Wrapper):
        raise ValueError(f"pass the bare env, not a {type(env).__name__}: pgjax adds the time limit and "
                         "auto-reset itself (pgjax.envs.wrap_for_training)")
    for name, row in ENVS.items():
        b = row.build
        if isinstance(b, functools.partial) and b.func is _given and b.args[0] is env:
            return name
    base = type(env).__name__
    taken = set(ENVS) | set(brax_registered())
    name = next(n for n in (base if i == 1 else f"{base}-{i}" for i in range(1, len(taken) + 2)) if n not in taken)
    where = f"{type(env).__module__}.{type(env).__qualname__}"
    _register(name, EnvSpec(functools.partial(_given, env), CONTINUOUS, box_gaussian_for, (), False, True,
                            f"an env object ({where}) given to make_config"), None)
    return name


def make(name: str, episode_length: int = DEFAULT_EPISODE_LENGTH, backend: Optional[str] = None,
         wrap: bool = True, differentiable: bool = False, **kw):
    """Build env ``name`` (Brax or pgjax's own) with a time limit and auto-reset.

    ``backend`` applies to Brax envs only (default: the row's first backend, ``mjx``);
    ``differentiable=True`` makes an MJX env reverse-mode differentiable (``pgjax.agents.apg``).
    ``wrap=False`` returns the bare env.
    """
    row = spec(name)
    if row.backends:
        backend = row.backends[0] if backend is None else backend
        if backend not in row.backends:
            raise ValueError(f"env {name!r} does not build with backend {backend!r}; "
                             f"valid backends: {', '.join(row.backends)}")
        env = row.build(backend=backend, differentiable=differentiable, **kw)
    else:
        if backend is not None:
            raise ValueError(f"env {name!r} is pgjax's own and takes no physics backend")
        env = row.build(**kw)
    return wrap_for_training(env, episode_length) if wrap else env


__all__ = ["make", "spec", "env_names", "register", "wrap_for_training", "RecordNextObs", "ENVS", "EnvSpec",
           "BRAX_ENVS", "BRAX_BACKENDS", "SQUASHES", "FEATURES", "DISCRETE", "CONTINUOUS", "gibbs_for",
           "box_gaussian_for", "linear_gaussian_for", "categorical_for", "brax_registered", "adopt", "foreign",
           "code_digest", "check_reset", "check_step", "ProtocolError"]
