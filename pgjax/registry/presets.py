"""Presets: ``make_config(env, method, **overrides) -> TrainConfig``, from the settings table.

``PRESETS`` holds, per env, the settings that are known to work (names of
``pgjax.registry.settings.SETTINGS``); an env absent from it uses the generic preset, the rows'
defaults. A preset may refine a setting for one method under ``"by_method"``.

A setting applies to a run only when the run reads it (``applicable``: every run, the method's
row names it in ``Method.reads``, or the env reads it, as its settings row says). Defaults that
do not apply are dropped; an override that does not apply is refused (``ConfigError``) — nothing
is silently ignored. ``resolve`` validates the settings once (each value by its row, then the
few rules between settings); the resolved, applicable settings travel with the config
(``TrainConfig.recipe``), which is what ``config.json`` records and what ``config_from_recipe``
rebuilds a run from (completing an older record by the rows' ``before`` rules).
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any, Dict, Mapping, Optional

import jax
import jax.numpy as jnp

from pgjax import envs
from pgjax.agents.train import HParams, TrainConfig
from pgjax.registry import settings as table
from pgjax.registry.methods import DIFFERENTIABLE, method as method_row, refusal
from pgjax.registry.settings import SETTINGS, ConfigError, coerce, show

MAX_ENV_STEPS = 10 ** 11
"""Upper bound on env steps per seed (num_envs × num_steps × num_iterations): a typo guard."""

_CONFIG_FIELDS = frozenset(f.name for f in dataclasses.fields(TrainConfig))
# TrainConfig fields that build derives from other settings, never from a setting of the same name
_DERIVED_FIELDS = frozenset({"num_steps", "num_epochs", "num_minibatches"})


_LOCOMOTION: Dict[str, Any] = dict(
    normalize_obs=True, squash="tanh", num_envs=64, num_steps=64, num_epochs=10, num_minibatches=16,
    num_iterations=760, eval_every=20, lr=1e-3, gamma=0.995, lam=0.95, max_grad_norm=1.0, hidden=(64, 64),
    by_method={"gae": dict(num_epochs=1, num_minibatches=4),
               # a plain surrogate has no importance ratio: one pass, as gae (ppo's clip earns 10)
               "q_actor_critic": dict(num_epochs=1, num_minibatches=4),
               "trpo": dict(num_steps=256, num_iterations=190, eval_every=5, max_kl=0.02, lr=1e-3,
                            critic_epochs=10, critic_minibatches=16)})
"""The locomotion presets' shared settings (tuned on hopper with ppo, and trpo's own row); each env
row adds the backend that is fastest for it on a CPU (README "Envs" table)."""


_DM_CONTROL: Dict[str, Any] = dict(
    normalize_obs=True, squash="tanh", gamma=0.995, lam=0.95, lr=1e-3, ent_coef=0.01, reward_scale=10.0,
    clip_eps=0.3, max_grad_norm=1.0, anneal_lr=False, episode_length=1000, num_steps=30, num_epochs=16,
    hidden=(32, 32, 32, 32), critic_hidden=(256, 256, 256, 256, 256), backend="jax",
    num_envs=64, num_minibatches=4, num_iterations=520, eval_every=52)
"""MuJoCo Playground's DM Control tasks: Playground's published Brax PPO settings
(``mujoco_playground.config.dm_control_suite_params.brax_ppo_config``: γ, learning rate, entropy
cost, reward scaling, observation normalisation, unroll 30, 16 epochs, 1000-step episodes; Brax
PPO's default networks, clip ε and GAE λ, its constant learning rate and tanh-squashed Gaussian)
scaled to a 2-core CPU: 64 envs instead of 2048, each unrolled once per update (Brax's PPO unrolls
each 16 times), so 4 minibatches of 16 envs instead of 32 of 1024 unrolls; 520 updates (998,400 env
steps, 10 evaluations) instead of 60M steps; global-norm clip 1 (Brax's clips nothing)."""


def _refined(row: Dict[str, Any], **by_method: Dict[str, Any]) -> Dict[str, Any]:
    """``row`` with each ``method=settings`` merged into its ``by_method[method]`` (an env's own
    per-method tuning on top of the shared row's)."""
    merged = dict(row.get("by_method", {}))
    for method, settings in by_method.items():
        merged[method] = dict(merged.get(method, {}), **settings)
    return dict(row, by_method=merged)


PRESETS: Dict[str, Dict[str, Any]] = {
    "inverted_pendulum": dict(num_envs=64, num_steps=32, num_iterations=240, eval_every=24,
                              num_epochs=4, num_minibatches=4, lr=1e-3, gamma=0.97, lam=0.95,
                              hidden=(32, 32)),
    "inverted_double_pendulum": dict(num_envs=64, num_steps=32, num_iterations=1000, eval_every=50,
                                     num_epochs=4, num_minibatches=4, lr=1e-3, gamma=0.97,
                                     lam=0.95, hidden=(64, 64)),
    "hopper": dict(_LOCOMOTION, backend="spring"),
    "walker2d": dict(_LOCOMOTION, backend="spring"),
    "halfcheetah": _refined(dict(_LOCOMOTION, backend="spring", num_epochs=4),
                            gae=dict(num_minibatches=16), trpo=dict(max_kl=0.1)),
    "ant": _refined(dict(_LOCOMOTION, backend="mjx", init_log_std=-1.0, ent_coef=0.01, lr=3e-4),
                    trpo=dict(max_kl=0.01)),
    "humanoid": dict(_LOCOMOTION, backend="spring"),
    "reacher": dict(_LOCOMOTION, backend="spring"),
    "tabular": dict(num_envs=64, num_steps=10, num_iterations=200, eval_every=20, num_epochs=1,
                    num_minibatches=1, lr=0.05, gamma=0.99, episode_length=10, hidden=(32,),
                    anneal_lr=False),
    "two_action": dict(num_envs=32, num_steps=1, num_iterations=100, eval_every=10, num_epochs=1,
                       num_minibatches=1, lr=0.05, gamma=1.0, lam=1.0, episode_length=1,
                       hidden=(8,), anneal_lr=False),
    "lqr": dict(num_envs=64, num_steps=50, num_iterations=100, eval_every=10, num_epochs=1,
                num_minibatches=1, lr=0.01, gamma=0.99, episode_length=50, hidden=(32, 32),
                anneal_lr=False),
    "tetris": dict(num_envs=32, num_steps=200, num_iterations=100, eval_every=10, num_epochs=1,
                   num_minibatches=1, lr=0.01, gamma=1.0, episode_length=200, hidden=(32,),
                   anneal_lr=False),
}
"""Per-env defaults (see the README's "Presets" table, generated by ``markdown_table``)."""
PRESETS.update({name: dict(_DM_CONTROL) for name in envs.playground.TASKS})

# gymnax's tasks: episode_length is gymnax's own time limit (max_steps_in_episode). CartPole-v1 and
# Acrobot-v1 take rejax's published PPO settings (rejax configs/gymnax/cartpole.yaml, acrobot.yaml:
# 5 envs × 100 steps, 5 epochs of 5 minibatches, lr 7.5e-4, clip 0.2, entropy 0.01, grad norm 0.5,
# 100k steps; Acrobot with normalised observations).
_REJAX_CLASSIC = dict(num_envs=5, num_steps=100, num_epochs=5, num_minibatches=5, lr=7.5e-4, gamma=0.99,
                      lam=0.95, ent_coef=0.01, max_grad_norm=0.5, hidden=(64, 64), eval_every=20,
                      num_iterations=200, episode_length=500)
# MinAtar: pgjax's own choice (no published peer config was found to read): 64 envs × 128 steps, 4 epochs of 8
# minibatches, 120 iterations (≈ 1M steps). npg_empirical keeps a dense P×P Fisher (P ≤ 4096), so on
# every gymnax task it takes one 4-unit hidden layer (P = 2,819 on Freeway's 700 inputs).
_MINATAR = dict(num_envs=64, num_steps=128, num_epochs=4, num_minibatches=8, lr=5e-4, gamma=0.99, lam=0.95,
                ent_coef=0.01, max_grad_norm=0.5, hidden=(64, 64), eval_every=10, num_iterations=120,
                episode_length=1000)
_SMALL_FOR_DENSE_FISHER = dict(npg_empirical=dict(hidden=(4,)))
PRESETS.update({name: _refined(row, **_SMALL_FOR_DENSE_FISHER) for name, row in {
    "CartPole-v1": dict(_REJAX_CLASSIC),
    "Acrobot-v1": dict(_REJAX_CLASSIC, normalize_obs=True),
    "Breakout-MinAtar": dict(_MINATAR),
    "SpaceInvaders-MinAtar": dict(_MINATAR),
    "Asterix-MinAtar": dict(_MINATAR),
    "Freeway-MinAtar": dict(_MINATAR, episode_length=2500),
}.items()})


def defaults(env: str, method: str) -> Dict[str, Any]:
    """The preset of ``env`` for ``method``: the rows' defaults, the env's row, its ``by_method``."""
    row = dict(PRESETS.get(env, {}))
    by_method = row.pop("by_method", {})
    out = table.generic()
    out.update(row)
    out.update(by_method.get(method, {}))
    return out


def register(env: str, row: Mapping[str, Any]) -> Dict[str, Any]:
    """Add the preset ``row`` of ``env`` (settings by name, optionally ``by_method``); ``ValueError``
    for a taken env or an unknown setting name."""
    if env in PRESETS:
        raise ValueError(f"cannot register a preset for {env!r}: it has one")
    named = set(row) - {"by_method"}
    for extra in row.get("by_method", {}).values():
        named |= set(extra)
    unknown = sorted(named - set(SETTINGS))
    if unknown:
        raise ValueError(f"preset {env!r} names unknown setting(s) {', '.join(unknown)}")
    PRESETS[env] = dict(row)
    return PRESETS[env]


def applicable(env: str, method: str) -> tuple:
    """The settings that ``method`` on ``env`` reads, in ``SETTINGS`` order."""
    return table.reads(method_row(method).reads, envs.spec(env))


def completed(env: str, method: str, recorded: Mapping[str, Any]) -> Dict[str, Any]:
    """Recorded settings (``config.json``, ``sweep.json``) with each setting the run reads and the
    record lacks filled by its row's ``before`` rule (what a run from before the setting ran with:
    ``critic_hidden`` = the recorded ``hidden``, ``critic_epochs`` = ``critic_minibatches`` = 1); any
    other missing setting stays missing: today's preset need not be what ran."""
    try:
        reads = applicable(env, method)
    except ValueError:              # an env or method no longer known: the record stays as it is
        return dict(recorded)
    out = dict(recorded)
    for k in reads:
        rule = SETTINGS[k].before
        if k not in out and rule is not None and rule(out) is not None:
            out[k] = rule(out)
    return out


def _refused(k: str, method: str, env: str, keys: tuple) -> str:
    """Why the run of ``method`` on ``env`` (reading ``keys``) refuses the setting ``k``."""
    row, m, e = SETTINGS[k], method_row(method), envs.spec(env)
    if row.read in (table.ENV, table.METHOD_AND_ENV) and not row.env_reads_it(e, k) and row.unused_env:
        return row.unused_env.format(env=env, method=method)
    why = dict(m.why_not).get(k)
    if why:
        return f"{k} is not used by {method}: {why}"
    if row.read in (table.METHOD, table.METHOD_AND_ENV) and k not in m.reads and row.unused:
        return row.unused.format(env=env, method=method)
    return f"{k} is not used by {method} on {env} (it reads: {', '.join(keys)})"


def resolve(env: str, method: str, total_steps: Optional[int] = None, **overrides) -> Dict[str, Any]:
    """The validated, applicable settings of ``method`` on ``env`` with ``overrides`` applied.

    ``total_steps`` (env steps per seed) sets ``num_iterations``, rounded up to whole chunks.
    """
    try:
        e = envs.spec(env)
        m = method_row(method)
    except ValueError as err:
        raise ConfigError(str(err)) from None
    why = refusal(method, env)
    if why:
        raise ConfigError(why)
    keys = applicable(env, method)
    unknown = sorted(set(overrides) - set(SETTINGS))
    if unknown:
        raise ConfigError(f"unknown setting {unknown[0]!r}; valid settings: {', '.join(SETTINGS)}")
    unused = [k for k in overrides if k not in keys]
    if unused:
        raise ConfigError(_refused(unused[0], method, env, keys))
    base = dict(defaults(env, method), **overrides)
    for k in keys:
        if base.get(k) is None and SETTINGS[k].derive is not None:
            base[k] = SETTINGS[k].derive(base, e)
    unset = [k for k in keys if base.get(k) is None]
    if unset:
        raise ConfigError(f"{unset[0]} has no preset value for {method} on {env}: set it")
    s = {k: coerce(k, base[k], e) for k in keys}
    num_steps = s["episode_length"] if m.episodic else s["num_steps"]
    per_chunk = s["num_envs"] * num_steps * s["eval_every"]
    if total_steps is not None:
        if isinstance(total_steps, bool) or not isinstance(total_steps, int) or total_steps < 1:
            raise ConfigError(f"total_steps must be a positive integer, got {total_steps!r}")
        if total_steps > MAX_ENV_STEPS:
            raise ConfigError(f"total_steps must be at most {MAX_ENV_STEPS:.0e}, got {total_steps}")
        s["num_iterations"] = max(1, math.ceil(total_steps / per_chunk)) * s["eval_every"]
    if s["num_iterations"] % s["eval_every"]:
        raise ConfigError(f"eval_every ({s['eval_every']}) must divide num_iterations "
                          f"({s['num_iterations']})")
    if s["num_envs"] * num_steps * s["num_iterations"] > MAX_ENV_STEPS:
        raise ConfigError(f"a run of more than {MAX_ENV_STEPS:.0e} env steps per seed was asked for "
                          f"(num_envs × num_steps × num_iterations)")
    if m.epochs_from:
        k = m.epochs_from[1]
        if s["num_envs"] % s[k]:
            raise ConfigError(f"{k} ({s[k]}) must divide num_envs ({s['num_envs']})")
    return s


def make_config(env, method: str, total_steps: Optional[int] = None, **overrides) -> TrainConfig:
    """``TrainConfig`` for ``method`` on ``env`` from the presets with ``overrides`` applied.

    ``env`` is a name of the env table (or one registered with Brax) or a bare env *object* in Brax's
    protocol, which gets a row of its own (``pgjax.envs.adopt``: the generic preset, a Gaussian MLP
    policy over Brax's box) and then runs as that name would. Raises ``ConfigError`` (one line) for an
    unknown name, a setting the run would not use, a bad value, a method that cannot apply to the env,
    or a registered env that does not speak the protocol — before anything is compiled.
    """
    if not isinstance(env, str):
        try:
            env = envs.adopt(env)
        except ValueError as e:
            raise ConfigError(str(e)) from None
    return build(env, method, resolve(env, method, total_steps, **overrides))


def _door(name: str, what: str, fn):
    """``fn()``; a foreign env's failure in it as one ``ConfigError`` line (its own code: any exception)."""
    try:
        return fn()
    except envs.ProtocolError as e:
        raise ConfigError(str(e)) from None
    except Exception as e:
        first = (str(e).strip().splitlines() or [""])[0]
        raise ConfigError(f"env {name!r}: {what} fails: {type(e).__name__}: {first}") from None


def _action_example(policy, act, obs):
    """The shape of the action the rollout hands to ``step`` (the policy's sample, through ``act``)."""
    def sample(key):
        a = policy.sample(policy.init(key), jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), obs), key)
        return act(a) if act is not None else a
    return jax.eval_shape(sample, jax.random.PRNGKey(0))


