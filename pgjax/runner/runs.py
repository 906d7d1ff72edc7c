"""A run's lifecycle: output directory checks, the top-level run (the one driver with a run
directory's recorders), signals, and evaluation of a saved run.

``run(cfg, opts)`` trains the seeds of ``opts`` (vmapped, in groups of ``seed_batch``) chunk by
chunk with ``pgjax.runner.driver``. After every chunk its recorders (``pgjax.runner.recorders``)
append the chunk's rows to ``metrics.csv``, save the whole run state (params, optimiser state, env
states, keys, counters, observation statistics — every ``Runner`` leaf of every seed) with the
evaluations so far as checkpoint ``chunk`` (orbax), and rewrite ``summary.json`` with
``"status": "running"``. A run resumed from checkpoint k recomputes chunk k + 1 onwards from the
identical state with the identical compiled program, so its artefacts equal an uninterrupted
run's byte for byte.

Statuses and exit codes: ``finished`` 0, ``diverged`` 3 (params, optimiser state or loss became
non-finite: the run stops after that chunk and keeps the last finite checkpoint), ``interrupted``
130 (SIGINT) or 143 (SIGTERM). The first signal during training stops the run after the current
chunk; a second stops it at once (the current chunk is lost). A signal during compilation stops
at once. An artefact that cannot be written (a full disk) raises ``io.WriteFailed`` after undoing
its partial write, and nothing more is written: the files left are complete, ``summary.json``
still reads ``running`` at the last chunk it recorded, and ``--resume`` continues from the newest
checkpoint (the command prints one line, exit 74).

From Python: ``cfg, opts, state, meta = load_run(run_dir)`` rebuilds the config and restores the
newest checkpoint; ``state["groups"][g].params`` are the params of seed group g (leading axis:
the group's seeds, ``meta["seed_ids"]``). With ``normalize_obs`` the policy reads normalised
observations: act with ``pgjax.core.normalize.normalized_policy(cfg.policy, runner.obs_stats)`` (what
``evaluate_run`` and ``render_html`` do; params alone are not the policy).
"""
from __future__ import annotations

import contextlib
import dataclasses
import os
import shutil
import signal
import sys
import time
from typing import Any, Callable, Dict, List, NamedTuple, Optional

import jax
import numpy as np

from pgjax.agents.train import make_stages, seed_keys
from pgjax.core.normalize import normalized_policy
from pgjax.registry import presets
from pgjax.runner import io, lock
from pgjax.runner.driver import EXIT_DIVERGED, EXIT_FINISHED, Driver, RunError, RunState, drive, mask_runs, \
    spans_of, stop_run
from pgjax.runner.recorders import OnChunk, resume, run_dir_recorders

EXIT_SIGINT, EXIT_SIGTERM = 130, 143
MAX_SEEDS = 4096
ARTEFACTS = ("config.json", "metrics.csv", "summary.json", "learning_curve.png", io.CHECKPOINTS,
             "tensorboard", "eval.json")


class RunAxis(NamedTuple):
    """A sweep's runs: run r trains from ``keys[r]`` with the ``HParams`` row ``hparams[r]``.

    ``labels`` names the leading ``metrics.csv`` columns, each a list of R values (a sweep:
    ``{"config": …, "seed": …}``). With an axis, a run whose params or loss turn non-finite is
    marked diverged (its evaluations are NaN from then on) and the other runs go on."""
    keys: Any        # [R, 2] PRNG keys
    hparams: Any     # HParams with leaves [R]
    labels: Dict[str, list]


class RunOptions(NamedTuple):
    """How a run is executed and recorded (not part of the training config)."""
    seed: int = 0
    seeds: int = 1
    seed_index: Optional[int] = None   # run only seed i of the ``seeds``-seed run
    seed_batch: Optional[int] = None
    out: str = "runs/run"
    checkpoint_every: int = 1          # chunks between checkpoints
    quiet: bool = False
    overwrite: bool = False
    resume: bool = False
    tensorboard: bool = False


