"""A run's lifecycle: output directory checks, chunked training with streamed artefacts, the
non-finite guard, exact resume from whole-run checkpoints, signals, and evaluation of a saved run.

``run(cfg, opts)`` trains the seeds of ``opts`` (vmapped, in groups of ``seed_batch``) chunk by
chunk. After every chunk it appends the chunk's rows to ``metrics.csv``, saves the whole run state
(params, optimiser state, env states, keys, counters, observation statistics — every ``Runner``
leaf of every seed) with
the evaluations so far as checkpoint ``chunk`` (orbax), and rewrites ``summary.json`` with
``"status": "running"``. A run resumed from checkpoint k recomputes chunk k + 1 onwards from the
identical state with the identical compiled program, so its artefacts equal an uninterrupted
run's byte for byte.

Statuses and exit codes: ``finished`` 0, ``diverged`` 3 (params, optimiser state or loss became
non-finite: the run stops after that chunk and keeps the last finite checkpoint), ``interrupted``
130 (SIGINT) or 143 (SIGTERM). The first signal during training stops the run after the current
chunk; a second stops it at once (the current chunk is lost). A signal during compilation stops
at once.

From Python: ``cfg, opts, state, meta = load_run(run_dir)`` rebuilds the config and restores the
newest checkpoint; ``state["groups"][g].params`` are the params of seed group g (leading axis:
the group's seeds, ``meta["seed_ids"]``). With ``normalize_obs`` the policy reads normalised
observations: act with ``pgjax.core.normalize.normalized_policy(cfg.policy, runner.obs_stats)`` (what
``evaluate_run`` and ``render_html`` do; params alone are not the policy).
"""
from __future__ import annotations

import os
import shutil
import signal
import sys
import time
from typing import Any, Callable, Dict, List, NamedTuple, Optional

import numpy as np

from pgjax.runner import io

EXIT_FINISHED, EXIT_DIVERGED, EXIT_SIGINT, EXIT_SIGTERM = 0, 3, 130, 143
MAX_SEEDS = 4096
ARTEFACTS = ("config.json", "metrics.csv", "summary.json", "learning_curve.png", io.CHECKPOINTS,
             "tensorboard", "eval.json")


class RunError(Exception):
    """A run that cannot start (bad output directory, nothing to resume): one line, exit 2."""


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
    """Check ``opts.out`` before anything compiles: creatable, writable, not a file; a directory
    holding a run is refused unless ``overwrite`` (its artefacts are removed) or ``resume``."""
    out = opts.out
    if os.path.exists(out) and not os.path.isdir(out):
        raise RunError(f"--out {out} is a file, not a directory")
    if holds_run(out) and not (opts.overwrite or opts.resume):
        raise RunError(f"--out {out} already holds a run; pass --overwrite to replace it or "
                       f"--resume {out} to continue it")
    if opts.resume and not os.path.exists(os.path.join(out, "config.json")):
        raise RunError(f"--resume {out}: no config.json there, nothing to resume")
    summary = os.path.join(out, "summary.json")
    if opts.resume and os.path.exists(summary) and io.read_json(summary).get("status") in ("finished", "diverged"):
        raise RunError(f"--resume {out}: the run has {io.read_json(summary)['status']}; nothing to continue")
    try:
        io.make_writable_dir(out)
    except OSError as e:
        raise RunError(f"--out {out} is not writable: {e.strerror or e}") from None
    if opts.overwrite:
        for a in ARTEFACTS:
            p = os.path.join(out, a)
            if os.path.isdir(p):
                shutil.rmtree(p)
            elif os.path.exists(p):
                os.remove(p)


