"""The layout of a run folder and of a results folder, and the reading and writing of its files.

A **run folder** (one algorithm, env and seed) holds:

* ``config.json`` (:data:`CONFIG`) -- the full resolved config;
* ``meta.json`` (:data:`META`) -- package versions, git commit, Python, platform, CPU, trainer;
* ``progress.csv`` (:data:`PROGRESS`) -- one row per epoch, :data:`PROGRESS_COLUMNS`;
* ``policy_final.safetensors`` and ``policy_best.safetensors`` (:data:`POLICY_FILES`) -- actor
  and critic weights ("best": the policy whose training batch had the highest mean return of
  complete episodes, SpinningUp's metric, i.e. the policy *before* that epoch's update);
* ``checkpoint.safetensors`` (:data:`CHECKPOINT`) -- everything needed to continue exactly
  (weights, optimiser moments, random states, the algorithm's multipliers), written atomically
  every ``checkpoint_every`` epochs;
* ``eval/`` (:data:`EVAL_DIR`) -- the sweep's per-run evaluation tables, and ``eval/done.json``
  recording the evaluation settings they were made with;
* ``done.json`` (:data:`DONE`) -- written last; a run with it is finished (:func:`is_finished`)
  and is not trained again.

A **results folder** (one profile's sweep) holds ``manifest.json`` (:data:`MANIFEST`, every job
and its state), ``runs/<label>/<env>/seed<k>/`` (:data:`RUNS`; run folders), and the merged
tables the sweep writes from the runs' ``eval/`` folders.

No pickles anywhere: tensors are safetensors, everything else JSON or CSV.
"""

from __future__ import annotations

import copy
import csv
import io
import json
import os
import platform
import subprocess
from pathlib import Path
from typing import TYPE_CHECKING, Any

from paper_repro.algos.configs import BaseConfig
from paper_repro.config import config_from_dict, config_to_dict
from paper_repro.io import (
    CorruptFile,
    atomic_write,
    read_json,
    write_json_atomic,
    write_safetensors_atomic,
)
from paper_repro.risk import RETURN_SUMMARY_KEYS

if TYPE_CHECKING:  # torch loads only where a run's tensors are read or written
    import numpy as np
    import torch

    from paper_repro.algos.base import Algorithm

CONFIG = "config.json"
META = "meta.json"
PROGRESS = "progress.csv"
POLICY_FINAL = "policy_final.safetensors"
POLICY_BEST = "policy_best.safetensors"
POLICY_FILES = {"final": POLICY_FINAL, "best": POLICY_BEST}
POLICIES = tuple(POLICY_FILES)  # the saved policies an evaluation may read
DONE = "done.json"
EVAL_DIR = "eval"
MANIFEST = "manifest.json"
RUNS = "runs"
# What to do about a damaged file of a run folder (said in every CorruptFile about one).
RUN_FILE_FIX = "restore it (e.g. from git), or delete the run folder and retrain it"
# What the algorithms report per epoch (None where an algorithm has no such quantity).
ALGO_STAT_COLUMNS = (
    "eta",  # the quantile variable of problem (4) (cppo, pg-cmdp)
    "nu",  # the authors' threshold (cppo-code, pg-cmdp-code; older files: in eta)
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
# Cells training fills in every row (the others are None where an algorithm has no such number).
ALWAYS_WRITTEN = ("epoch", "total_steps", "time", "sps")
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
# wholly before or wholly after that epoch on resume (reconcile_checkpoints).
NEXT_CHECKPOINT = "checkpoint.next.safetensors"
TRAIN_LOCK = ".train.lock"  # held while a process trains the folder (untracked)


# -- metadata -----------------------------------------------------------------------------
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


# -- policies -----------------------------------------------------------------------------
def policy_tensors(algo: Algorithm) -> dict[str, torch.Tensor]:
    out = {f"pi.{k}": v.detach().clone().contiguous() for k, v in algo.actor.state_dict().items()}
    out.update(
        {f"v.{k}": v.detach().clone().contiguous() for k, v in algo.critic.state_dict().items()}
    )
    return out


def load_actor_critic(tensors: dict[str, torch.Tensor], algo: Algorithm) -> None:
    algo.actor.load_state_dict({k[3:]: v for k, v in tensors.items() if k.startswith("pi.")})
    algo.critic.load_state_dict({k[2:]: v for k, v in tensors.items() if k.startswith("v.")})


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
            RUN_FILE_FIX,
        ) from None
    if "config" not in meta:
        raise ValueError(f"{path} is not a paper_repro policy file (no config in its metadata)")
    return tensors, config_from_dict(json.loads(meta["config"])), json.loads(meta.get("info", "{}"))


