"""The training loop, run folders, checkpoints and exact resume.

A run folder holds:

* ``config.json``            -- the full resolved config;
* ``meta.json``              -- package versions, git commit, Python, platform, CPU;
* ``progress.csv``           -- one row per epoch (see ``PROGRESS_COLUMNS``);
* ``policy_final.safetensors`` and ``policy_best.safetensors`` -- actor and critic weights
  ("best": the policy whose training batch had the highest mean return of complete episodes,
  SpinningUp's metric, i.e. the policy *before* that epoch's update);
* ``checkpoint.safetensors`` -- everything needed to continue exactly (weights, optimiser
  moments, random states, eta/lambda/beta), written atomically every ``checkpoint_every`` epochs;
* ``done.json``              -- written last; a run with it is not trained again.

No pickles anywhere: tensors are safetensors, everything else JSON.
"""

from __future__ import annotations

import contextlib
import copy
import csv
import io
import json
import math
import os
import platform
import subprocess
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import load_file

from paper_repro.algos import ALGORITHMS, Algorithm
from paper_repro.config import (
    BaseConfig,
    config_differences,
    config_from_dict,
    config_to_dict,
    make_config,
)
from paper_repro.envs import EnvBatch
from paper_repro.fastenv import make_env_batch
from paper_repro.io import (
    CorruptFile,
    atomic_write,
    exclusive_lock,
    fault_point,
    read_json,
    remove_stale_tmp,
    write_json_atomic,
    write_safetensors_atomic,
)
from paper_repro.risk import RETURN_SUMMARY_KEYS, return_summary
from paper_repro.rollout import collect_rollouts

# What the algorithms report per epoch (None where an algorithm has no such quantity).
ALGO_STAT_COLUMNS = (
    "eta",
    "lam",
    "beta",
    "kl",
    "entropy",
    "loss_pi",
    "loss_pg",
    "loss_v",
    "pi_iters",
    # The share of the epoch's steps the authors' constraint acts on (cppo-code: the advantage
    # lowered; pg-cmdp-code: the baseline shifted, est_t < nu): whether it acts at all. Files
    # written before it lack the column (read_progress accepts them).
    "penalised_frac",
)
TIMING_COLUMNS = ("time", "epoch_time", "sps")
PROGRESS_COLUMNS = [
    "epoch",
    "total_steps",
    *RETURN_SUMMARY_KEYS,
    "n_episodes",
    *ALGO_STAT_COLUMNS,
    *TIMING_COLUMNS,
]
CHECKPOINT = "checkpoint.safetensors"
# A seed group writes its runs' checkpoints in two phases: every run's new checkpoint under this
# name first, then each is renamed onto CHECKPOINT. A kill in between leaves the group either
# wholly before or wholly after that epoch on resume (_reconcile_checkpoints).
NEXT_CHECKPOINT = "checkpoint.next.safetensors"
TRAIN_LOCK = ".train.lock"  # held while a process trains the folder (untracked)
# Config fields that may differ between a run and its resume (bookkeeping only).
RESUMABLE_DIFFERENCES = {"checkpoint_every"}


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
        return (self.out / "done.json").is_file()


def package_versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": platform.python_version()}
    for pkg in ("paper-repro-cppo", "torch", "numpy", "gymnasium", "mujoco", "safetensors"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            out[pkg] = "not installed"
    return out


# The CPU features that change how float kernels round (and so a run's numbers from its first
# epoch on): runs trained on CPUs that differ in them agree in distribution, not bit for bit.
NUMERIC_CPU_FLAGS = ("avx512f", "avx2", "fma")


def cpu_info() -> dict[str, Any]:
    """The CPU a run is trained on: its model name and :data:`NUMERIC_CPU_FLAGS` (Linux's
    /proc/cpuinfo; "unknown" elsewhere)."""
    model, flags = "", set()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = (x.strip() for x in line.partition(":"))
            if key == "model name" and not model:
                model = value
            elif key == "flags":
                flags = set(value.split())
                break
    except OSError:
        pass
    model = model or platform.processor() or "unknown"
    return {"model": model, **{f: f in flags for f in NUMERIC_CPU_FLAGS}}


def git_commit() -> dict[str, Any]:
    root = Path(__file__).resolve().parent.parent
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=10
        )
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=root,
            capture_output=True,
            text=True,
            timeout=10,
        )
        if commit.returncode == 0:
            return {"commit": commit.stdout.strip(), "dirty": bool(dirty.stdout.strip())}
    except (OSError, subprocess.SubprocessError):
        pass
    return {"commit": "unknown", "dirty": None}