class Interrupted(BaseException):
    """A signal, raised from the handler. A BaseException like KeyboardInterrupt: JAX's persistent
    compilation cache catches ``Exception`` while reading an entry, which swallowed it (measured)."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


class _Signals:
    """SIGINT/SIGTERM: raise at once while ``immediate``; otherwise the first one is recorded (the
    loop stops after the chunk) and a second raises."""

    def __init__(self, say: Callable[[str], None]):
        self.pending: Optional[int] = None
        self.immediate = True
        self._say = say
        self._old = {}

    def __enter__(self):
        for s in (signal.SIGINT, signal.SIGTERM):
            self._old[s] = signal.signal(s, self._handle)
        return self

    def __exit__(self, *exc):
        for s, h in self._old.items():
            signal.signal(s, h)
        return False

    def _handle(self, signum, frame):
        again = self.pending is not None
        self.pending = signum  # kept too: a raise inside a gc callback is ignored by Python (seen)
        if self.immediate or again:
            raise Interrupted(signum)
        self._say(f"\n{signal.Signals(signum).name}: stopping after this chunk "
                  "(send it again to stop now, losing the chunk)")


def _nonfinite(tree) -> Optional[str]:
    """Path of the first leaf with a non-finite float, or None."""
    import jax
    for path, x in jax.tree_util.tree_leaves_with_path(tree):
        x = np.asarray(x)
        if np.issubdtype(x.dtype, np.floating) and not np.all(np.isfinite(x)):
            return jax.tree_util.keystr(path)
    return None


def divergence(params, opt_state, iter_metrics: dict, first_iteration: int, ids: List[int]):
    """``(one line naming the first non-finite quantity of a chunk, its iteration)``, or None when
    everything is finite.

    Checked: the loss of every iteration (an update rule that skips a non-finite update on
    purpose, reporting ``nonfinite_grad = 1``, is exempt for that iteration), then the params and
    the optimiser state at the chunk's end."""
    loss = np.asarray(iter_metrics["loss"], float)                 # [S, I]
    skipped = np.asarray(iter_metrics.get("nonfinite_grad", np.zeros_like(loss)), float) > 0
    bad = ~np.isfinite(loss) & ~skipped
    if bad.any():
        s, i = np.argwhere(bad)[np.argmin(np.argwhere(bad)[:, 1])]
        it = first_iteration + int(i)
        return f"loss is {loss[s, i]} at iteration {it} (seed {ids[s]})", it
    it = first_iteration + loss.shape[1] - 1
    for name, tree in (("params", params), ("optimiser state", opt_state)):
        where = _nonfinite(tree)
        if where:
            return f"{name} non-finite ({where}) after iteration {it}", it
    return None


def finite_runs(tree) -> np.ndarray:
    """``[R]`` bool: every floating leaf of ``tree`` is finite in run r (leaves carry the run axis
    first; scalar leaves are not per run and are skipped); ``True`` (0-d) when there are none."""
    import jax
    ok = np.ones((), bool)
    for x in jax.tree.leaves(tree):
        x = np.asarray(x)
        if np.issubdtype(x.dtype, np.floating) and x.ndim:
            ok = ok & np.all(np.isfinite(x.reshape(x.shape[0], -1)), axis=1)
    return ok


def diverged_runs(params, opt_state, iter_metrics: dict) -> np.ndarray:
    """``[R]`` bool: run r's loss (at an iteration not skipped on purpose), params or optimiser
    state is non-finite in this chunk (leaves carry the run axis first)."""
    loss = np.asarray(iter_metrics["loss"], float)                 # [R, I]
    skipped = np.asarray(iter_metrics.get("nonfinite_grad", np.zeros_like(loss)), float) > 0
    return np.any(~np.isfinite(loss) & ~skipped, axis=1) | ~finite_runs((params, opt_state))


def local_sharding(num_runs: int):
    """A ``NamedSharding`` splitting a leading run axis over this process's devices, or None
    (one device, or ``num_runs`` not divisible by their number)."""
    import jax
    from jax.sharding import Mesh, NamedSharding, PartitionSpec
    devices = jax.local_devices()
    if len(devices) < 2 or num_runs % len(devices):
        return None
    return NamedSharding(Mesh(np.asarray(devices), ("runs",)), PartitionSpec("runs"))