def build(env: str, method: str, settings: Mapping[str, Any]) -> TrainConfig:
    """``TrainConfig`` from settings ``resolve`` returned (what ``config.json`` records); not checked
    again here (``make_train`` checks the ``TrainConfig`` it is given), except that an env registered
    from outside pgjax (``envs.foreign``) is checked at the door: built, then ``reset`` and ``step``
    traced by ``jax.eval_shape`` (``envs.check_reset``, ``envs.check_step``), each failure one
    ``ConfigError`` line; its recipe records ``env_code`` (``envs.code_digest``), which the program
    cache's key then holds.

    Each setting goes to the ``HParams`` field or ``TrainConfig`` field of its name, or to the env's
    policy factory (``policy_arg`` rows); the rest is derived here: the rollout length (Monte Carlo
    methods: the episode length), the update's epochs (``Method.epochs_from``), the critic's layers."""
    e, m = envs.spec(env), method_row(method)
    s = dict(settings)
    hidden = s.get("hidden", defaults(env, method)["hidden"])
    door = envs.foreign(env)
    check = (lambda what, fn: _door(env, what, fn)) if door else (lambda what, fn: fn())
    bare = check("building it", lambda: envs.make(env, wrap=False, backend=s.get("backend"),
                                                  differentiable=DIFFERENTIABLE in m.needs and bool(e.backends)))
    if door:
        state = check("reset", lambda: envs.check_reset(bare, env, e.action_space == envs.CONTINUOUS))
    policy, act = check(f"its policy factory {getattr(e.policy, '__name__', 'policy')}", lambda: e.policy(
        bare, hidden, **{k: v for k, v in s.items() if SETTINGS[k].policy_arg}))
    if door:
        action = check("its policy's sample", lambda: _action_example(policy, act, state.obs))
        check("step", lambda: envs.check_step(bare, env, state, action))
    if m.max_policy_params is not None:   # e.g. a dense Fisher: refused here, not at init inside the compile
        size = sum(x.size for x in jax.tree.leaves(jax.eval_shape(policy.init, jax.random.PRNGKey(0))))
        if size > m.max_policy_params:
            raise ConfigError(f"{method} keeps a dense P×P matrix of the policy's parameters, at most "
                              f"{m.max_policy_params:,}; this policy on {env} has {size:,} (hidden {list(hidden)}): "
                              f"give a smaller --hidden, or use npg (matrix-free)")
    epochs, minibatches = (s[k] for k in m.epochs_from) if m.epochs_from else (1, 1)
    fields = {k: v for k, v in s.items() if k in _CONFIG_FIELDS and k not in _DERIVED_FIELDS}
    recipe = {"env": env, "method": method, "settings": _jsonable(s)}
    if door:
        recipe["env_code"] = envs.code_digest(env)
    return TrainConfig(**dict(
        fields, env=envs.wrap_for_training(bare, s["episode_length"]), policy=policy, objective=m.objective,
        num_steps=s["episode_length"] if m.episodic else s["num_steps"], eval_steps=s["episode_length"],
        episodic=m.episodic, num_epochs=epochs, num_minibatches=minibatches,
        value_hidden=tuple(s.get("critic_hidden", hidden)), action_to_env=act,
        optimizer=m.optimizer, optimizer_args=m.optimizer_args, update=m.update,
        hparams=HParams(**{k: v for k, v in s.items() if k in HParams._fields}),
        recipe=recipe))