# -- state (de)serialisation ------------------------------------------------------------------
def _optimizer_tensors(
    name: str, opt: torch.optim.Optimizer
) -> tuple[dict[str, torch.Tensor], dict]:
    sd = opt.state_dict()
    tensors, scalars = {}, {"param_groups": sd["param_groups"], "state": {}}
    for idx, st in sd["state"].items():
        scalars["state"][str(idx)] = {}
        for k, v in st.items():
            if torch.is_tensor(v):
                tensors[f"opt.{name}.{idx}.{k}"] = v.detach().clone().contiguous()
            else:
                scalars["state"][str(idx)][k] = v
    return tensors, scalars


def _load_optimizer(name: str, opt: torch.optim.Optimizer, tensors: dict, scalars: dict) -> None:
    state = {}
    for idx, st in scalars["state"].items():
        entry = dict(st)
        prefix = f"opt.{name}.{idx}."
        for key, t in tensors.items():
            if key.startswith(prefix):
                entry[key[len(prefix) :]] = t
        state[int(idx)] = entry
    opt.load_state_dict({"state": state, "param_groups": scalars["param_groups"]})


def policy_tensors(algo: Algorithm) -> dict[str, torch.Tensor]:
    out = {f"pi.{k}": v.detach().clone().contiguous() for k, v in algo.actor.state_dict().items()}
    out.update(
        {f"v.{k}": v.detach().clone().contiguous() for k, v in algo.critic.state_dict().items()}
    )
    return out


def save_policy(path: Path, tensors: dict[str, torch.Tensor], cfg: BaseConfig, info: dict) -> None:
    meta = {"config": json.dumps(config_to_dict(cfg)), "info": json.dumps(info)}
    write_safetensors_atomic(path, tensors, meta)


def load_policy(path: str | Path) -> tuple[dict[str, torch.Tensor], BaseConfig, dict]:
    """Load a saved policy file: (tensors, config, info). No pickle involved."""
    from safetensors import safe_open

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no policy file at {path}")
    try:
        with safe_open(str(path), framework="pt") as f:
            meta = f.metadata() or {}
            tensors = {k: f.get_tensor(k) for k in f.keys()}
    except Exception as err:  # safetensors' own error type for a damaged file
        raise CorruptFile(
            path,
            f"not a readable safetensors file ({type(err).__name__}: {err})",
            "restore it (e.g. from git), or delete the run folder and retrain it",
        ) from None
    if "config" not in meta:
        raise ValueError(f"{path} is not a paper_repro policy file (no config in its metadata)")
    return tensors, config_from_dict(json.loads(meta["config"])), json.loads(meta.get("info", "{}"))


def check_finished_run(run_dir: str | Path) -> None:
    """The files a finished run's evaluation and analysis read, each checked: ``config.json``
    and ``done.json`` parse, ``progress.csv`` has exactly the epochs ``done.json`` says, and
    ``policy_final.safetensors`` loads. Raises :class:`~paper_repro.io.CorruptFile` naming the
    first damaged file (or FileNotFoundError for a missing one)."""
    from paper_repro.io import read_json

    run = Path(run_dir)
    fix = "restore it (e.g. from git), or delete the run folder and retrain it"
    for name in ("config.json", "done.json", "progress.csv", "policy_final.safetensors"):
        if not (run / name).is_file():
            raise FileNotFoundError(f"{run / name}: missing from a finished run; {fix}")
    read_json(run / "config.json", fix=fix)
    done = read_json(run / "done.json", fix=fix)
    if not isinstance(done, dict) or "epochs" not in done:
        raise CorruptFile(run / "done.json", "not a run's done record (no epochs)", fix)
    read_progress(run / "progress.csv", int(done["epochs"]))
    load_policy(run / "policy_final.safetensors")