def _title(cfg, n_seeds: int) -> str:
    r = cfg.recipe or {}
    s = r.get("settings", {})
    keys = [k for k in ("lr", "gamma", "lam", "clip_eps", "max_kl", "num_envs", "num_steps") if k in s]
    hp = ", ".join(f"{k}={s[k]:g}" if isinstance(s[k], float) else f"{k}={s[k]}" for k in keys)
    return f"{r.get('env', '?')} · {r.get('method', '?')} · {n_seeds} seed{'s' * (n_seeds > 1)}\n{hp}"


def run(cfg, opts: RunOptions, say: Callable[[str], None] = lambda m: print(m, file=sys.stderr),
        on_chunk: Optional[Callable[[int], None]] = None, axis: Optional[RunAxis] = None):
    """Train, stream artefacts into ``opts.out``, and return ``(summary, exit_code)``.

    ``prepare_out_dir(opts)`` must have been called (the CLI does, before building anything).
    ``on_chunk(chunks_done)`` is called after each chunk's artefacts are written (progress hooks,
    fault-injection tests). ``axis``: train a sweep's runs (per-run keys and ``HParams``, in groups
    of ``opts.seed_batch``, the last group may be smaller) instead of ``opts``' seeds at
    ``cfg.hparams``. Each group's run axis is split over this process's devices when there are
    several and they divide it (``local_sharding``)."""
    import jax
    from tqdm import tqdm

    from pgjax.runner import programs
    from pgjax.agents.train import make_stages, seed_keys

    check_options(opts if axis is None else opts._replace(seed_batch=None))  # a sweep's last group may be smaller
    out = opts.out
    ids = list(range(len(axis.labels["seed"]))) if axis else seed_ids(opts)
    labels = axis.labels if axis else {"seed": ids}
    csv_path, summary_path = os.path.join(out, "metrics.csv"), os.path.join(out, "summary.json")
    num_chunks = cfg.num_iterations // cfg.eval_every
    steps_per_iter = cfg.num_envs * cfg.num_steps
    steps_per_chunk = steps_per_iter * cfg.eval_every
    writer = None
    if opts.tensorboard:
        try:
            from tensorboardX import SummaryWriter
        except ImportError:
            raise RunError("--tensorboard needs tensorboardX: pip install 'pgjax[tensorboard]'") from None

    with _Signals(say) as sig:
        t0 = time.perf_counter()
        compile_s_before = 0.0
        try:
            # Training and evaluation are two programs: the evaluation one serves every chunk and
            # the step-0 evaluation (compiled once; inside the chunk it would be compiled twice).
            init, train_chunk, evaluate_runner = make_stages(cfg)
            keys = axis.keys if axis else seed_keys(opts.seed, opts.seeds)[np.asarray(ids)]
            k = opts.seed_batch or len(ids)
            spans = [(i, min(i + k, len(ids))) for i in range(0, len(ids), k)]
            hp_axis = 0 if axis else None
            hps = [jax.tree.map(lambda x: x[a:b], axis.hparams) if axis else cfg.hparams for a, b in spans]
            shardings = [local_sharding(b - a) for a, b in spans]
            place = lambda tree, sh: jax.device_put(tree, sh)   # sh None: the default device
            hps = [place(h, sh) if axis else h for h, sh in zip(hps, shardings)]
            # Each program compiled once per group size; its traced form kept beside XLA's cache
            # (pgjax.runner.programs).
            where = programs.directory_for(jax.config.jax_compilation_cache_dir)
            aot = lambda fn, args, label, donate=(): programs.compile_cached(
                fn, args, label=label, recipe=cfg.recipe, directory=where, donate_argnums=donate)
            v_init = jax.vmap(init, in_axes=(0, hp_axis))
            v_chunk = jax.vmap(train_chunk, in_axes=(0, hp_axis))
            v_eval = jax.vmap(evaluate_runner)
            eval_keys = lambda g: jax.vmap(lambda kk: jax.random.fold_in(kk, 7))(g.key)  # = run_chunk's
            inits = {}
            for (a, b), sh, h in zip(spans, shardings, hps):
                if b - a not in inits:
                    inits[b - a] = aot(v_init, (place(keys[a:b], sh), h), "init")
            groups = [place(inits[b - a](place(keys[a:b], sh), h), sh) for (a, b), sh, h in zip(spans, shardings, hps)]
            diverged = np.zeros(len(ids), bool)
            start, evals, initial, csv_bytes, run_s_before = 0, [], None, 0, 0.0
            # Compiled before a checkpoint is restored: after orbax's restore, XLA's persistent cache
            # missed the chunk and the evaluation of a first resume (BUILD_NOTES "Known limits").
            compiled = {}   # group size -> (chunk, eval) executables: one pair per distinct size
            for g, h, (a, b) in zip(groups, hps, spans):
                if b - a not in compiled:
                    compiled[b - a] = (aot(v_chunk, (g, h), "train_chunk", donate=(0,)),
                                       aot(v_eval, (g, eval_keys(g)), "evaluate"))
            if opts.resume and io.latest_step(out) is not None:
                like = {"groups": jax.eval_shape(lambda: groups)}
                restored, meta = io.restore_state(out, like)
                groups = [place(g, sh) for g, sh in zip(restored["groups"], shardings)]
                start, evals = int(meta["chunks_done"]), [np.asarray(e, float) for e in meta["evals"]]
                diverged = np.asarray(meta.get("diverged", diverged), bool)
                initial, csv_bytes = np.asarray(meta["initial"], float), int(meta["csv_bytes"])
                run_s_before, compile_s_before = float(meta["run_s"]), float(meta["compile_s"])
                io.truncate(csv_path, csv_bytes)
                say(f"resuming {out} after chunk {start} of {num_chunks}")
            elif os.path.exists(csv_path):  # resume of a run killed before its first checkpoint
                os.remove(csv_path)
            jax.block_until_ready(groups)
            t_initial = time.perf_counter()
            if initial is None:
                ev_keys = jax.vmap(lambda kk: jax.random.fold_in(kk, 11))(keys)
                initial = np.concatenate([np.asarray(compiled[b - a][1](g, place(ev_keys[a:b], sh)))
                                          for g, (a, b), sh in zip(groups, spans, shardings)]).mean(-1)
            initial_eval_s = time.perf_counter() - t_initial
            if sig.pending is not None:  # the raise was swallowed (e.g. inside a gc callback)
                raise Interrupted(sig.pending)
        except Interrupted as e:
            say(f"interrupted ({e}) before training started: nothing to save")
            return None, EXIT_SIGINT if e.signum == signal.SIGINT else EXIT_SIGTERM
        compile_s = time.perf_counter() - t0 + compile_s_before
        if opts.tensorboard:
            writer = SummaryWriter(os.path.join(out, "tensorboard"))

        columns = None
        status, message, code, diverged_at = "running", None, EXIT_FINISHED, None
        bar = tqdm(total=num_chunks * steps_per_chunk * len(ids), initial=start * steps_per_chunk * len(ids),
                   unit="step", unit_scale=True, disable=opts.quiet, dynamic_ncols=True,
                   desc=f"{cfg.recipe['env']}/{cfg.recipe['method']} ×{len(ids)} seeds" if cfg.recipe else "run")
        t_run = time.perf_counter()

        def summary():
            run_s = run_s_before + time.perf_counter() - t_run
            per_seed = np.stack(evals, 1).mean(-1) if evals else np.zeros((len(ids), 0))   # [S, C]
            done = per_seed.shape[1]
            final = per_seed[:, -1] if done else np.full(len(ids), np.nan)
            curve = per_seed.mean(0) if done else np.array([np.nan])
            finite_curve = curve[np.isfinite(curve)]
            return {"status": status, "message": message, "seeds": ids, "chunks_done": done,
                    "num_chunks": num_chunks, "eval_return_per_seed": final.tolist(),
                    "eval_return_mean": float(final.mean()), "eval_return_std": float(final.std()),
                    "best_eval_return_mean": float(finite_curve.max()) if finite_curve.size else None,
                    "initial_eval_return_mean": float(np.mean(initial)),
                    "wall_s": compile_s + run_s, "compile_s": compile_s, "run_s": run_s,
                    "initial_eval_s": initial_eval_s,   # the step-0 evaluation, a part of compile_s
                    "env_steps": int(done * steps_per_chunk),
                    "env_steps_all_seeds": int(done * steps_per_chunk * len(ids)),
                    "env_steps_per_s": done * steps_per_chunk * len(ids) / max(run_s, 1e-9),
                    "diverged_at_iteration": diverged_at, "interrupted": status == "interrupted",
                    **({"diverged_runs": np.flatnonzero(diverged).tolist()} if axis else {})}

        sig.immediate, sig.pending = False, None
        try:
            for c in range(start, num_chunks):
                outs = [compiled[b - a][0](g, h) for g, h, (a, b) in zip(groups, hps, spans)]
                groups = [place(o[0], sh) for o, sh in zip(outs, shardings)]   # keep every leaf split
                outs = [{"iter": it, "eval_return": compiled[b - a][1](g, eval_keys(g))}
                        for g, (_, it), (a, b) in zip(groups, outs, spans)]
                m = jax.tree.map(lambda *xs: np.concatenate(xs), *[jax.device_get(o) for o in outs])
                params, opt_state = jax.tree.map(
                    lambda *xs: np.concatenate(xs), *jax.device_get([(g.params, g.opt_state) for g in groups]))
                if axis:   # a sweep: a diverged run scores NaN from here on, the others go on
                    diverged |= diverged_runs(params, opt_state, m["iter"])
                    m["eval_return"] = np.where(diverged[:, None], np.nan, m["eval_return"])
                evals.append(np.asarray(m["eval_return"], float))
                first = c * cfg.eval_every + 1
                if columns is None:
                    columns = list(labels) + ["iteration", "env_steps"] + sorted(m["iter"]) + ["eval_return"]
                    if start == 0:
                        csv_bytes = io.append_text(csv_path, ",".join(columns) + "\n")
                csv_bytes = io.append_text(csv_path, io.metrics_rows(
                    m["iter"], m["eval_return"], labels, first, steps_per_iter, columns))
                why = None if axis else divergence(params, opt_state, m["iter"], first, ids)
                if writer is not None:
                    step = (c + 1) * steps_per_chunk
                    for name, v in m["iter"].items():
                        writer.add_scalar(f"train/{name}", float(np.mean(np.asarray(v)[:, -1])), step)
                    writer.add_scalar("eval/return", float(np.mean(m["eval_return"])), step)
                    writer.flush()
                if why:
                    status, code = "diverged", EXIT_DIVERGED
                    message, diverged_at = f"diverged: {why[0]}", why[1]
                    break
                last = c + 1 == num_chunks
                if last or (opts.checkpoint_every and (c + 1) % opts.checkpoint_every == 0):
                    io.save_state(out, c + 1, {"groups": groups}, {
                        "chunks_done": c + 1, "csv_bytes": csv_bytes, "seed_ids": ids,
                        "diverged": diverged.tolist(),
                        "evals": [e.tolist() for e in evals], "initial": initial.tolist(),
                        "run_s": run_s_before + time.perf_counter() - t_run, "compile_s": compile_s})
                io.write_json(summary_path, summary())
                elapsed = time.perf_counter() - t_run
                bar.update(steps_per_chunk * len(ids))
                bar.set_postfix(eval=f"{float(np.mean(m['eval_return'])):.1f}",
                                sps=f"{(c + 1 - start) * steps_per_chunk * len(ids) / elapsed:,.0f}")
                if on_chunk is not None:
                    on_chunk(c + 1)
                if sig.pending is not None:
                    raise Interrupted(sig.pending)
            else:
                status = "finished"
        except Interrupted as e:
            status = "interrupted"
            message = f"interrupted by {e}"
            code = EXIT_SIGINT if e.signum == signal.SIGINT else EXIT_SIGTERM
        finally:
            bar.close()
            sig.immediate = False
        sig.pending = None
        s = summary()
        io.write_json(summary_path, s)
        if writer is not None:
            writer.close()
        if evals:
            io.plot_learning_curve(os.path.join(out, "learning_curve.png"), np.stack(evals, 1),
                                   steps_per_chunk, _title(cfg, len(ids)), initial=initial,
                                   diverged_at=len(evals) - 1 if status == "diverged" else None)
        if status == "diverged":
            kept = io.latest_step(out)
            say(f"pgjax: {message}; " + (f"the last finite checkpoint (chunk {kept}) is kept in {out}/{io.CHECKPOINTS}"
                                         if kept else "no finite checkpoint was written before it"))
        elif status == "interrupted":
            say(f"pgjax: {message}; continue with: pgjax train --resume {out}")
        return s, code