def seed_ids(opts: RunOptions) -> List[int]:
    """The seed indices this run trains (seed i uses ``fold_in(PRNGKey(seed), i)``)."""
    return [opts.seed_index] if opts.seed_index is not None else list(range(opts.seeds))


def check_options(opts: RunOptions) -> None:
    """Reject bad run options before anything compiles."""
    if not 1 <= opts.seeds <= MAX_SEEDS:
        raise RunError(f"--seeds must be in [1, {MAX_SEEDS}], got {opts.seeds}")
    if opts.seed_index is not None and not 0 <= opts.seed_index < opts.seeds:
        raise RunError(f"--seed-index must be in [0, {opts.seeds}) for --seeds {opts.seeds}, "
                       f"got {opts.seed_index}")
    n = len(seed_ids(opts))
    if opts.seed_batch is not None and (opts.seed_batch < 1 or n % opts.seed_batch):
        raise RunError(f"--seed-batch must be a positive divisor of the {n} seeds run, got {opts.seed_batch}")
    if opts.checkpoint_every < 0:
        raise RunError(f"--checkpoint-every must be >= 0, got {opts.checkpoint_every}")
    if opts.overwrite and opts.resume:
        raise RunError("--overwrite and --resume exclude each other")


def holds_run(out: str) -> bool:
    return os.path.isdir(out) and any(os.path.exists(os.path.join(out, a)) for a in ARTEFACTS)


def prepare_out_dir(opts: RunOptions) -> None:
    """Check ``opts.out`` before anything compiles: creatable, writable, not a file, not locked by
    another live writer (``lock.acquire``: held from here until ``run`` returns); a directory
    holding a run is refused unless ``overwrite`` (its artefacts are removed) or ``resume``."""
    out = opts.out
    if os.path.exists(out) and not os.path.isdir(out):
        raise RunError(f"--out {out} is a file, not a directory")
    try:
        io.make_writable_dir(out)
    except OSError as e:
        raise RunError(f"--out {out} is not writable: {e.strerror or e}") from None
    lock.acquire(out, f"--resume {out}" if opts.resume else f"--out {out}")
    try:
        if holds_run(out) and not (opts.overwrite or opts.resume):
            raise RunError(f"--out {out} already holds a run; pass --overwrite to replace it or "
                           f"--resume {out} to continue it")
        if opts.resume and not os.path.exists(os.path.join(out, "config.json")):
            raise RunError(f"--resume {out}: no config.json there, nothing to resume")
        status = _status(os.path.join(out, "summary.json"))
        if opts.resume and status in ("finished", "diverged"):
            raise RunError(f"--resume {out}: the run has {status}; nothing to continue")
    except BaseException:   # a refusal: not held on
        lock.release(out)
        raise
    if opts.overwrite:
        for a in ARTEFACTS:
            p = os.path.join(out, a)
            if os.path.isdir(p):
                shutil.rmtree(p)
            elif os.path.exists(p):
                os.remove(p)


def _status(summary: str) -> Optional[str]:
    """The status ``summary.json`` records; None when it is absent or unreadable (it is rewritten
    from the checkpoint's record after the next chunk)."""
    try:
        return io.read_json(summary).get("status")
    except (OSError, ValueError, AttributeError):
        return None


