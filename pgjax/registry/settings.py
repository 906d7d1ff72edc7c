"""The settings table: one row per setting that a preset, an override, a flag or a sweep may name.

A row states the value's type, its generic default, the values it accepts, one line of help, who
reads it and where its value goes. Everything else derives from the rows: the CLI's flags and
``--help`` (``pgjax.cli._common``), coercion and validation (``coerce``), which settings a run
reads (``reads``: the method row names its own, ``pgjax.registry.methods``; the env's follow from
its env row), the defaults of an env without a preset, how an older record is completed, and
the presets tables (``pgjax.registry.presets``).

Who reads a setting (``Setting.read``):

``RUN``             every run
``METHOD``          the methods whose row names it in ``Method.reads``
``ENV``             the envs for which ``Setting.env_reads(env spec)`` holds
``METHOD_OR_ENV``   either (``hidden``: the policy's MLP or the critic's)
``METHOD_AND_ENV``  both (``normalize_obs``: a method that reads the loop's observations, on an env
                    whose observations are flat floats)

Where a value goes (``pgjax.registry.presets.build``): an ``HParams`` field of its name, a
``TrainConfig`` field of its name, a keyword of the env's policy factory (``policy_arg``; the env
then reads it when its factory takes that keyword), or one of the few derived fields ``build``
states (the episode length, the backend, the layer sizes, the update's epochs).
"""
from __future__ import annotations

import inspect
import math
from typing import Any, Callable, Dict, Mapping, NamedTuple, Optional, Tuple, Union

from pgjax import envs
from pgjax.agents.train import HPARAM_BOUNDS, Bounds, HParams

RUN = "every run"
METHOD = "the method"
ENV = "the env"
METHOD_OR_ENV = "the method or the env"
METHOD_AND_ENV = "the method and the env"
READERS = (RUN, METHOD, ENV, METHOD_OR_ENV, METHOD_AND_ENV)

TYPES = (int, float, bool, str, tuple)   # tuple: layer sizes
MAX_LAYER = 2 ** 16


class ConfigError(ValueError):
    """A bad env/method/setting combination: one line naming the setting and what is valid."""


class Setting(NamedTuple):
    """One row of the settings table (the dict key is its name).

    type        ``int``, ``float``, ``bool``, ``str`` or ``tuple`` (layer sizes); first, so
                ``SETTINGS[name][0]`` is the type
    help        one line for ``--help`` and ``pgjax list --settings``
    default     the generic preset (an env without a ``PRESETS`` row); None: ``derive`` gives it
    bounds      the accepted numbers (``pgjax.agents.train.Bounds``; integers: ``[1, max]``, layer
                sizes: each size); None: any finite number
    choices     the accepted strings: a tuple, or ``env spec -> tuple`` (``backend``)
    read        who reads it (the module docstring); ``env_reads(env spec) -> bool`` for ``ENV`` rows
    derive      ``(settings, env spec) -> value`` where a preset leaves it unset (``critic_hidden``:
                the run's ``hidden``)
    before      ``record -> value`` a run recorded before the setting existed ran with
                (``presets.completed``); None: no such rule, the record stays as it is
    policy_arg  the value is a keyword of the env's policy factory (``squash``, ``init_log_std``)
    flags       extra CLI spellings kept from earlier releases
    unused      why a method that does not read it refuses it, when that needs saying (``{method}``)
    unused_env  likewise for an env (``{env}``)
    in_table    a column of the README's presets table
    """
    type: type
    help: str
    default: Any = None
    bounds: Optional[Bounds] = None
    choices: Union[None, Tuple[str, ...], Callable] = None
    read: str = METHOD
    env_reads: Optional[Callable] = None
    derive: Optional[Callable] = None
    before: Optional[Callable] = None
    policy_arg: bool = False
    flags: Tuple[str, ...] = ()
    unused: str = ""
    unused_env: str = ""
    in_table: bool = False

    def env_reads_it(self, spec: envs.EnvSpec, name: str) -> bool:
        """Whether the env of ``spec`` reads this setting (called ``name``)."""
        if self.policy_arg:
            return name in inspect.signature(spec.policy).parameters
        return bool(self.env_reads and self.env_reads(spec))

    def is_read(self, by_method: bool, by_env: bool) -> bool:
        """Whether a run reads it, given whether its method and its env do."""
        return {RUN: True, METHOD: by_method, ENV: by_env, METHOD_OR_ENV: by_method or by_env,
                METHOD_AND_ENV: by_method and by_env}[self.read]


def _flat_obs(spec: envs.EnvSpec) -> bool:
    """The env's observation is a flat float array (Gibbs envs observe per-action features)."""
    return spec.action_space != envs.FEATURES


def _int(help: str, default: int, most: int, read: str = METHOD, **kw) -> Setting:
    return Setting(int, help, default, Bounds(1, most), read=read, **kw)


def _hparam(name: str, help: str, **kw) -> Setting:
    """The row of an ``HParams`` leaf: its default and its range (if any) from ``pgjax.agents.train``."""
    return Setting(float, help, HParams._field_defaults[name], HPARAM_BOUNDS.get(name), **kw)


