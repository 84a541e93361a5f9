"""The training loop and exact resume.

What a run folder holds, and how its files are read and written, is
:mod:`paper_repro.runfolder`'s; this module trains into one (or a seed group into several).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import time
from collections.abc import Iterable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from paper_repro import runfolder
from paper_repro.algos import ALGORITHMS
from paper_repro.algos.base import Algorithm
from paper_repro.algos.configs import BaseConfig
from paper_repro.config import (
    RESUMABLE_DIFFERENCES,
    config_differences,
    config_to_dict,
    make_config,
)
from paper_repro.envs import EnvBatch
from paper_repro.fastenv import make_env_batch
from paper_repro.io import (
    exclusive_lock,
    fault_point,
    read_json,
    remove_stale_tmp,
    write_json_atomic,
)
from paper_repro.risk import return_summary
from paper_repro.rollout import collect_rollouts


class TrainingDiverged(RuntimeError):
    """A loss, multiplier or parameter became NaN/inf; the last good checkpoint (if one was
    written) is kept."""


@dataclass
class RunResult:
    """What :func:`train` returns: the run folder, its resolved config and its progress rows
    (one dict per epoch, the columns of ``progress.csv``), and how the call ended."""

    out: Path
    config: BaseConfig
    progress: list[dict[str, float]]
    already_complete: bool = False
    failed: str | None = None  # why a run of a seed group stopped (NaN/inf), if it did
    # It had trained every epoch but was killed before writing its final files; this call wrote
    # them from its last checkpoint (no training).
    finished_from_checkpoint: bool = False

    @property
    def complete(self) -> bool:
        """The run folder is finished (``done.json`` written)."""
        return runfolder.is_finished(self.out)


# -- state (de)serialisation ------------------------------------------------------------------


def build_algorithm(cfg: BaseConfig, spec) -> Algorithm:
    torch.manual_seed(cfg.seed)  # network initialisation
    return ALGORITHMS[cfg.algo](cfg, spec)


# -- progress ---------------------------------------------------------------------------------


def _epoch_row(epoch: int, total_steps: int, rollout, stats: dict, alpha: float) -> dict[str, Any]:
    rets, lens = rollout.complete_returns(), rollout.complete_lengths()
    return {
        "epoch": epoch,
        "total_steps": total_steps,
        **return_summary(rets, lens, alpha),
        "n_episodes": len(rets),
        **{k: stats.get(k) for k in runfolder.ALGO_STAT_COLUMNS},
    }


def _kept_state(out: Path) -> str:
    """What a stopped run leaves to resume from (said in every divergence message)."""
    if (out / runfolder.CHECKPOINT).exists():
        return "The last good checkpoint is kept in the run folder"
    return "No checkpoint was written yet, so the run folder holds nothing to resume from"


def _check_finite(stats: dict, algo: Algorithm, epoch: int, out: Path) -> None:
    """A loss, the KL, a Lagrangian variable (eta, nu, lambda) or a network parameter that is NaN or
    inf stops the run: continuing would only spread it (and a checkpoint would keep it)."""
    bad = [
        k
        for k in ("loss_pi", "loss_v", "kl", "eta", "nu", "lam")
        if k in stats and stats[k] is not None and not math.isfinite(stats[k])
    ]
    params_ok = all(
        torch.isfinite(p).all() for m in (algo.actor, algo.critic) for p in m.parameters()
    )
    if bad or not params_ok:
        what = ", ".join(bad) if bad else "network parameters"
        raise TrainingDiverged(
            f"epoch {epoch}: {what} became NaN/inf; training stopped. {_kept_state(out)}; "
            "lower the learning rates or check the environment's rewards."
        )


# -- the run ----------------------------------------------------------------------------------
def _prepare_out(out: Path, cfg: BaseConfig, resume: bool) -> str:
    """Return 'fresh', 'resume' or 'complete'; raise if ``out`` holds an incompatible run."""
    cfg_path = out / runfolder.CONFIG
    if not cfg_path.exists():
        if out.exists() and any(out.iterdir()) and not (out / runfolder.CHECKPOINT).exists():
            stray = sorted(p.name for p in out.iterdir())[:5]
            if any(n in stray for n in (runfolder.PROGRESS, runfolder.POLICY_FINAL)):
                raise ValueError(
                    f"--out {out} holds run files but no config.json; refusing to overwrite"
                )
        return "fresh"
    try:
        old = read_json(cfg_path)
    except (OSError, json.JSONDecodeError) as err:
        raise ValueError(f"--out {out} has an unreadable config.json ({err})") from err
    new = config_to_dict(cfg)
    diff = config_differences(old, cfg, ignore=RESUMABLE_DIFFERENCES)
    if diff == ["total_steps"] and resume and runfolder.is_finished(out):
        return _extendable(out, old, cfg)
    if diff:
        details = "; ".join(f"{k}: {old.get(k)!r} there, {new.get(k)!r} now" for k in diff[:6])
        raise ValueError(
            f"--out {out} holds another run with an incompatible config ({details}). "
            "Use a new --out, or the same settings to resume."
        )
    if runfolder.is_finished(out):
        return "complete"
    if (out / runfolder.CHECKPOINT).exists():
        if not resume:
            raise ValueError(f"--out {out} holds an unfinished run; pass --resume to continue it")
        return "resume"
    return "fresh"


def _extendable(out: Path, old: dict[str, Any], cfg: BaseConfig) -> str:
    """'extend' if the finished run in ``out`` can go on to ``cfg.total_steps`` (more steps than
    it trained, from the checkpoint of its last epoch); ValueError saying why not otherwise."""
    before = int(old["total_steps"])
    if cfg.total_steps <= before:
        raise ValueError(
            f"--out {out} holds a finished run of {before} steps; --total-steps {cfg.total_steps} "
            "would not extend it (give more steps, or a new --out)"
        )
    if not (out / runfolder.CHECKPOINT).exists():
        raise ValueError(
            f"--out {out} holds a finished run without its checkpoint (shipped runs keep none), "
            "so it cannot go on; retrain it with the larger --total-steps in a new --out"
        )
    return "extend"


def _extend(out: Path, cfg: BaseConfig) -> None:
    """Turn a finished run into an unfinished one of ``cfg.total_steps``: the new config, the
    extension recorded in ``meta.json``, and the final files removed (written again at the new
    end); training then resumes from the checkpoint of the old last epoch."""
    old = read_json(out / runfolder.CONFIG)
    meta_path = out / runfolder.META
    meta = read_json(meta_path) if meta_path.is_file() else {}
    meta.setdefault("extended", []).append(
        {"from_total_steps": int(old["total_steps"]), "to_total_steps": int(cfg.total_steps),
         "git": runfolder.git_commit()}
    )  # fmt: skip
    write_json_atomic(meta_path, meta)
    write_json_atomic(out / runfolder.CONFIG, config_to_dict(cfg))
    (out / runfolder.DONE).unlink()  # first: the folder is unfinished from here on
    (out / runfolder.POLICY_FINAL).unlink(missing_ok=True)


@dataclass
class _Run:
    """One run of a group being trained: its config, folder, algorithm and bookkeeping."""

    cfg: BaseConfig
    out: Path
    algorithm: Algorithm
    generator: np.random.Generator  # the action noise of its rollouts
    rows: list[dict[str, Any]]
    epoch: int  # epochs done
    best_ret: float
    elapsed_before: float
    env_rng: list[dict] | None  # its copies' random states from a checkpoint (None: fresh)
    failed: str | None = None
    tensorboard: Any = None  # a tblog.TensorBoardLog when logging to TensorBoard

    @property
    def alpha(self) -> float:
        return getattr(self.cfg, "alpha", 0.9)


def train(
    algo: str,
    env_id: str = "Hopper-v5",
    seed: int = 0,
    total_steps: int | None = None,
    out: str | Path = "runs/run",
    resume: bool = False,
    overrides: dict[str, Any] | None = None,
    progress_bar: bool = True,
    stop_after_epochs: int | None = None,
    tensorboard: bool = False,
) -> RunResult:
    """Train ``algo`` on ``env_id`` and write a run folder at ``out``.

    Args:
        algo: a registered algorithm (:data:`paper_repro.algos.REGISTRY`).
        env_id: a registered Gymnasium id, or ``"module:EnvName-vN"`` whose module registers
            it (an environment object is refused: the run folder must name how to remake it).
        total_steps: environment steps (default: the config's 3M).
        overrides: config fields to set (``--set key=value``), validated.
        resume: continue an unfinished run in ``out`` from its last checkpoint.
        stop_after_epochs: stop (as if killed) after this many epochs of this call; for tests.
        tensorboard: also log each epoch's progress row to ``out/tensorboard``
            (:mod:`paper_repro.tblog`; needs the tensorboard package). No number changes.

    Raises:
        TrainingDiverged: a loss, parameter, reward or observation became NaN/inf (the last
        good checkpoint is kept).
    """
    (result,) = train_seeds(
        algo,
        env_id,
        [seed],
        total_steps,
        [out],
        resume=resume,
        overrides=overrides,
        progress_bar=progress_bar,
        stop_after_epochs=stop_after_epochs,
        tensorboard=tensorboard,
    )
    if result.failed is not None:
        raise TrainingDiverged(result.failed)
    return result


def train_seeds(
    algo: str,
    env_id: str,
    seeds: list[int],
    total_steps: int | None = None,
    outs: list[str | Path] | None = None,
    resume: bool = False,
    overrides: dict[str, Any] | None = None,
    progress_bar: bool = True,
    stop_after_epochs: int | None = None,
    batched_critic: bool = False,
    tensorboard: bool = False,
) -> list[RunResult]:
    """Train one run per seed of ``seeds`` in this process (a *seed group*); each writes its
    own run folder (``outs[k]``), exactly the folder :func:`train` writes.

    One env batch holds every run's copies and steps them together (one ``mujoco.rollout``
    call for all of them); each run keeps its own networks, optimisers, multipliers and random
    streams, seeded as :func:`train` seeds them. With ``batched_critic=False`` every number is
    the one :func:`train` gives that seed alone, bit for bit (tested). With
    ``batched_critic=True`` the critic fits of all runs are one batched computation
    (:mod:`paper_repro.batched`): cheaper, but its reductions round differently, so the runs
    are the same only to float rounding; ``meta.json`` records which trainer made a run.

    A run whose numbers become NaN/inf stops (its last checkpoint is kept; its result has
    ``failed`` set) and the others go on. Resuming a killed group continues every run from its
    own checkpoint; runs that were checkpointed at different epochs are brought level first.
    """
    if not isinstance(env_id, str):
        raise TypeError(
            f"env_id must be a registered environment id (a string such as 'Hopper-v5' or "
            f"'my_module:MyEnv-v0'), not a {type(env_id).__name__} object: register the "
            "environment with gymnasium.register(id=..., entry_point=...) in a module and pass "
            "'module:id' (docs/own-task.md)"
        )
    if not seeds:
        raise ValueError("no seeds given")
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds has duplicates: {seeds}")
    outs = [Path(o) for o in (outs or [f"runs/run-seed{s}" for s in seeds])]
    if len(outs) != len(seeds):
        raise ValueError(f"{len(outs)} output folders for {len(seeds)} seeds")
    # Every config is valid before anything is written (a typo creates no folder).
    _warn_partial_epoch(algo, env_id, seeds[0], total_steps, overrides)
    if tensorboard:
        from paper_repro.tblog import check_available

        check_available()
    with contextlib.ExitStack() as locks:
        for out in outs:  # one training per run folder at a time
            locks.enter_context(exclusive_lock(out / runfolder.TRAIN_LOCK, "another training"))
            remove_stale_tmp(out)  # killed writes of an earlier training of this folder
        results = _train_seeds_locked(
            algo,
            env_id,
            seeds,
            total_steps,
            outs,
            resume,
            overrides,
            progress_bar,
            stop_after_epochs,
            batched_critic,
            tensorboard,
        )
        for out in outs:  # a finished folder keeps no lock file (an unfinished one may resume)
            if runfolder.is_finished(out):
                (out / runfolder.TRAIN_LOCK).unlink(missing_ok=True)
        return results


def _train_seeds_locked(
    algo: str,
    env_id: str,
    seeds: list[int],
    total_steps: int | None,
    outs: list[Path],
    resume: bool,
    overrides: dict[str, Any] | None,
    progress_bar: bool,
    stop_after_epochs: int | None,
    batched_critic: bool,
    tensorboard: bool = False,
) -> list[RunResult]:
    runfolder.reconcile_checkpoints(outs)
    results: dict[int, RunResult] = {}
    runs: list[_Run] = []
    trainer = {
        "kind": "single" if len(seeds) == 1 and not batched_critic else "seed-group",
        "seeds_in_process": len(seeds),
        "batched_critic": bool(batched_critic),
    }
    for k, (seed, out) in enumerate(zip(seeds, outs, strict=True)):
        values = dict(overrides or {})
        values.update(env_id=env_id, seed=seed)
        if total_steps is not None:
            values["total_steps"] = total_steps
        cfg = make_config(algo, values)
        mode = _prepare_out(out, cfg, resume)
        if mode == "extend":
            _extend(out, cfg)
            mode = "resume"
        if mode == "complete":
            results[k] = RunResult(
                out, cfg, runfolder.read_progress(out / runfolder.PROGRESS), already_complete=True
            )
            continue
        runs.append(_start_run(cfg, out, mode, trainer))
    # A run killed after its last checkpoint but before its final files: finish it from there.
    finished_now = {r.out for r in runs if r.epoch >= r.cfg.epochs}
    for r in runs:
        if r.out in finished_now:
            _write_final(r)
    if any(r.epoch < r.cfg.epochs for r in runs):
        torch.set_num_threads(runs[0].cfg.torch_threads)
        if tensorboard:
            from paper_repro.tblog import TensorBoardLog

            for r in runs:
                # The first row this call logs; a resumed run's later events are dropped.
                r.tensorboard = TensorBoardLog(
                    r.out, first_step=(r.epoch + 1) * r.cfg.steps_per_epoch
                )
        try:
            _train_level(runs, progress_bar, stop_after_epochs, batched_critic)
        finally:
            for r in runs:
                if r.tensorboard is not None:
                    r.tensorboard.close()
    for k, out in enumerate(outs):
        if k not in results:
            run = next(r for r in runs if r.out == out)
            results[k] = RunResult(
                out,
                run.cfg,
                run.rows,
                failed=run.failed,
                finished_from_checkpoint=out in finished_now,
            )
    return [results[k] for k in range(len(seeds))]


class PartialEpochWarning(UserWarning):
    """total_steps is not a whole number of epochs; the run trains the next whole epoch."""


def _warn_partial_epoch(algo, env_id, seed, total_steps, overrides) -> None:
    values = {**(overrides or {}), "env_id": env_id, "seed": seed}
    if total_steps is not None:
        values["total_steps"] = total_steps
    cfg = make_config(algo, values)
    if cfg.total_steps % cfg.steps_per_epoch:
        import warnings

        warnings.warn(
            f"total_steps ({cfg.total_steps}) is not a multiple of steps_per_epoch "
            f"({cfg.steps_per_epoch}): a run trains whole epochs, so this one trains "
            f"{cfg.epochs} epoch(s) = {cfg.epochs * cfg.steps_per_epoch} steps",
            PartialEpochWarning,
            stacklevel=3,
        )


def _start_run(cfg: BaseConfig, out: Path, mode: str, trainer: dict[str, Any]) -> _Run:
    """Build a run's algorithm (network initialisation seeded as always) and state: fresh, or
    from its checkpoint."""
    from paper_repro.envs import env_spec, make_env

    probe = make_env(cfg.env_id, max_episode_steps=cfg.max_ep_len)
    try:
        spec = env_spec(probe)
    finally:
        probe.close()
    algorithm = build_algorithm(cfg, spec)
    generator = np.random.Generator(np.random.PCG64(cfg.seed))
    out.mkdir(parents=True, exist_ok=True)
    if mode == "resume":
        epoch, best_ret, elapsed, env_rng = runfolder.load_checkpoint(out, algorithm, generator)
        rows = runfolder.resume_rows(out, epoch)
        return _Run(cfg, out, algorithm, generator, rows, epoch, best_ret, elapsed, env_rng)
    write_json_atomic(out / runfolder.CONFIG, config_to_dict(cfg))
    runfolder.write_meta(out, trainer)
    return _Run(cfg, out, algorithm, generator, [], 0, -math.inf, 0.0, None)


def _train_level(
    runs: list[_Run], progress_bar: bool, stop_after_epochs: int | None, batched_critic: bool
) -> None:
    """Train ``runs`` to their end; runs checkpointed at different epochs (a group killed
    between two of its checkpoint writes) first bring the laggards level, alone."""
    while True:
        live = [r for r in runs if r.failed is None and r.epoch < r.cfg.epochs]
        epochs = sorted({r.epoch for r in live})
        if not epochs:
            return
        group = [r for r in live if r.epoch == epochs[0]]
        until = epochs[1] if len(epochs) > 1 else None
        stopped = _GroupTraining(
            group, until, progress_bar, stop_after_epochs, batched_critic
        ).run()
        if stopped:
            return


def _fresh_rng_state(copy_seed: int) -> dict:
    """A copy's random state right after seeding it, as its first reset would seed it."""
    from gymnasium.utils import seeding

    return seeding.np_random(copy_seed)[0].bit_generator.state


