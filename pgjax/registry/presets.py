"""Presets: ``make_config(env, method, **overrides) -> TrainConfig``, from one defaults table.

``PRESETS`` holds, per env, the settings that are known to work (keys are ``TrainConfig`` and
``HParams`` field names, plus ``episode_length``, ``backend`` and ``hidden``); an env absent from
it uses ``GENERIC``. A preset may refine a setting for one method under ``"by_method"``.

A *setting* applies to a run only when the method and env read it (``applicable``): e.g.
``num_steps`` is the episode length for Monte Carlo methods, ``clip_eps`` is read by ``ppo``
only, ``backend`` by Brax envs only. Defaults that do not apply are dropped; an override that
does not apply is refused (``ConfigError``) — nothing is silently ignored. The resolved,
applicable settings travel with the config (``TrainConfig.recipe``), which is what
``config.json`` records and what ``config_from_recipe`` rebuilds a run from.
"""
from __future__ import annotations

import math
from typing import Any, Dict, Mapping, Optional

from pgjax import envs
from pgjax.registry.methods import DIFFERENTIABLE, method as method_row, refusal
from pgjax.agents.train import HParams, TrainConfig, gradient_update, validate, validate_hparams

MAX_ENV_STEPS = 10 ** 11
"""Upper bound on env steps per seed (num_envs × num_steps × num_iterations): a typo guard."""

MAX_INT = {"num_envs": 2 ** 20, "num_steps": 10 ** 5, "eval_envs": 2 ** 16, "episode_length": 10 ** 6,
           "num_epochs": 10 ** 3, "num_minibatches": 2 ** 20, "critic_epochs": 10 ** 3,
           "critic_minibatches": 2 ** 20, "eval_every": 10 ** 7,
           "num_iterations": 10 ** 9}
"""Upper bounds of the integer settings (typo guards: a value past them is refused, not run)."""
MAX_LAYER = 2 ** 16


class ConfigError(ValueError):
    """A bad env/method/setting combination: one line naming the setting and what is valid."""


# name -> (type, help). Structure of a run; the HParams fields are added below from HParams itself.
STRUCTURE: Dict[str, tuple] = {
    "num_envs": (int, "parallel envs per seed"),
    "num_steps": (int, "rollout length per iteration (Monte Carlo methods: the episode length)"),
    "num_iterations": (int, "updates in the run"),
    "eval_every": (int, "iterations between evaluations (a chunk)"),
    "eval_envs": (int, "separate eval envs per seed (deterministic policy)"),
    "num_epochs": (int, "passes over each rollout (minibatched methods)"),
    "num_minibatches": (int, "minibatches per pass (minibatched methods)"),
    "critic_epochs": (int, "npg/trpo: the critic's passes over each rollout, after the policy's one step"),
    "critic_minibatches": (int, "npg/trpo: the critic's minibatches per pass"),
    "episode_length": (int, "time limit of an episode"),
    "backend": (str, "Brax physics backend"),
    "hidden": (tuple, "hidden layer sizes of the MLP policy (and of the critic unless critic_hidden is set)"),
    "critic_hidden": (tuple, "hidden layer sizes of the critic(s); unset: hidden's"),
    "squash": (str, "Gaussian policy in the [-1, 1] box: clip (tanh-bounded mean, sample clipped) "
                    "or tanh (tanh-squashed Gaussian)"),
    "init_log_std": (float, "initial log σ of the Gaussian policy in the box (σ before the tanh)"),
    "anneal_lr": (bool, "anneal the learning rate linearly to 0 over the run"),
    "normalize_obs": (bool, "normalise observations by their running mean and variance "
                            "(flat float observations: Brax envs, lqr)"),
}
HPARAM_HELP = {"lr": "learning rate", "gamma": "discount γ", "lam": "GAE λ",
               "ent_coef": "entropy bonus", "vf_coef": "critic loss weight",
               "clip_eps": "PPO clipping ε", "max_grad_norm": "global gradient-norm clip",
               "max_kl": "npg/trpo KL budget per step, ½ΔθᵀFΔθ",
               "damping": "npg/trpo Fisher damping δ (F + δI)",
               "fisher_beta": "npg_empirical: running-average weight β of the empirical Fisher",
               "npg_lambda": "npg_empirical with the fixed-λ step: Δθ = G̃⁻¹g / 2λ",
               "reward_scale": "rewards are multiplied by it before the estimators (eval unscaled)",
               "q_baseline": "q_actor_critic: weights Q_φ(s, a) − q_baseline·V_φ(s) (0: Q alone, 1: the advantage)",
               "discount_weighting": "1: weight step t's term by γᵗ, unbiased for the discounted objective "
                                     "(Nota & Thomas 2020); 0: the common, biased form"}