# -- progress -----------------------------------------------------------------------------
def write_progress(path: Path, rows: list[dict[str, float]]) -> None:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=PROGRESS_COLUMNS, extrasaction="ignore")
    writer.writeheader()
    for r in rows:
        writer.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in PROGRESS_COLUMNS})
    atomic_write(path, lambda p: p.write_text(buf.getvalue()))


def _parse_cell(v: str | None) -> float | int | None:
    if v in ("", None):
        return None
    try:
        return int(v)
    except ValueError:
        return float(v)


def read_progress(path: str | Path, epochs: int | None = None) -> list[dict[str, Any]]:
    """Rows of a progress.csv, numbers parsed (ints stay ints), empty cells as None.

    The one validator of progress files (training's resume and the analysis both use it): the
    header is :data:`PROGRESS_COLUMNS`' (or an older subset of it with the same first columns),
    every row has every field, a number in ``epoch`` and the step and clock cells training
    always writes, epochs run 0, 1, ... in order, and with ``epochs`` given (a finished run's)
    there are exactly that many. Raises :class:`~paper_repro.io.CorruptFile` naming the file
    otherwise, so a damaged file stops a table instead of changing its numbers.
    """
    rows, problem = _parse_progress(path)
    if problem is None and epochs is not None and len(rows) != epochs:
        problem = f"{len(rows)} epoch rows, but the finished run trained {epochs}"
    if problem is not None:
        raise CorruptFile(path, problem, RUN_FILE_FIX)
    return rows


def _parse_progress(path: str | Path) -> tuple[list[dict[str, Any]], str | None]:
    """The valid leading rows of a progress.csv and what is wrong after them (None: nothing)."""
    try:
        text = Path(path).read_text()
    except UnicodeDecodeError:
        return [], "not a text file"
    if not text:
        return [], "empty"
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
    """Parse rows until the first malformed one (wrong field count, bad number, epoch gap, or a
    cell training always fills left empty)."""
    always = [c for c in ALWAYS_WRITTEN if c in header]
    rows = []
    for line in lines:
        fields = next(csv.reader([line]), [])
        if len(fields) != len(header):
            break
        try:
            row = {k: _parse_cell(v) for k, v in zip(header, fields, strict=True)}
        except ValueError:
            break
        if row["epoch"] != len(rows) or any(row[c] is None for c in always):
            break
        rows.append(row)
    return rows


def nu_from_eta(rows: list[dict[str, Any]], algo: str) -> list[dict[str, Any]]:
    """``rows`` of a run of ``algo`` with its multipliers under today's names: an algorithm that
    logs the authors' nu (:func:`paper_repro.algos.nu_loggers`) has it in ``nu``, and no ``eta``
    (files written before the ``nu`` column logged it as ``eta``). Other algorithms' rows are
    returned as they are."""
    from paper_repro.algos import nu_loggers

    if algo not in nu_loggers():
        return rows
    return [{**r, "nu": r["eta"] if r.get("nu") is None else r["nu"], "eta": None} for r in rows]