def _group_envs(runs: list[_Run]) -> EnvBatch:
    """One batch holding every run's copies (run k's are k*E .. (k+1)*E - 1), each copy with
    its run's random state: from the checkpoint, or as the run's first reset would seed it."""
    cfg = runs[0].cfg
    per = cfg.num_envs
    copy_seeds = [r.cfg.seed * 1000 + i for r in runs for i in range(per)]
    envs = make_env_batch(
        cfg.env_id,
        per * len(runs),
        cfg.seed,
        cfg.max_ep_len,
        cfg.env_backend,
        cfg.physics_threads,
        copy_seeds=copy_seeds,
    )
    envs.reset_all()  # the first reset seeds every copy; their states are then set here
    states = []
    for r in runs:
        states += r.env_rng or [_fresh_rng_state(r.cfg.seed * 1000 + i) for i in range(per)]
    envs.set_rng_states(states)
    return envs


@dataclass
class _EpochResult:
    """What one run of a group made in one epoch, for its record and checkpoint."""

    rollout: Any
    stats: dict[str, Any]
    before: dict[str, torch.Tensor]  # the policy that collected the epoch (before its update)
    snapshot: tuple[dict, list[dict]]  # its random states (actions, env copies) at the epoch end


class _GroupTraining:
    """Epochs of a seed group (every run at the same epoch) in one env batch, until ``until``
    or their end: a short loop (:meth:`run`), with the progress bar, the divergence guards,
    the records and checkpoints, and the dropping of failed runs around it.

    Within an epoch, each critic fit runs beside the policy steps and the next rollout when
    ``pipeline_value_fit`` is set: those read only the actors, so the numbers are the ones of
    running them in sequence.
    """

    def __init__(
        self,
        runs: list[_Run],
        until: int | None,
        progress_bar: bool,
        stop_after_epochs: int | None,
        batched_critic: bool,
    ) -> None:
        self.cfg = cfg = runs[0].cfg
        self.start = runs[0].epoch
        self.end = cfg.epochs if until is None else min(until, cfg.epochs)
        self.stop_after_epochs = stop_after_epochs
        self.batched_critic = batched_critic
        self.active = list(runs)
        self.envs: EnvBatch | None = _group_envs(runs)
        self.bar = _progress_bar(runs, self.start) if progress_bar else None
        self.fit_pool = ThreadPoolExecutor(max_workers=1) if cfg.pipeline_value_fit else None
        self.pending: list | None = None  # the next epoch's rollouts, if already collected
        self.t0 = time.perf_counter()

    def run(self) -> bool:
        """Train; True if it stopped early as ``stop_after_epochs`` asks (as if killed)."""
        try:
            for epoch in range(self.start, self.end):
                self._epoch(epoch)
                if not self.active:
                    return False
                if self._stop_here(epoch):
                    return True
            # Level with the others (or done): each run carries its copies' states on.
            self._keep_env_states(range(len(self.active)))
            return False
        finally:
            if self.bar is not None:
                self.bar.close()
            if self.fit_pool is not None:
                self.fit_pool.shutdown(wait=True)
            if self.envs is not None:
                self.envs.close()

    def _epoch(self, epoch: int) -> None:
        started = time.perf_counter()
        rolls = self.pending if self.pending is not None else self._rollouts()
        self.pending = None
        self._guard_environment(epoch, rolls)
        ok = [k for k, r in enumerate(self.active) if r.failed is None]
        results = self._update(epoch, ok, rolls)
        now = time.perf_counter()
        due = [
            r
            for k, res in results.items()
            if self._record(r := self.active[k], epoch, res, now, started)
        ]
        _commit_checkpoints(due)
        self._show(now - started)
        self._drop_failed()

    def _rollouts(self) -> list:
        return collect_rollouts(
            [r.algorithm.actor for r in self.active],
            self.envs,
            self.cfg.steps_per_env,
            [r.generator for r in self.active],
        )

    def _fit(self, runs: list[_Run], batches: list) -> list[dict[str, float]]:
        if self.batched_critic:
            from paper_repro.batched import fit_values

            return fit_values([r.algorithm for r in runs], batches)
        return [r.algorithm.fit_value(b) for r, b in zip(runs, batches, strict=True)]

    def _guard_environment(self, epoch: int, rolls: list) -> None:
        for r, ro in zip(self.active, rolls, strict=True):
            if not (np.isfinite(ro.rew).all() and np.isfinite(ro.obs).all()):
                r.failed = (
                    f"epoch {epoch}: the environment returned NaN/inf rewards or observations; "
                    f"training stopped. {_kept_state(r.out)}."
                )

    def _update(self, epoch: int, ok: list[int], rolls: list) -> dict[int, _EpochResult]:
        """The epoch's updates of the runs ``ok`` (indices into the active runs); the next
        epoch's rollouts are collected meanwhile when the critic fits run beside."""
        active = self.active
        befores = {k: runfolder.policy_tensors(active[k].algorithm) for k in ok}
        batches = {k: active[k].algorithm.prepare(rolls[k]) for k in ok}
        fitting = ([active[k] for k in ok], [batches[k] for k in ok])
        pending_fit = self.fit_pool.submit(self._fit, *fitting) if self.fit_pool and ok else None
        stats = {k: active[k].algorithm.update_policy(rolls[k], batches[k]) for k in ok}
        # The random states at the end of this epoch, before the next rollout may start.
        env_states = self.envs.rng_states()
        per = self.cfg.num_envs
        snapshots = {
            k: (active[k].generator.bit_generator.state, env_states[k * per : (k + 1) * per])
            for k in ok
        }
        if pending_fit is not None:
            if epoch + 1 < self.end:
                self.pending = self._rollouts()
            fits = dict(zip(ok, pending_fit.result(), strict=True))
        else:
            fits = dict(zip(ok, self._fit(*fitting), strict=True)) if ok else {}
        return {
            k: _EpochResult(rolls[k], {**stats[k], **fits[k]}, befores[k], snapshots[k]) for k in ok
        }

    def _record(self, r: _Run, epoch: int, res: _EpochResult, now: float, started: float) -> bool:
        """Stop a run whose numbers diverged, or record its epoch; whether it wrote a
        checkpoint (phase one)."""
        try:
            _check_finite(res.stats, r.algorithm, epoch, r.out)
        except TrainingDiverged as err:
            r.failed = str(err)
            return False
        return _finish_epoch(r, epoch, res, now - self.t0, now - started)

    def _show(self, seconds: float) -> None:
        if self.bar is None:
            return
        steps = self.cfg.steps_per_epoch * len(self.active)
        self.bar.update(steps)
        rets = [r.rows[-1]["ret_mean"] for r in self.active if r.failed is None and r.rows]
        rets = [x for x in rets if x is not None]
        self.bar.set_postfix(
            ret=f"{np.mean(rets):.1f}" if rets else "-", sps=f"{steps / seconds:.0f}"
        )

    def _keep_env_states(self, indices: Iterable[int]) -> None:
        states, per = self.envs.rng_states(), self.cfg.num_envs
        for k in indices:
            self.active[k].env_rng = states[k * per : (k + 1) * per]

    def _drop_failed(self) -> None:
        """Failed runs leave the batch with their copies; the others keep their states."""
        survivors = [k for k, r in enumerate(self.active) if r.failed is None]
        if len(survivors) == len(self.active):
            return
        self._keep_env_states(survivors)
        if self.pending is not None:
            self.pending = [self.pending[k] for k in survivors]
        self.active = [self.active[k] for k in survivors]
        self.envs.close()
        self.envs = _group_envs(self.active) if self.active else None

    def _stop_here(self, epoch: int) -> bool:
        last = epoch == self.cfg.epochs - 1
        n = self.stop_after_epochs
        return n is not None and epoch + 1 - self.start >= n and not last