class Interrupted(BaseException):
    """A signal, raised from the handler. A BaseException like KeyboardInterrupt: JAX's persistent
    compilation cache catches ``Exception`` while reading an entry, which swallowed it (measured)."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum
        self.code = EXIT_SIGINT if signum == signal.SIGINT else EXIT_SIGTERM


class Signals:
    """SIGINT/SIGTERM while in the ``with`` block: raise ``Interrupted`` at once while ``immediate``;
    otherwise the first one is recorded (the loop stops after the chunk) and a second raises. Every
    signal is also kept in ``pending`` for ``check``: a raise can be lost (see ``_unraisable``).
    ``run`` uses it, and so do the benchmarks' resumable scripts (``benchmarks/common.py``)."""

    def __init__(self, say: Callable[[str], None]):
        self.pending: Optional[int] = None
        self.immediate = True
        self._say = say
        self._old = {}

    def __enter__(self):
        for s in (signal.SIGINT, signal.SIGTERM):
            self._old[s] = signal.signal(s, self._handle)
        self._old_hook = sys.unraisablehook
        sys.unraisablehook = self._unraisable
        return self

    def __exit__(self, *exc):
        for s, h in self._old.items():
            signal.signal(s, h)
        sys.unraisablehook = self._old_hook
        return False

    def _unraisable(self, info):
        """A raise inside a gc callback (JAX's) cannot propagate and Python prints its traceback;
        the signal is in ``pending`` and ``check`` raises it, so only the traceback is dropped."""
        if not isinstance(info.exc_value, Interrupted):
            self._old_hook(info)

    def check(self) -> None:
        """Raise a signal that arrived and was recorded (or whose raise was swallowed)."""
        if self.pending is not None:
            raise Interrupted(self.pending)

    def _handle(self, signum, frame):
        again = self.pending is not None
        self.pending = signum  # kept too: a raise inside a gc callback is ignored by Python (seen)
        if self.immediate or again:
            raise Interrupted(signum)
        self._say(f"\n{signal.Signals(signum).name}: stopping after this chunk "
                  "(send it again to stop now, losing the chunk)")


@contextlib.contextmanager
def _released(out: str):
    """Release this process's lock on ``out`` (``prepare_out_dir`` took it) however the run ends."""
    try:
        yield
    finally:
        lock.release(out)


def run(cfg, opts: RunOptions, say: Callable[[str], None] = lambda m: print(m, file=sys.stderr),
        on_chunk: Optional[Callable[[int], None]] = None, axis: Optional[RunAxis] = None):
    """Train, stream artefacts into ``opts.out``, and return ``(summary, exit_code)``.

    ``prepare_out_dir(opts)`` must have been called (the CLI does, before building anything); the
    lock it took on ``opts.out`` is released when this returns or raises.
    ``on_chunk(chunks_done)`` is called after each chunk's artefacts are written (progress hooks,
    fault-injection tests). ``axis``: train a sweep's runs (per-run keys and ``HParams``, in groups
    of ``opts.seed_batch``, the last group may be smaller; a diverged run is masked, the others go
    on) instead of ``opts``' seeds at ``cfg.hparams`` (a divergence stops the run)."""
    check_options(opts if axis is None else opts._replace(seed_batch=None))  # a sweep's last group may be smaller
    ids = list(range(len(axis.labels["seed"]))) if axis else seed_ids(opts)
    state = RunState(cfg, ids, axis.labels if axis else {"seed": ids}, masked=axis is not None)
    desc = f"{cfg.recipe['env']}/{cfg.recipe['method']} ×{len(ids)} seeds" if cfg.recipe else "run"
    recorders = run_dir_recorders(opts.out, opts.checkpoint_every, say, desc, opts.quiet, opts.tensorboard)
    recorders += [OnChunk(on_chunk)] if on_chunk is not None else []
    with Signals(say) as sig, _released(opts.out):
        t0 = time.perf_counter()
        try:
            keys = axis.keys if axis else seed_keys(opts.seed, opts.seeds)[np.asarray(ids)]
            driver = Driver(cfg, keys, axis.hparams if axis else None, opts.seed_batch)
            if opts.resume:
                resume(opts.out, driver, state, say)
            for r in recorders:
                r.begin(state)
            t_initial = time.perf_counter()
            if state.initial is None:
                state.initial = driver.evaluate().mean(-1)
            state.compiled(t0, t_initial)
            sig.check()   # a raise swallowed on the way (e.g. inside a gc callback)
        except Interrupted as e:
            say(f"interrupted ({e}) before training started: nothing to save")
            return None, e.code
        sig.immediate, sig.pending = False, None
        try:
            try:
                drive(driver, state, recorders, mask_runs if axis else stop_run, between=sig.check)
            except Interrupted as e:
                state.status, state.message, state.code = "interrupted", f"interrupted by {e}", e.code
            sig.pending = None
            for r in recorders:
                r.end(state)
        except io.WriteFailed as e:   # nothing more is written: the files kept are those before it
            kept = io.latest_step(opts.out)
            e.context = (f"after chunk {state.chunks_done} of {state.num_chunks}; the newest checkpoint is "
                         + (f"chunk {kept}" if kept else "none: a resume starts again"))
            raise
    return state.summary(), state.code