def _jsonable(s: Mapping[str, Any]) -> Dict[str, Any]:
    return {k: list(v) if isinstance(v, tuple) else v for k, v in s.items()}


def config_from_recipe(recipe: Mapping[str, Any], **overrides) -> TrainConfig:
    """Rebuild the ``TrainConfig`` recorded as ``{"env", "method", "settings"}`` (``config.json``),
    completed by ``completed`` and with ``overrides`` applied on top."""
    for k in ("env", "method", "settings"):
        if k not in recipe:
            raise ConfigError(f"a recorded config needs {k!r}; got keys {sorted(recipe)}")
    settings = dict(completed(recipe["env"], recipe["method"], recipe["settings"]), **overrides)
    return make_config(recipe["env"], recipe["method"], **settings)


def markdown_table() -> str:
    """The README's presets table: each env's preset as ``ppo`` reads it (— where it reads no such
    setting), one column per ``in_table`` row of the settings table, generated from ``PRESETS``."""
    cols = [k for k, row in SETTINGS.items() if row.in_table]
    rows = ["| env | " + " | ".join(cols) + " | policy |", "|---" * (len(cols) + 2) + "|"]
    for name in list(PRESETS) + ["(generic)"]:
        if name == "(generic)":
            d, reads, policy = table.generic(), set(cols), "—"
            d.setdefault("critic_hidden", d["hidden"])
        else:
            d, reads = _filled(name, "ppo"), set(applicable(name, "ppo"))
            policy = envs.spec(name).policy.__name__.replace("_for", "")
        vals = [show(d[c]) if c in reads and d.get(c) is not None else "—" for c in cols]
        rows.append(f"| `{name}` | " + " | ".join(vals) + f" | {policy} |")
    return "\n".join(rows)