def build_algorithm(cfg: BaseConfig, spec) -> Algorithm:
    torch.manual_seed(cfg.seed)  # network initialisation
    return ALGORITHMS[cfg.algo](cfg, spec)


def load_actor_critic(tensors: dict[str, torch.Tensor], algo: Algorithm) -> None:
    algo.actor.load_state_dict({k[3:]: v for k, v in tensors.items() if k.startswith("pi.")})
    algo.critic.load_state_dict({k[2:]: v for k, v in tensors.items() if k.startswith("v.")})


# -- progress ---------------------------------------------------------------------------------
def write_progress(path: Path, rows: list[dict[str, float]]) -> None:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=PROGRESS_COLUMNS, extrasaction="ignore")
    writer.writeheader()
    for r in rows:
        writer.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in PROGRESS_COLUMNS})
    atomic_write(path, lambda p: p.write_text(buf.getvalue()))


def seeds_sharing_clock(run_dir: str | Path) -> int:
    """How many runs shared the training clock of ``run_dir``'s progress.csv: the seeds its
    process trained together (``meta.json``'s ``trainer.seeds_in_process``; 1 for a run
    trained alone, or one whose meta.json is absent or predates the field). Divide its
    ``time`` by it for the run's own share. A corrupt meta.json raises :class:`CorruptFile`."""
    meta = Path(run_dir) / "meta.json"
    if not meta.exists():
        return 1
    trainer = read_json(meta).get("trainer", {})
    return max(1, int(trainer.get("seeds_in_process", 1)))


def _parse_cell(v: str | None) -> float | int | None:
    if v in ("", None):
        return None
    try:
        return int(v)
    except ValueError:
        return float(v)


def read_progress(path: str | Path, epochs: int | None = None) -> list[dict[str, Any]]:
    """Rows of a progress.csv, numbers parsed (ints stay ints), empty cells as None.

    Validated: the header is :data:`PROGRESS_COLUMNS`' (or an older prefix of it with the same
    first columns), every row has every field and a number in ``epoch``, epochs run 0, 1, ...
    in order, and with ``epochs`` given there are exactly that many (a finished run's). Raises
    :class:`~paper_repro.io.CorruptFile` naming the file otherwise.
    """
    rows, problem = _parse_progress(path)
    if problem is None and epochs is not None and len(rows) != epochs:
        problem = f"{len(rows)} epoch rows, but the run trained {epochs}"
    if problem is not None:
        raise CorruptFile(
            path, problem, "restore it (e.g. from git), or delete the run folder and retrain it"
        )
    return rows


def _parse_progress(path: str | Path) -> tuple[list[dict[str, Any]], str | None]:
    """The valid leading rows of a progress.csv and what is wrong after them (None: nothing)."""
    try:
        text = Path(path).read_text()
    except UnicodeDecodeError:
        return [], "not a text file"
    lines = text.split("\n")  # csv writes "\r\n": a complete file ends with an empty piece
    complete = lines[-1] == ""
    lines = [line.removesuffix("\r") for line in lines]
    header = lines[0].split(",") if lines[0] else []
    if header[:2] != PROGRESS_COLUMNS[:2] or any(c not in PROGRESS_COLUMNS for c in header):
        return [], f"not a progress file (header {lines[0][:60]!r})"
    if not complete:
        return _rows_of(header, lines[1:-1]), "its last line is cut off (no line end)"
    rows = _rows_of(header, lines[1:-1])
    if len(rows) < len(lines) - 2:
        return rows, f"row {len(rows) + 1} is malformed"
    return rows, None


def _rows_of(header: list[str], lines: list[str]) -> list[dict[str, Any]]:
    """Parse rows until the first malformed one (wrong field count, bad number, epoch gap)."""
    rows = []
    for line in lines:
        fields = next(csv.reader([line]), [])
        if len(fields) != len(header):
            break
        try:
            row = {k: _parse_cell(v) for k, v in zip(header, fields, strict=True)}
        except ValueError:
            break
        if row["epoch"] != len(rows):
            break
        rows.append(row)
    return rows