def read_record(run_dir: str) -> dict:
    """``run_dir/config.json`` after ``check_record``, else ``RunError`` naming the file
    (unreadable, not JSON)."""
    path = os.path.join(run_dir, "config.json")
    try:
        rec = io.read_json(path)
    except OSError as e:
        raise RunError(f"{path} cannot be read: {e.strerror or e}") from None
    except ValueError as e:   # JSONDecodeError, UnicodeDecodeError
        raise RunError(f"{path} is not valid JSON ({e}); edited by hand or damaged") from None
    check_record(rec, path)
    return rec


def check_record(rec, path: str) -> None:
    """``RunError`` naming ``path`` unless ``rec`` is a pgjax run record whose settings all exist
    in this pgjax (another version may have written settings that no longer exist)."""
    missing = [k for k in ("env", "method", "settings") if not isinstance(rec, dict) or k not in rec]
    if missing:
        raise RunError(f"{path} is not a pgjax config.json (no {missing[0]!r})")
    if not isinstance(rec["settings"], dict):
        raise RunError(f"{path}: 'settings' must be an object of setting: value, got {rec['settings']!r}")
    unknown = [k for k in rec["settings"] if k not in presets.SETTINGS]
    if unknown:
        wrote = (rec.get("versions") or {}).get("pgjax")
        by = f"pgjax {wrote}" if wrote and wrote != io.package_versions().get("pgjax") else "another pgjax version"
        raise RunError(f"{path}: setting {unknown[0]!r} does not exist in this pgjax (written by {by}, "
                       f"or edited); `pgjax list --settings` shows the settings")


def config_of_record(rec: dict, path: str):
    """The ``TrainConfig`` a checked record was built from, else ``RunError`` naming ``path`` (a
    value out of range, an unknown env or method)."""
    try:
        return presets.config_from_recipe(rec)
    except (presets.ConfigError, TypeError, ValueError, AttributeError) as e:
        raise RunError(f"{path}: {e}") from None


def load_run(run_dir: str, step: Optional[int] = None,
             say: Callable[[str], None] = lambda m: print(m, file=sys.stderr)):
    """``(cfg, opts, state, meta)`` of a saved run: its config rebuilt from ``config.json`` and the
    run state of checkpoint ``step`` (default: the newest that restores; a damaged newer one is
    named through ``say``), ``state = {"groups": [Runner, ...]}`` (the groups of ``seed_batch``
    seeds the driver trained). ``RunError`` in one line for an unreadable config.json or when no
    checkpoint restores."""
    rec = read_record(run_dir)
    cfg = config_of_record(rec, os.path.join(run_dir, "config.json"))
    opts = RunOptions(out=run_dir, **{k: rec["run"][k] for k in ("seed", "seeds", "seed_index", "seed_batch")
                                      if k in rec["run"]})
    ids = seed_ids(opts)
    init = make_stages(cfg)[0]
    keys = seed_keys(opts.seed, opts.seeds)[np.asarray(ids)]
    like = {"groups": [jax.eval_shape(jax.vmap(init, in_axes=(0, None)), keys[a:b], cfg.hparams)
                       for a, b in spans_of(len(ids), opts.seed_batch)]}
    try:
        state, meta = io.restore_state(run_dir, like, step, say=say)
    except io.DamagedCheckpoint as e:
        raise RunError(f"{run_dir}: {e}") from None
    return cfg, opts, state, meta