SETTINGS: Dict[str, Setting] = {
    "num_envs": _int("parallel envs per seed", 64, 2 ** 20, RUN, in_table=True),
    "num_steps": _int("rollout length per iteration (Monte Carlo methods: the episode length)", 32, 10 ** 5,
                      in_table=True, unused="{method} rolls out whole episodes: num_steps is episode_length "
                                            "(set episode_length instead)"),
    "num_iterations": _int("updates in the run", 500, 10 ** 9, RUN, flags=("--iterations",), in_table=True),
    "eval_every": _int("iterations between evaluations (a chunk)", 50, 10 ** 7, RUN, in_table=True),
    "eval_envs": _int("separate eval envs per seed (deterministic policy)", 8, 2 ** 16, RUN),
    "num_epochs": _int("passes over each rollout (minibatched methods)", 4, 10 ** 3, flags=("--epochs",),
                       in_table=True),
    "num_minibatches": _int("minibatches per pass (minibatched methods)", 4, 2 ** 20, flags=("--minibatches",),
                            in_table=True),
    "critic_epochs": _int("npg/trpo: the critic's passes over each rollout, after the policy's one step", 1,
                          10 ** 3, before=lambda rec: 1),   # before it: one combined step
    "critic_minibatches": _int("npg/trpo: the critic's minibatches per pass", 1, 2 ** 20, before=lambda rec: 1),
    "episode_length": _int("time limit of an episode", 1000, 10 ** 6, RUN, in_table=True),
    "backend": Setting(str, "Brax physics backend (unset: the env's first, `pgjax list`)",
                       choices=lambda spec: spec.backends, read=ENV, env_reads=lambda spec: bool(spec.backends),
                       derive=lambda s, spec: spec.backends[0], in_table=True),
    "hidden": Setting(tuple, "hidden layer sizes of the MLP policy (and of the critic unless critic_hidden "
                             "is set)", (64, 64), Bounds(1, MAX_LAYER), read=METHOD_OR_ENV,
                      env_reads=lambda spec: spec.mlp_policy, in_table=True),
    "critic_hidden": Setting(tuple, "hidden layer sizes of the critic(s); unset: hidden's", None,
                             Bounds(1, MAX_LAYER), derive=lambda s, spec: s["hidden"],
                             before=lambda rec: rec.get("hidden"), in_table=True),
    "squash": Setting(str, "Gaussian policy in the [-1, 1] box: clip (tanh-bounded mean, sample clipped) "
                           "or tanh (tanh-squashed Gaussian)", "clip", choices=envs.SQUASHES, read=ENV,
                      policy_arg=True, in_table=True),
    "init_log_std": Setting(float, "initial log σ of the Gaussian policy in the box (σ before the tanh)", 0.0,
                            read=ENV, policy_arg=True, in_table=True),
    "anneal_lr": Setting(bool, "anneal the learning rate linearly to 0 over the run", True, in_table=True),
    "normalize_obs": Setting(bool, "normalise observations by their running mean and variance (flat float "
                                   "observations: Brax envs, lqr)", False, read=METHOD_AND_ENV,
                             env_reads=_flat_obs, in_table=True,
                             unused_env="normalize_obs applies to flat float observations; {env}'s observations "
                                        "are per-action features (a Gibbs policy), which are never normalised"),
    "lr": _hparam("lr", "learning rate", in_table=True),
    "gamma": _hparam("gamma", "discount γ", in_table=True),
    "lam": _hparam("lam", "GAE λ", in_table=True),
    "ent_coef": _hparam("ent_coef", "entropy bonus", in_table=True),
    "vf_coef": _hparam("vf_coef", "critic loss weight"),
    "clip_eps": _hparam("clip_eps", "PPO clipping ε"),
    "max_grad_norm": _hparam("max_grad_norm", "global gradient-norm clip", in_table=True),
    "max_kl": _hparam("max_kl", "npg/trpo KL budget per step, ½ΔθᵀFΔθ"),
    "damping": _hparam("damping", "npg/trpo Fisher damping δ (F + δI)"),
    "fisher_beta": _hparam("fisher_beta", "npg_empirical: running-average weight β of the empirical Fisher"),
    "npg_lambda": _hparam("npg_lambda", "npg_empirical with the fixed-λ step: Δθ = G̃⁻¹g / 2λ"),
    "reward_scale": _hparam("reward_scale", "rewards are multiplied by it before the estimators (eval unscaled)"),
    "q_baseline": _hparam("q_baseline", "q_actor_critic: weights Q_φ(s, a) − q_baseline·V_φ(s) (0: Q alone, "
                                        "1: the advantage)"),
    "discount_weighting": _hparam("discount_weighting", "1: weight step t's term by γᵗ, unbiased for the "
                                                        "discounted objective (Thomas 2014); 0: the "
                                                        "common, biased form"),
}
"""Every setting a preset, an override, a flag or a sweep may name; its order is the order of
``--help`` and of the settings a ``config.json`` records."""