SETTINGS: Dict[str, tuple] = dict(STRUCTURE, **{
    f: (float, HPARAM_HELP.get(f, f.replace("_", " "))) for f in HParams._fields})
"""Every setting a preset or an override may name: ``{name: (type, help)}``."""

GENERIC: Dict[str, Any] = dict(
    num_envs=64, num_steps=32, num_iterations=500, eval_every=50, eval_envs=8, num_epochs=4,
    num_minibatches=4, critic_epochs=1, critic_minibatches=1, lr=3e-4, gamma=0.99, lam=0.95,
    ent_coef=0.0, episode_length=1000,
    hidden=(64, 64), anneal_lr=True, normalize_obs=False, squash="clip", init_log_std=0.0)

_LOCOMOTION: Dict[str, Any] = dict(
    normalize_obs=True, squash="tanh", num_envs=64, num_steps=64, num_epochs=10, num_minibatches=16,
    num_iterations=760, eval_every=20, lr=1e-3, gamma=0.995, lam=0.95, max_grad_norm=1.0, hidden=(64, 64),
    by_method={"gae": dict(num_epochs=1, num_minibatches=4),
               "trpo": dict(num_steps=256, num_iterations=190, eval_every=5, max_kl=0.02, lr=1e-3,
                            critic_epochs=10, critic_minibatches=16)})
"""The locomotion presets' shared settings (tuned on hopper, BUILD_NOTES "Locomotion presets");
each env row adds the backend that is fastest for it on a CPU (README "Envs" table)."""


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


def defaults(env: str, method: str) -> Dict[str, Any]:
    """The preset of ``env`` for ``method``: ``HParams`` defaults, GENERIC, the env's row, its ``by_method``."""
    row = dict(PRESETS.get(env, {}))
    by_method = row.pop("by_method", {})
    out = dict(HParams()._asdict(), **GENERIC)
    out.update(row)
    out.update(by_method.get(method, {}))
    return out


def with_critic_hidden(settings: Mapping[str, Any]) -> Dict[str, Any]:
    """``settings`` with an unset ``critic_hidden`` filled by its one default rule: the policy's ``hidden``."""
    out = dict(settings)
    if "hidden" in out:
        out.setdefault("critic_hidden", out["hidden"])
    return out


def completed(env: str, method: str, recorded: Mapping[str, Any]) -> Dict[str, Any]:
    """Recorded settings (``config.json``, ``sweep.json``) with each setting added to pgjax since
    filled where a rule derives it from the record (``with_critic_hidden``, for a method that reads
    ``critic_hidden``); any other missing setting stays missing: today's preset need not be what ran."""
    try:
        reads = applicable(env, method)
    except ValueError:              # an env or method no longer known: the record stays as it is
        return dict(recorded)
    return with_critic_hidden(recorded) if "critic_hidden" in reads else dict(recorded)


def applicable(env: str, method: str) -> tuple:
    """The settings that ``method`` on ``env`` reads, in ``SETTINGS`` order."""
    e, m = envs.spec(env), method_row(method)
    keys = {"num_envs", "num_iterations", "eval_every", "eval_envs", "episode_length", *m.knobs}
    if not m.episodic:
        keys.add("num_steps")
    if m.minibatched:
        keys |= {"num_epochs", "num_minibatches"}
    if m.critic_fit:
        keys |= {"critic_epochs", "critic_minibatches"}
    if "lr" in m.knobs:
        keys.add("anneal_lr")
    if e.backends:
        keys.add("backend")
    if e.mlp_policy or m.uses_critic:
        keys.add("hidden")
    if m.uses_critic:
        keys.add("critic_hidden")
    if e.policy is envs.box_gaussian_for:
        keys |= {"squash", "init_log_std"}
    if _flat_obs(e) and m.update is gradient_update:  # apg re-simulates and never reads traj.obs
        keys.add("normalize_obs")
    return tuple(k for k in SETTINGS if k in keys)


def _flat_obs(e) -> bool:
    """The env's observation is a flat float array (Gibbs envs observe per-action features)."""
    return e.action_space != envs.FEATURES