def _progress_bar(runs: list[_Run], start_epoch: int) -> Any:
    from tqdm.auto import tqdm

    cfg = runs[0].cfg
    return tqdm(
        total=cfg.epochs * cfg.steps_per_epoch * len(runs),
        initial=start_epoch * cfg.steps_per_epoch * len(runs),
        unit="step",
        unit_scale=True,
        desc=f"{cfg.algo} {cfg.env_id} s{','.join(str(r.cfg.seed) for r in runs)}",
    )


def _finish_epoch(r: _Run, epoch: int, res: _EpochResult, clock: float, seconds: float) -> bool:
    """A run's epoch row, best policy, progress file and (phase one of) its checkpoint, and at
    the end its final policy and done.json. ``clock``: seconds since this call started training,
    ``seconds``: the epoch's. Returns whether it wrote a checkpoint."""
    cfg = r.cfg
    last = epoch == cfg.epochs - 1
    row = _epoch_row(epoch, (epoch + 1) * cfg.steps_per_epoch, res.rollout, res.stats, r.alpha)
    row.update(time=r.elapsed_before + clock, epoch_time=seconds, sps=cfg.steps_per_epoch / seconds)
    r.rows.append(row)
    r.epoch = epoch + 1
    if row["ret_mean"] is not None and row["ret_mean"] > r.best_ret:
        r.best_ret = row["ret_mean"]
        info = {"epoch": epoch, "ret_mean": r.best_ret}
        runfolder.save_policy(r.out / runfolder.POLICY_BEST, res.before, cfg, info)
    runfolder.write_progress(r.out / runfolder.PROGRESS, r.rows)
    if r.tensorboard is not None:
        r.tensorboard.log(row)
    checkpoint = (epoch + 1) % cfg.checkpoint_every == 0 or last
    if checkpoint:  # phase one; _commit_checkpoints renames it once every run has written its own
        runfolder.save_checkpoint(
            r.out, r.algorithm, res.snapshot, epoch + 1, r.best_ret, row["time"],
            runfolder.NEXT_CHECKPOINT,
        )  # fmt: skip
    if last:
        _write_final(r)
    return checkpoint


def _write_final(r: _Run) -> None:
    """What makes a run folder finished: its final policy, then ``done.json`` (written last).

    Called after the last epoch, or on resume for a run killed after its last checkpoint but
    before these files (its checkpoint then holds exactly the final weights and best return).
    """
    cfg = r.cfg
    runfolder.save_policy(
        r.out / runfolder.POLICY_FINAL,
        runfolder.policy_tensors(r.algorithm),
        cfg,
        {"epoch": cfg.epochs},
    )
    runfolder.write_done(r.out, cfg.epochs, cfg.epochs * cfg.steps_per_epoch, r.best_ret)


def _commit_checkpoints(runs: list[_Run]) -> None:
    """Phase two: every run of the group has written its next checkpoint; rename them on."""
    for r in runs:
        os.replace(r.out / runfolder.NEXT_CHECKPOINT, r.out / runfolder.CHECKPOINT)
        fault_point(f"renamed {runfolder.CHECKPOINT}")