def register(name: str, setting: Setting) -> Setting:
    """Add ``setting`` to the table as ``name`` (research code's own settings; see docs/extending.md).

    Refused (``ValueError``): a name already taken or not an identifier, an unknown type or reader,
    a default that ``coerce`` refuses. Only an ``HParams``/``TrainConfig`` field of the same name or
    ``policy_arg`` carries a value into the run (``presets.build``)."""
    if not name.isidentifier() or name in SETTINGS:
        raise ValueError(f"cannot register setting {name!r}: " + ("the name is taken" if name in SETTINGS
                                                                   else "not an identifier"))
    if setting.type not in TYPES:
        raise ValueError(f"setting {name!r}: type must be one of {', '.join(t.__name__ for t in TYPES)}")
    if setting.read not in READERS:
        raise ValueError(f"setting {name!r}: read must be one of {READERS}")
    SETTINGS[name] = setting
    try:
        if setting.default is not None and not callable(setting.choices):
            coerce(name, setting.default)
    except ConfigError as err:
        del SETTINGS[name]
        raise ValueError(f"setting {name!r}: its default is refused: {err}") from None
    return setting


def generic() -> Dict[str, Any]:
    """The generic preset: every row's default (a row without one is left to ``derive``)."""
    return {k: s.default for k, s in SETTINGS.items() if s.default is not None}


def reads(method_reads, spec: envs.EnvSpec) -> Tuple[str, ...]:
    """The settings a run reads, in ``SETTINGS`` order, from the method row's ``reads`` and the env row."""
    return tuple(k for k, s in SETTINGS.items() if s.is_read(k in method_reads, s.env_reads_it(spec, k)))


def coerce(name: str, value, spec: Optional[envs.EnvSpec] = None):
    """``value`` as the type of ``name``'s row, checked against its bounds and choices (``spec``: the
    env, for choices that depend on it); ``ConfigError`` naming the setting otherwise."""
    row = SETTINGS[name]
    typ, b = row.type, row.bounds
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
        if b is not None and value > b.high:
            raise ConfigError(f"{name} must be at most {b.high:,}, got {value!r}")
        return int(value)
    if typ is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{name} must be a number, got {value!r}")
        if not math.isfinite(value):
            raise ConfigError(f"{name} must be finite, got {value!r}")
        if b is not None and value not in b:
            raise ConfigError(f"{name} must be {b}, got {float(value)}")
        return float(value)
    if typ is tuple:
        sizes = tuple(value) if isinstance(value, (list, tuple)) else None
        if not sizes or any(isinstance(n, bool) or not isinstance(n, int) or (b is not None and n not in b)
                            for n in sizes):
            raise ConfigError(f"{name} must be a non-empty list of positive layer sizes, got {value!r}")
        return sizes
    if not isinstance(value, typ):
        raise ConfigError(f"{name} must be a {typ.__name__}, got {value!r}")
    choices = row.choices(spec) if callable(row.choices) and spec is not None else row.choices
    if isinstance(choices, tuple) and value not in choices:
        raise ConfigError(f"{name} must be one of {', '.join(choices)}, got {value!r}")
    return value


def show(value) -> str:
    """A setting's value as the tables and ``--help`` print it (layer sizes ``64,64``, floats ``%g``)."""
    if isinstance(value, (tuple, list)):
        return ",".join(map(str, value))
    return f"{value:g}" if isinstance(value, float) else str(value)


def accepts(name: str) -> str:
    """What ``name`` accepts, in words (``pgjax list --settings``, ``--help``)."""
    row = SETTINGS[name]
    if row.type is int:
        return f"1 … {row.bounds.high:,}" if row.bounds else "a positive integer"
    if row.type is float:
        return str(row.bounds) if row.bounds else "finite"
    if row.type is tuple:
        return "layer sizes"
    if row.type is bool:
        return "true / false"
    return "per env" if callable(row.choices) else ", ".join(row.choices or ()) or "a string"


def readers(name: str, method_rows: Mapping[str, Any]) -> str:
    """Who reads ``name``: its reader, with the methods that name it where a method's reading counts."""
    row = SETTINGS[name]
    if row.read in (RUN, ENV):
        return row.read
    names = [m for m, r in method_rows.items() if name in r.reads]
    who = "every method" if len(names) == len(method_rows) else ", ".join(names) or "no method"
    return who + {METHOD: "", METHOD_OR_ENV: "; or the env", METHOD_AND_ENV: "; and the env"}[row.read]


def markdown_table(method_rows: Mapping[str, Any]) -> str:
    """The settings table (``pgjax list --settings``): name, type, generic default, accepted values,
    who reads it, help."""
    rows = ["| setting | type | generic | accepts | read by | what |", "|---|---|---|---|---|---|"]
    for k, s in SETTINGS.items():
        default = "—" if s.default is None else show(s.default)
        rows.append(f"| `{k}` | {s.type.__name__} | {default} | {accepts(k)} | {readers(k, method_rows)} "
                    f"| {s.help} |")
    return "\n".join(rows)


__all__ = ["Setting", "SETTINGS", "ConfigError", "register", "generic", "reads", "coerce", "show", "accepts",
           "readers", "markdown_table", "RUN", "METHOD", "ENV", "METHOD_OR_ENV", "METHOD_AND_ENV", "MAX_LAYER"]