def _resume_rows(out: Path, epoch: int) -> list[dict[str, Any]]:
    """The progress rows of a run resumed at ``epoch`` (rows past it belong to epochs that
    are trained again and are dropped; a file cut or damaged there is rebuilt the same way)."""
    path = out / "progress.csv"
    rows, _ = _parse_progress(path) if path.exists() else ([], None)
    if len(rows) < epoch:
        raise CorruptFile(
            path,
            f"it holds {len(rows)} valid epoch rows, but the checkpoint is at epoch {epoch}: "
            "the lost rows cannot be rebuilt",
            "restore progress.csv, or delete the run folder and retrain it",
        )
    return rows[:epoch]


def _epoch_row(epoch: int, total_steps: int, rollout, stats: dict, alpha: float) -> dict[str, Any]:
    rets, lens = rollout.complete_returns(), rollout.complete_lengths()
    return {
        "epoch": epoch,
        "total_steps": total_steps,
        **return_summary(rets, lens, alpha),
        "n_episodes": len(rets),
        **{k: stats.get(k) for k in ALGO_STAT_COLUMNS},
    }


def _kept_state(out: Path) -> str:
    """What a stopped run leaves to resume from (said in every divergence message)."""
    if (out / CHECKPOINT).exists():
        return "The last good checkpoint is kept in the run folder"
    return "No checkpoint was written yet, so the run folder holds nothing to resume from"