def evaluate_run(run_dir: str, episodes: int = 16, seed: int = 0, html: Optional[str] = None,
                 say: Callable[[str], None] = lambda m: print(m, file=sys.stderr)) -> dict:
    """Evaluate a saved run's policy (newest checkpoint: params and observation statistics) on
    ``episodes`` fresh episodes per seed with the deterministic policy, through the evaluation stage
    training uses (``make_stages``) but with keys from ``seed``; writes and returns
    ``eval.json`` (a damaged newest checkpoint is named through ``say`` and the one before used).
    ``html``: also render one episode of the first seed (Brax envs) with
    ``brax.io.html`` to that path."""
    cfg, opts, state, meta = load_run(run_dir, say=say)
    runner = jax.tree.map(lambda *xs: np.concatenate(xs), *state["groups"])   # leading axis: the seeds
    params, stats = runner.params, runner.obs_stats   # obs_stats None when the run does not normalise
    ids = meta["seed_ids"]
    keys = jax.random.split(jax.random.PRNGKey(seed), len(ids))   # fresh episodes, apart from training's
    evaluate_runner = make_stages(dataclasses.replace(cfg, eval_envs=episodes))[2]
    returns = np.asarray(jax.jit(jax.vmap(evaluate_runner))(runner, keys))
    finite = bool(np.all(np.isfinite(returns)))
    out = {"checkpoint_chunk": meta["chunks_done"], "seeds": ids, "episodes": episodes, "seed": seed,
           "return_per_seed": returns.mean(1).tolist(), "return_mean": float(returns.mean()),
           "return_std_over_seeds": float(returns.mean(1).std()), "finite": finite}
    if html:
        first = lambda t: jax.tree.map(lambda x: x[0], t)
        out["html"] = render_html(cfg, first(params), html, seed, obs_stats=first(stats))
    io.write_json(os.path.join(run_dir, "eval.json"), out)
    return out


def render_html(cfg, params, path: str, seed: int = 0, obs_stats=None) -> str:
    """One deterministic episode of a Brax env as an HTML page (``brax.io.html.render``);
    ``obs_stats``: the run's ``Runner.obs_stats`` (None: the policy reads raw observations)."""
    from brax.io import html as brax_html   # Brax only where a page is asked for
    env = cfg.env
    if not hasattr(getattr(env, "unwrapped", env), "sys"):
        raise RunError(f"--html renders Brax envs only; {cfg.recipe['env']} has no Brax system")
    act = cfg.action_to_env or (lambda a: a)
    reset, step = jax.jit(env.reset), jax.jit(env.step)
    policy = normalized_policy(cfg.policy, obs_stats)
    mode = jax.jit(lambda o: act(policy.mode(params["policy"], o)))
    s = reset(jax.random.PRNGKey(seed))
    states = [s.pipeline_state]
    for _ in range(cfg.eval_steps):
        s = step(s, mode(s.obs))
        states.append(s.pipeline_state)
        if float(s.done) > 0:
            break
    page = brax_html.render(env.unwrapped.sys.tree_replace({"opt.timestep": env.unwrapped.dt}), states)
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        f.write(page)
    os.replace(tmp, path)
    return path


__all__ = ["RunAxis", "RunOptions", "RunError", "run", "load_run", "read_record", "check_record",
           "config_of_record",
           "evaluate_run", "render_html",
           "prepare_out_dir", "holds_run", "check_options", "seed_ids", "Interrupted", "Signals", "EXIT_FINISHED",
           "EXIT_DIVERGED", "EXIT_SIGINT", "EXIT_SIGTERM"]