def load_run(run_dir: str, step: Optional[int] = None):
    """``(cfg, opts, state, meta)`` of a saved run: its config rebuilt from ``config.json`` and the
    run state of checkpoint ``step`` (default: the newest), ``state = {"groups": [Runner, ...]}``."""
    import jax

    from pgjax.registry import presets
    from pgjax.agents.train import make_parts, seed_keys
    rec = io.read_json(os.path.join(run_dir, "config.json"))
    cfg = presets.config_from_recipe(rec)
    opts = RunOptions(out=run_dir, **{k: rec["run"][k] for k in ("seed", "seeds", "seed_index", "seed_batch")
                                      if k in rec["run"]})
    ids = seed_ids(opts)
    init, _ = make_parts(cfg)
    keys = seed_keys(opts.seed, opts.seeds)[np.asarray(ids)]
    k = opts.seed_batch or len(ids)
    like = {"groups": [jax.eval_shape(jax.vmap(init, in_axes=(0, None)), keys[i:i + k], cfg.hparams)
                       for i in range(0, len(ids), k)]}
    state, meta = io.restore_state(run_dir, like, step)
    return cfg, opts, state, meta


def evaluate_run(run_dir: str, episodes: int = 16, seed: int = 0, html: Optional[str] = None) -> dict:
    """Evaluate a saved run's policy (newest checkpoint: params and observation statistics) on
    ``episodes`` fresh episodes per seed with the deterministic policy; writes and returns
    ``eval.json``. ``html``: also render one episode of the first seed (Brax envs) with
    ``brax.io.html`` to that path."""
    import jax

    from pgjax.core.normalize import normalized_policy
    from pgjax.agents.rollout import evaluate
    cfg, opts, state, meta = load_run(run_dir)
    cat = lambda trees: jax.tree.map(lambda *xs: np.concatenate(xs), *trees)
    params = cat([g.params for g in state["groups"]])
    stats = cat([g.obs_stats for g in state["groups"]])   # None when the run does not normalise
    ids = meta["seed_ids"]
    keys = jax.random.split(jax.random.PRNGKey(seed), len(ids))
    returns = np.asarray(jax.jit(jax.vmap(lambda p, st, k: evaluate(
        cfg.env, normalized_policy(cfg.policy, st), p["policy"], k, episodes, cfg.eval_steps,
        cfg.action_to_env)))(params, stats, keys))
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
    import jax
    from brax.io import html as brax_html

    from pgjax.core.normalize import normalized_policy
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


__all__ = ["RunAxis", "RunOptions", "RunError", "run", "diverged_runs", "finite_runs", "local_sharding",
           "load_run", "evaluate_run", "render_html", "prepare_out_dir",
           "check_options", "seed_ids", "divergence", "EXIT_FINISHED", "EXIT_DIVERGED", "EXIT_SIGINT",
           "EXIT_SIGTERM"]