def _coerce(name: str, value):
    typ = SETTINGS[name][0]
    if typ is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{name} must be true or false, got {value!r}")
        return value
    if typ is int:
        if isinstance(value, bool) or not isinstance(value, int) and not (
                isinstance(value, float) and value.is_integer()):
            raise ConfigError(f"{name} must be an integer, got {value!r}")
        if value < 1:
            raise ConfigError(f"{name} must be a positive integer, got {value!r}")
        if value > MAX_INT.get(name, math.inf):
            raise ConfigError(f"{name} must be at most {MAX_INT[name]:,}, got {value!r}")
        return int(value)
    if typ is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{name} must be a number, got {value!r}")
        if not math.isfinite(value):
            raise ConfigError(f"{name} must be finite, got {value!r}")
        return float(value)
    if typ is tuple:
        sizes = tuple(value) if isinstance(value, (list, tuple)) else None
        if not sizes or any(isinstance(s, bool) or not isinstance(s, int) or not 1 <= s <= MAX_LAYER
                            for s in sizes):
            raise ConfigError(f"{name} must be a non-empty list of positive layer sizes, got {value!r}")
        return sizes
    if not isinstance(value, typ):
        raise ConfigError(f"{name} must be a {typ.__name__}, got {value!r}")
    return value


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
        k = unused[0]
        if k == "num_steps" and m.episodic:
            raise ConfigError(f"{method} rolls out whole episodes: num_steps is episode_length "
                              "(set episode_length instead)")
        if k == "normalize_obs" and not _flat_obs(e):
            raise ConfigError(f"normalize_obs applies to flat float observations; {env}'s observations "
                              "are per-action features (a Gibbs policy), which are never normalised")
        if k == "normalize_obs":
            raise ConfigError(f"normalize_obs is not used by {method}: it re-simulates from reset "
                              "and never reads the loop's observations")
        raise ConfigError(f"{k} is not used by {method} on {env} (it reads: {', '.join(keys)})")
    base = defaults(env, method)
    if e.backends:
        base.setdefault("backend", e.backends[0])
    base = with_critic_hidden(dict(base, **{k: overrides[k] for k in ("hidden",) if k in overrides}))
    s = {k: _coerce(k, overrides[k] if k in overrides else base[k]) for k in keys}
    if "init_log_std" in s and not math.isfinite(s["init_log_std"]):
        raise ConfigError(f"init_log_std must be finite, got {s['init_log_std']}")
    if "squash" in s and s["squash"] not in envs.SQUASHES:
        raise ConfigError(f"squash must be one of {', '.join(envs.SQUASHES)}, got {s['squash']!r}")
    if "backend" in s and s["backend"] not in e.backends:
        raise ConfigError(f"env {env!r} does not build with backend {s['backend']!r}; "
                          f"valid backends: {', '.join(e.backends)}")
    try:
        validate_hparams(HParams(**{k: v for k, v in s.items() if k in HParams._fields}))
    except ValueError as err:
        raise ConfigError(str(err)) from None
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
    for k in ("num_minibatches", "critic_minibatches"):
        if k in s and s["num_envs"] % s[k]:
            raise ConfigError(f"{k} ({s[k]}) must divide num_envs ({s['num_envs']})")
    return s


def make_config(env: str, method: str, total_steps: Optional[int] = None, **overrides) -> TrainConfig:
    """``TrainConfig`` for ``method`` on ``env`` from the presets with ``overrides`` applied.

    Raises ``ConfigError`` (one line) for an unknown name, a setting the run would not use, a bad
    value or a method that cannot apply to the env — before anything is traced or compiled.
    """
    s = resolve(env, method, total_steps, **overrides)
    return build(env, method, s)