def _filled(env: str, method: str) -> Dict[str, Any]:
    """``defaults`` with the derived settings the run reads filled (the env's backend, ``critic_hidden``)."""
    d, e = defaults(env, method), envs.spec(env)
    for k in applicable(env, method):
        if d.get(k) is None and SETTINGS[k].derive is not None:
            d[k] = SETTINGS[k].derive(d, e)
    return d


def by_method_table() -> str:
    """The README's table of each preset's per-method refinements (its ``by_method`` entries, which
    ``markdown_table``'s ``ppo`` columns do not show), generated from ``PRESETS``."""
    groups: Dict[tuple, list] = {}
    for name, row in PRESETS.items():
        for method, extra in row.get("by_method", {}).items():
            vals = ", ".join(f"{k}={show(v)}" for k, v in extra.items())
            groups.setdefault((method, vals), []).append(f"`{name}`")
    rows = ["| envs | method | settings that replace the env's row |", "|---|---|---|"]
    rows += [f"| {', '.join(names)} | `{method}` | {vals} |" for (method, vals), names in groups.items()]
    return "\n".join(rows)


__all__ = ["make_config", "resolve", "build", "config_from_recipe", "defaults", "applicable", "completed",
           "register", "markdown_table", "by_method_table", "ConfigError", "PRESETS", "SETTINGS",
           "MAX_ENV_STEPS"]