def resume_rows(out: Path, epoch: int) -> list[dict[str, Any]]:
    """The progress rows of a run resumed at ``epoch`` (rows past it belong to epochs that
    are trained again and are dropped; a file cut or damaged there is rebuilt the same way)."""
    path = out / PROGRESS
    rows, _ = _parse_progress(path) if path.exists() else ([], None)
    if len(rows) < epoch:
        raise CorruptFile(
            path,
            f"it holds {len(rows)} valid epoch rows, but the checkpoint is at epoch {epoch}: "
            "the lost rows cannot be rebuilt",
            "restore progress.csv, or delete the run folder and retrain it",
        )
    return rows[:epoch]


def comparable_progress(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Progress rows without timing columns (what must match between identical runs)."""
    return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows]


def seeds_sharing_clock(run_dir: str | Path) -> int:
    """How many runs shared the training clock of ``run_dir``'s progress.csv: the seeds its
    process trained together (``meta.json``'s ``trainer.seeds_in_process``; 1 for a run
    trained alone, or one whose meta.json is absent or predates the field). Divide its
    ``time`` by it for the run's own share. A corrupt meta.json raises :class:`CorruptFile`."""
    meta = Path(run_dir) / META
    if not meta.exists():
        return 1
    trainer = read_json(meta).get("trainer", {})
    return max(1, int(trainer.get("seeds_in_process", 1)))


# -- checkpoints --------------------------------------------------------------------------
_CORRUPT_CHECKPOINT_FIX = (
    "delete it and train again with --resume (the run then restarts from its first epoch)"
)


def _optimizer_tensors(
    name: str, opt: torch.optim.Optimizer
) -> tuple[dict[str, torch.Tensor], dict]:
    from torch import Tensor

    sd = opt.state_dict()
    tensors, scalars = {}, {"param_groups": sd["param_groups"], "state": {}}
    for idx, st in sd["state"].items():
        scalars["state"][str(idx)] = {}
        for k, v in st.items():
            if isinstance(v, Tensor):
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


def save_checkpoint(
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


def checkpoint_state(path: Path) -> dict[str, Any]:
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


def checkpoint_epoch(path: Path) -> int | None:
    if not path.exists():
        return None
    return int(checkpoint_state(path)["epoch"])


def load_checkpoint(
    out: Path, algo: Algorithm, gen: np.random.Generator
) -> tuple[int, float, float, list[dict]]:
    """Restore a run from its checkpoint; returns (epoch, best return, elapsed seconds, the
    random states of its env copies)."""
    path = out / CHECKPOINT
    scalars = checkpoint_state(path)
    try:
        from safetensors.torch import load_file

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


def reconcile_checkpoints(outs: list[Path]) -> None:
    """Finish or undo a group's interrupted two-phase checkpoint: if every run has its
    checkpoint of the newest epoch (renamed, or still under NEXT_CHECKPOINT), rename the rest;
    otherwise drop the partial next checkpoints, so the group resumes from one epoch."""
    nexts = {o: checkpoint_epoch(o / NEXT_CHECKPOINT) for o in outs}
    if all(e is None for e in nexts.values()):
        return
    target = max(e for e in nexts.values() if e is not None)
    have = all(
        nexts[o] == target or checkpoint_epoch(o / CHECKPOINT) == target
        for o in outs
        if not is_finished(o)
    )
    for o, e in nexts.items():
        if e is None:
            continue
        if have and e == target:
            os.replace(o / NEXT_CHECKPOINT, o / CHECKPOINT)
        else:
            (o / NEXT_CHECKPOINT).unlink()


# -- finished runs ------------------------------------------------------------------------
def check_finished_run(run_dir: str | Path) -> None:
    """The files a finished run's evaluation and analysis read, each checked: ``config.json``
    and ``done.json`` parse, ``progress.csv`` has exactly the epochs ``done.json`` says, and
    ``policy_final.safetensors`` loads. Raises :class:`~paper_repro.io.CorruptFile` naming the
    first damaged file (or FileNotFoundError for a missing one)."""
    run = Path(run_dir)
    for name in (CONFIG, DONE, PROGRESS, POLICY_FINAL):
        if not (run / name).is_file():
            raise FileNotFoundError(f"{run / name}: missing from a finished run; {RUN_FILE_FIX}")
    read_json(run / CONFIG, fix=RUN_FILE_FIX)
    done = read_done(run)
    if "epochs" not in done:
        raise CorruptFile(run / DONE, "not a run's done record (no epochs)", RUN_FILE_FIX)
    read_progress(run / PROGRESS, int(done["epochs"]))
    load_policy(run / POLICY_FINAL)


def is_finished(run_dir: str | Path) -> bool:
    """Whether a run folder is finished: its ``done.json`` (written last) is there."""
    return (Path(run_dir) / DONE).is_file()


def write_done(out: Path, epochs: int, total_steps: int, best_ret_mean: float) -> None:
    """The record that makes ``out`` finished; written after every other file of the run."""
    write_json_atomic(
        out / DONE, {"epochs": epochs, "total_steps": total_steps, "best_ret_mean": best_ret_mean}
    )


def read_done(run_dir: str | Path) -> dict[str, Any] | None:
    """A run's done record (None: the run is unfinished); CorruptFile if it is not a JSON
    object. Records of older versions may lack ``epochs`` (:func:`check_finished_run` asks)."""
    path = Path(run_dir) / DONE
    if not path.is_file():
        return None
    done = read_json(path, fix=RUN_FILE_FIX)
    if not isinstance(done, dict):
        raise CorruptFile(path, "not a run's done record (not a JSON object)", RUN_FILE_FIX)
    return done


def write_meta(out: Path, trainer: dict[str, Any]) -> None:
    """``meta.json`` of a run started now: what made it (versions, commit, machine, trainer)."""
    write_json_atomic(
        out / META,
        {
            "versions": package_versions(),
            "git": git_commit(),
            "platform": platform.platform(),
            "cpu": cpu_info(),
            "trainer": trainer,
        },
    )


def eval_record(run_dir: str | Path) -> dict[str, Any]:
    """What ``eval/done.json`` records of a run's sweep evaluation: the evaluation fingerprint
    and each table's spec hash (empty if there is none, or it cannot be read: the tables are
    then checked or made again)."""
    path = Path(run_dir) / EVAL_DIR / DONE
    try:
        record = read_json(path) if path.is_file() else {}
    except (OSError, ValueError):
        return {}
    return record if isinstance(record, dict) else {}


def write_eval_record(run_dir: str | Path, fingerprint: str, files: dict[str, str]) -> None:
    """Mark a run's sweep evaluation done, with the settings it was done with."""
    write_json_atomic(Path(run_dir) / EVAL_DIR / DONE, {"fingerprint": fingerprint, "files": files})


# -- results folders --------------------------------------------------------------------------
def read_manifest(results: str | Path) -> dict[str, Any]:
    """A results folder's ``manifest.json`` (an empty dict if there is none; CorruptFile if it
    cannot be read)."""
    path = Path(results) / MANIFEST
    if not path.is_file():
        return {}
    return read_json(path, fix="run the sweep of its profile again to rebuild it")


def has_runs(results: str | Path) -> bool:
    """Whether a results folder holds runs: its own (``runs/``), or runs of other folders that
    its manifest references (a profile that only reads)."""
    results = Path(results)
    if (results / RUNS).is_dir():
        return True
    try:
        return any(e.get("reference") for e in read_manifest(results).get("jobs", []))
    except ValueError:
        return False


def study_complete(results: str | Path) -> bool:
    """Whether ``results`` holds a manifest whose every job is evaluated."""
    try:
        jobs = read_manifest(results).get("jobs", [])
    except (OSError, ValueError):
        return False
    return bool(jobs) and all(j.get("state") == "evaluated" for j in jobs)