def _check_finite(stats: dict, algo: Algorithm, epoch: int, out: Path) -> None:
    """A loss, the KL, a Lagrangian variable (eta, lambda) or a network parameter that is NaN or
    inf stops the run: continuing would only spread it (and a checkpoint would keep it)."""
    bad = [
        k
        for k in ("loss_pi", "loss_v", "kl", "eta", "lam")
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
    cfg_path = out / "config.json"
    if not cfg_path.exists():
        if out.exists() and any(out.iterdir()) and not (out / CHECKPOINT).exists():
            stray = sorted(p.name for p in out.iterdir())[:5]
            if any(n in stray for n in ("progress.csv", "policy_final.safetensors")):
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
    if diff == ["total_steps"] and resume and (out / "done.json").exists():
        return _extendable(out, old, cfg)
    if diff:
        details = "; ".join(f"{k}: {old.get(k)!r} there, {new.get(k)!r} now" for k in diff[:6])
        raise ValueError(
            f"--out {out} holds another run with an incompatible config ({details}). "
            "Use a new --out, or the same settings to resume."
        )
    if (out / "done.json").exists():
        return "complete"
    if (out / CHECKPOINT).exists():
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
    if not (out / CHECKPOINT).exists():
        raise ValueError(
            f"--out {out} holds a finished run without its checkpoint (shipped runs keep none), "
            "so it cannot go on; retrain it with the larger --total-steps in a new --out"
        )
    return "extend"


def _extend(out: Path, cfg: BaseConfig) -> None:
    """Turn a finished run into an unfinished one of ``cfg.total_steps``: the new config, the
    extension recorded in ``meta.json``, and the final files removed (written again at the new
    end); training then resumes from the checkpoint of the old last epoch."""
    old = read_json(out / "config.json")
    meta = read_json(out / "meta.json") if (out / "meta.json").is_file() else {}
    meta.setdefault("extended", []).append(
        {"from_total_steps": int(old["total_steps"]), "to_total_steps": int(cfg.total_steps),
         "git": git_commit()}
    )  # fmt: skip
    write_json_atomic(out / "meta.json", meta)
    write_json_atomic(out / "config.json", config_to_dict(cfg))
    (out / "done.json").unlink()  # first: the folder is unfinished from here on
    (out / "policy_final.safetensors").unlink(missing_ok=True)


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
        algo: one of ``vpg, trpo, ppo, pg-cmdp, cppo, cppo-code, pg-cmdp-code``.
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
            locks.enter_context(exclusive_lock(out / TRAIN_LOCK, "another training"))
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
            if (out / "done.json").is_file():
                (out / TRAIN_LOCK).unlink(missing_ok=True)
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
    _reconcile_checkpoints(outs)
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
                out, cfg, read_progress(out / "progress.csv"), already_complete=True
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
        epoch, best_ret, elapsed, env_rng = _load_checkpoint(out, algorithm, generator)
        rows = _resume_rows(out, epoch)
        return _Run(cfg, out, algorithm, generator, rows, epoch, best_ret, elapsed, env_rng)
    write_json_atomic(out / "config.json", config_to_dict(cfg))
    write_json_atomic(
        out / "meta.json",
        {
            "versions": package_versions(),
            "git": git_commit(),
            "platform": platform.platform(),
            "cpu": cpu_info(),
            "trainer": trainer,
        },
    )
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
        stopped = _train_group(group, until, progress_bar, stop_after_epochs, batched_critic)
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


def _train_group(
    runs: list[_Run],
    until: int | None,
    progress_bar: bool,
    stop_after_epochs: int | None,
    batched_critic: bool,
) -> bool:
    """Epochs of ``runs`` (all at the same epoch) until ``until`` or their end. Returns True if
    it stopped early as asked by ``stop_after_epochs`` (as if killed)."""
    cfg = runs[0].cfg
    start_epoch = runs[0].epoch
    end_epoch = cfg.epochs if until is None else min(until, cfg.epochs)
    envs = _group_envs(runs)
    bar = None
    if progress_bar:
        from tqdm.auto import tqdm

        seeds = ",".join(str(r.cfg.seed) for r in runs)
        bar = tqdm(
            total=cfg.epochs * cfg.steps_per_epoch * len(runs),
            initial=start_epoch * cfg.steps_per_epoch * len(runs),
            unit="step",
            unit_scale=True,
            desc=f"{cfg.algo} {cfg.env_id} s{seeds}",
        )
    fit_pool = ThreadPoolExecutor(max_workers=1) if cfg.pipeline_value_fit else None
    t0 = time.perf_counter()

    def rollouts(active: list[_Run]):
        return collect_rollouts(
            [r.algorithm.actor for r in active],
            envs,
            cfg.steps_per_env,
            [r.generator for r in active],
        )

    def fit(active: list[_Run], batches: list) -> list[dict[str, float]]:
        if batched_critic:
            from paper_repro.batched import fit_values

            return fit_values([r.algorithm for r in active], batches)
        return [r.algorithm.fit_value(b) for r, b in zip(active, batches, strict=True)]

    try:
        active = list(runs)
        pending = None  # the rollouts of the next epoch, if already collected
        for epoch in range(start_epoch, end_epoch):
            te = time.perf_counter()
            rolls = pending if pending is not None else rollouts(active)
            pending = None
            for r, ro in zip(active, rolls, strict=True):
                if not (np.isfinite(ro.rew).all() and np.isfinite(ro.obs).all()):
                    r.failed = (
                        f"epoch {epoch}: the environment returned NaN/inf rewards or observations; "
                        f"training stopped. {_kept_state(r.out)}."
                    )
            ok = [k for k, r in enumerate(active) if r.failed is None]
            # The policies that collected this epoch (copies), then its batches.
            befores = {k: policy_tensors(active[k].algorithm) for k in ok}
            batches = {k: active[k].algorithm.prepare(rolls[k]) for k in ok}
            # The critic fits need only these batches: they run beside the policy steps and the
            # next rollout, which read only the actors (same numbers as running them in sequence).
            fitting = ([active[k] for k in ok], [batches[k] for k in ok])
            pending_fit = fit_pool.submit(fit, *fitting) if fit_pool and ok else None
            stats = {k: active[k].algorithm.update_policy(rolls[k], batches[k]) for k in ok}
            last = epoch == cfg.epochs - 1
            # The random states at the end of this epoch, before the next rollout may start.
            env_states = envs.rng_states()
            per = cfg.num_envs
            snapshots = {
                k: (active[k].generator.bit_generator.state, env_states[k * per : (k + 1) * per])
                for k in ok
            }
            if pending_fit is not None:
                if epoch + 1 < end_epoch:
                    pending = rollouts(active)
                fits = dict(zip(ok, pending_fit.result(), strict=True))
            else:
                fits = dict(zip(ok, fit(*fitting), strict=True)) if ok else {}
            now = time.perf_counter()
            due = []
            for k in ok:
                r = active[k]
                st = {**stats[k], **fits[k]}
                try:
                    _check_finite(st, r.algorithm, epoch, r.out)
                except TrainingDiverged as err:
                    r.failed = str(err)
                    continue
                if _finish_epoch(
                    r, epoch, rolls[k], st, befores[k], snapshots[k], now, te, t0, last
                ):
                    due.append(r)
            _commit_checkpoints(due)
            if bar is not None:
                bar.update(cfg.steps_per_epoch * len(active))
                rets = [r.rows[-1]["ret_mean"] for r in active if r.failed is None and r.rows]
                rets = [x for x in rets if x is not None]
                bar.set_postfix(
                    ret=f"{np.mean(rets):.1f}" if rets else "-",
                    sps=f"{cfg.steps_per_epoch * len(active) / (now - te):.0f}",
                )
            survivors = [k for k, r in enumerate(active) if r.failed is None]
            if len(survivors) < len(active):
                # Drop the failed runs: their copies leave the batch, the others keep their state.
                keep_states = envs.rng_states()
                for k in survivors:
                    active[k].env_rng = keep_states[k * per : (k + 1) * per]
                if pending is not None:
                    pending = [pending[k] for k in survivors]
                active = [active[k] for k in survivors]
                envs.close()
                envs = _group_envs(active) if active else None
                if not active:
                    return False
            if (
                stop_after_epochs is not None
                and epoch + 1 - start_epoch >= stop_after_epochs
                and not last
            ):
                return True
        # Level with the others (or done): each run carries its copies' states to the next group.
        states = envs.rng_states()
        for k, r in enumerate(active):
            r.env_rng = states[k * cfg.num_envs : (k + 1) * cfg.num_envs]
        return False
    finally:
        if bar is not None:
            bar.close()
        if fit_pool is not None:
            fit_pool.shutdown(wait=True)
        if envs is not None:
            envs.close()


def _finish_epoch(
    r: _Run,
    epoch: int,
    rollout,
    stats: dict,
    before: dict[str, torch.Tensor],
    snapshot: tuple[dict, list[dict]],
    now: float,
    te: float,
    t0: float,
    last: bool,
) -> None:
    """A run's epoch row, best policy, progress file and (phase one of) its checkpoint, and at
    the end its final policy and done.json. Returns whether it wrote a checkpoint."""
    cfg = r.cfg
    row = _epoch_row(epoch, (epoch + 1) * cfg.steps_per_epoch, rollout, stats, r.alpha)
    row.update(
        time=r.elapsed_before + now - t0, epoch_time=now - te, sps=cfg.steps_per_epoch / (now - te)
    )
    r.rows.append(row)
    r.epoch = epoch + 1
    if row["ret_mean"] is not None and row["ret_mean"] > r.best_ret:
        r.best_ret = row["ret_mean"]
        save_policy(
            r.out / "policy_best.safetensors", before, cfg, {"epoch": epoch, "ret_mean": r.best_ret}
        )
    write_progress(r.out / "progress.csv", r.rows)
    if r.tensorboard is not None:
        r.tensorboard.log(row)
    checkpoint = (epoch + 1) % cfg.checkpoint_every == 0 or last
    if checkpoint:  # phase one; _commit_checkpoints renames it once every run has written its own
        _save_checkpoint(
            r.out, r.algorithm, snapshot, epoch + 1, r.best_ret, row["time"], NEXT_CHECKPOINT
        )
    if last:
        _write_final(r)
    return checkpoint


def _write_final(r: _Run) -> None:
    """What makes a run folder finished: its final policy, then ``done.json`` (written last).

    Called after the last epoch, or on resume for a run killed after its last checkpoint but
    before these files (its checkpoint then holds exactly the final weights and best return).
    """
    cfg = r.cfg
    save_policy(
        r.out / "policy_final.safetensors",
        policy_tensors(r.algorithm),
        cfg,
        {"epoch": cfg.epochs},
    )
    write_json_atomic(
        r.out / "done.json",
        {
            "epochs": cfg.epochs,
            "total_steps": cfg.epochs * cfg.steps_per_epoch,
            "best_ret_mean": r.best_ret,
        },
    )


def _commit_checkpoints(runs: list[_Run]) -> None:
    """Phase two: every run of the group has written its next checkpoint; rename them on."""
    for r in runs:
        os.replace(r.out / NEXT_CHECKPOINT, r.out / CHECKPOINT)
        fault_point(f"renamed {CHECKPOINT}")


_CORRUPT_CHECKPOINT_FIX = (
    "delete it and train again with --resume (the run then restarts from its first epoch)"
)


def _checkpoint_state(path: Path) -> dict[str, Any]:
    """The JSON state stored in a checkpoint's metadata; CorruptFile if it cannot be read."""
    from safetensors import safe_open

    try:
        with safe_open(str(path), framework="pt") as f:
            return json.loads((f.metadata() or {})["state"])
    except Exception as err:  # safetensors raises its own error type for a damaged header
        raise CorruptFile(
            path,
            f"not a readable checkpoint ({type(err).__name__}: {err})",
            _CORRUPT_CHECKPOINT_FIX,
        ) from None


def _checkpoint_epoch(path: Path) -> int | None:
    if not path.exists():
        return None
    return int(_checkpoint_state(path)["epoch"])


def _reconcile_checkpoints(outs: list[Path]) -> None:
    """Finish or undo a group's interrupted two-phase checkpoint: if every run has its
    checkpoint of the newest epoch (renamed, or still under NEXT_CHECKPOINT), rename the rest;
    otherwise drop the partial next checkpoints, so the group resumes from one epoch."""
    nexts = {o: _checkpoint_epoch(o / NEXT_CHECKPOINT) for o in outs}
    if all(e is None for e in nexts.values()):
        return
    target = max(e for e in nexts.values() if e is not None)
    have = all(
        nexts[o] == target or _checkpoint_epoch(o / CHECKPOINT) == target
        for o in outs
        if not (o / "done.json").exists()
    )
    for o, e in nexts.items():
        if e is None:
            continue
        if have and e == target:
            os.replace(o / NEXT_CHECKPOINT, o / CHECKPOINT)
        else:
            (o / NEXT_CHECKPOINT).unlink()


def _save_checkpoint(
    out: Path,
    algo: Algorithm,
    rng_snapshot: tuple[dict, list[dict]],
    epoch: int,
    best_ret: float,
    elapsed: float,
    filename: str = CHECKPOINT,
) -> None:
    """Everything needed to continue after ``epoch`` epochs: weights, optimiser moments, eta/
    lambda/beta and the random states (of actions and env resets) as they were at that epoch end."""
    generator_state, env_rng = rng_snapshot
    tensors = policy_tensors(algo)
    scalars: dict[str, Any] = {
        "epoch": epoch,
        "best_ret": best_ret,
        "elapsed": elapsed,
        "env_rng": env_rng,
        "action_rng": generator_state,
        "extra": copy.deepcopy(algo.extra_state()),
        "optimizers": {},
    }
    for name, opt in algo.optimizers.items():
        t, s = _optimizer_tensors(name, opt)
        tensors.update(t)
        scalars["optimizers"][name] = s
    write_safetensors_atomic(out / filename, tensors, {"state": json.dumps(scalars)})


def _load_checkpoint(
    out: Path, algo: Algorithm, gen: np.random.Generator
) -> tuple[int, float, float, list[dict]]:
    """Restore a run from its checkpoint; returns (epoch, best return, elapsed seconds, the
    random states of its env copies)."""
    path = out / CHECKPOINT
    scalars = _checkpoint_state(path)
    try:
        tensors = load_file(str(path))
    except Exception as err:
        raise CorruptFile(
            path,
            f"its tensors cannot be read ({type(err).__name__}: {err})",
            _CORRUPT_CHECKPOINT_FIX,
        ) from None
    load_actor_critic(tensors, algo)
    for name, opt in algo.optimizers.items():
        _load_optimizer(name, opt, tensors, scalars["optimizers"][name])
    gen.bit_generator.state = scalars["action_rng"]
    algo.load_extra_state(scalars["extra"])
    return (
        int(scalars["epoch"]),
        float(scalars["best_ret"]),
        float(scalars["elapsed"]),
        list(scalars["env_rng"]),
    )


def comparable_progress(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Progress rows without timing columns (what must match between identical runs)."""
    return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows]