def build(env: str, method: str, settings: Mapping[str, Any]) -> TrainConfig:
    """``TrainConfig`` from already resolved settings (what ``config.json`` records)."""
    e, m = envs.spec(env), method_row(method)
    s = dict(settings)
    base = defaults(env, method)
    hidden = s.get("hidden", base["hidden"])
    bare = envs.make(env, wrap=False, backend=s.get("backend"),
                     differentiable=DIFFERENTIABLE in m.needs and bool(e.backends))
    policy, act = e.policy(bare, hidden, **{k: s[k] for k in ("squash", "init_log_std") if k in s})
    hp_fields = {k: v for k, v in s.items() if k in HParams._fields}
    num_steps = s["episode_length"] if m.episodic else s["num_steps"]
    cfg = TrainConfig(
        env=envs.wrap_for_training(bare, s["episode_length"]), policy=policy,
        objective=m.objective, num_envs=s["num_envs"], num_steps=num_steps,
        num_iterations=s["num_iterations"], eval_every=s["eval_every"], eval_envs=s["eval_envs"],
        eval_steps=s["episode_length"], episodic=m.episodic,
        num_epochs=s.get("num_epochs", s.get("critic_epochs", 1)),     # the update's minibatch steps
        num_minibatches=s.get("num_minibatches", s.get("critic_minibatches", 1)),
        value_hidden=tuple(with_critic_hidden(dict({"hidden": hidden}, **s))["critic_hidden"]),
        action_to_env=act, anneal_lr=s.get("anneal_lr", False),
        normalize_obs=s.get("normalize_obs", False),
        optimizer=m.optimizer, optimizer_args=m.optimizer_args, update=m.update,
        hparams=HParams(**hp_fields),
        recipe={"env": env, "method": method, "settings": _jsonable(s)})
    try:
        validate(cfg)
    except (ValueError, TypeError) as err:
        raise ConfigError(str(err)) from None
    return cfg


def _jsonable(s: Mapping[str, Any]) -> Dict[str, Any]:
    return {k: list(v) if isinstance(v, tuple) else v for k, v in s.items()}


def config_from_recipe(recipe: Mapping[str, Any], **overrides) -> TrainConfig:
    """Rebuild the ``TrainConfig`` recorded as ``{"env", "method", "settings"}`` (``config.json``),
    with ``overrides`` applied on top."""
    for k in ("env", "method", "settings"):
        if k not in recipe:
            raise ConfigError(f"a recorded config needs {k!r}; got keys {sorted(recipe)}")
    settings = dict(recipe["settings"], **overrides)
    return make_config(recipe["env"], recipe["method"], **settings)


def markdown_table() -> str:
    """The README's presets table (as ``ppo`` reads them), generated from ``PRESETS``."""
    cols = ["backend", "num_envs", "num_steps", "num_iterations", "eval_every", "num_epochs",
            "num_minibatches", "lr", "anneal_lr", "gamma", "lam", "max_grad_norm", "episode_length",
            "hidden", "critic_hidden", "normalize_obs", "squash", "init_log_std", "ent_coef"]
    rows = ["| env | " + " | ".join(cols) + " | policy |", "|---" * (len(cols) + 2) + "|"]
    for name in list(PRESETS) + ["(generic)"]:
        d = dict(GENERIC) if name == "(generic)" else defaults(name, "ppo")
        e = None if name == "(generic)" else envs.spec(name)
        d["backend"] = "mjx" if e is None else d.get("backend", e.backends[0] if e.backends else "—")
        d["max_grad_norm"] = d.get("max_grad_norm", HParams().max_grad_norm)
        d = with_critic_hidden(d)
        if e is not None and e.policy is not envs.box_gaussian_for:
            d["squash"] = d["init_log_std"] = "—"
        policy = "—" if e is None else e.policy.__name__.replace("_for", "")
        vals = [",".join(map(str, d[c])) if isinstance(d[c], tuple) else f"{d[c]:g}"
                if isinstance(d[c], float) else str(d[c]) for c in cols]
        rows.append(f"| `{name}` | " + " | ".join(vals) + f" | {policy} |")
    return "\n".join(rows)


def by_method_table() -> str:
    """The README's table of each preset's per-method refinements (its ``by_method`` entries, which
    ``markdown_table``'s ``ppo`` columns do not show), generated from ``PRESETS``."""
    groups: Dict[tuple, list] = {}
    for name, row in PRESETS.items():
        for method, extra in row.get("by_method", {}).items():
            vals = ", ".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}" for k, v in extra.items())
            groups.setdefault((method, vals), []).append(f"`{name}`")
    rows = ["| envs | method | settings that replace the env's row |", "|---|---|---|"]
    rows += [f"| {', '.join(names)} | `{method}` | {vals} |" for (method, vals), names in groups.items()]
    return "\n".join(rows)


__all__ = ["make_config", "resolve", "build", "config_from_recipe", "defaults", "applicable", "completed",
           "by_method_table", "ConfigError", "PRESETS", "GENERIC", "SETTINGS", "MAX_ENV_STEPS"]
