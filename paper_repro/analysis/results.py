r"""Results folders -> tidy frames: the runs of a sweep, their progress, evaluations and risk.

This module owns *reading*: a results folder as written by ``paper-repro sweep`` (see
:mod:`paper_repro.sweep`) becomes tidy :class:`pandas.DataFrame`\ s, one row per run (or per run
and epoch / level), with the columns ``algo, env_id, seed, run_dir`` first. ``algo`` is a run's
*label*: its folder name under ``runs/``, which is the algorithm's name or a named variant's
(``ppo-gamma0.999``). It also owns the order in which algorithms and tasks are shown.

* **Training return** of an epoch: ``ret_mean`` of ``progress.csv``, the mean return of the
  complete episodes of that epoch's training batch (SpinningUp's metric; paper Fig. 1).
* **Best-policy return** of a run (paper Table 1): ``best_ret_mean`` of ``done.json``, the
  maximum over epochs of the epoch's training return, i.e. the training-batch return of the
  policy saved as ``policy_best`` (SpinningUp's "best policy"). Being a maximum over noisy
  epochs, it is biased upwards; :func:`load_best` also gives the **final return** (mean training
  return of the last 10 % of epochs, at least one).
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from paper_repro import runfolder
from paper_repro.algos import nu_loggers
from paper_repro.io import CorruptFile, portable_path, read_json, read_table
from paper_repro.studies import load_studies

# The paper's order, each named variant of ours right after its algorithm (the registry's
# order, and notebooks/studies.toml's variants).
ALGO_ORDER = load_studies().display_order()


# The paper's Table 1 column order.
PAPER_ENV_ORDER = ("Ant", "HalfCheetah", "Walker2d", "Swimmer", "Hopper")


FINAL_FRACTION = 0.1


SMOOTH_EPOCHS = 10  # best_ret_smooth: the best mean over this many consecutive epochs


def env_family(env_id: str) -> str:
    """'Hopper-v5' -> 'Hopper' (as :func:`paper_repro.config.env_family`)."""
    from paper_repro.config import env_family as _fam

    return _fam(env_id)


def algo_sort_key(algo: str) -> tuple[int, str]:
    """Order algorithms as the paper does (VPG, TRPO, PPO, PG-CMDP, CPPO, then others)."""
    return (ALGO_ORDER.index(algo) if algo in ALGO_ORDER else len(ALGO_ORDER), algo)


def env_sort_key(env_id: str) -> tuple[int, str]:
    """Order envs as the paper's Table 1 (Ant, HalfCheetah, Walker2d, Swimmer, Hopper)."""
    fam = env_family(env_id)
    return (PAPER_ENV_ORDER.index(fam) if fam in PAPER_ENV_ORDER else len(PAPER_ENV_ORDER), env_id)


def sorted_algos(algos: Iterable[str]) -> list[str]:
    """Unique algorithms in the paper's order."""
    return sorted(set(algos), key=algo_sort_key)


def sorted_envs(envs: Iterable[str]) -> list[str]:
    """Unique env ids in the paper's Table 1 order."""
    return sorted(set(envs), key=env_sort_key)


def undisturbed_level(disturbance: str) -> float:
    """The level at which ``disturbance`` changes nothing: k = 1 for mass, eps = 0 otherwise
    (its entry in :mod:`paper_repro.disturbances`)."""
    from paper_repro.disturbances import undisturbed_level as level

    return level(disturbance)


def _finite_or_nan(v: Any) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return math.nan
    return f if math.isfinite(f) else math.nan


def _check_filter(kind: str, wanted: Sequence[str] | None, available: Iterable[str]) -> None:
    if wanted is None:
        return
    if isinstance(wanted, str):
        raise TypeError(f"{kind} must be a list of names or None; got the string {wanted!r}")
    missing = sorted(set(wanted) - set(available))
    if missing:
        raise ValueError(
            f"{kind} {missing} not in the results; available: {sorted(set(available))}"
        )


def filter_runs(
    df: pd.DataFrame, envs: Sequence[str] | None = None, algos: Sequence[str] | None = None
) -> pd.DataFrame:
    """Rows of ``df`` whose ``env_id`` is in ``envs`` and ``algo`` in ``algos`` (None: all).

    Raises ValueError if a requested env or algorithm has no row (a typo would otherwise give an
    empty figure silently).
    """
    if df.empty:
        return df
    _check_filter("envs", envs, df["env_id"])
    _check_filter("algos", algos, df["algo"])
    keep = pd.Series(True, index=df.index)
    if envs is not None:
        keep &= df["env_id"].isin(list(envs))
    if algos is not None:
        keep &= df["algo"].isin(list(algos))
    return df[keep].reset_index(drop=True)


def results_path(
    profile: str, results_dir: str | os.PathLike | None = None, base: str | os.PathLike = ".."
) -> Path:
    """``results_dir``, or ``<base>/results/<profile>`` if it is None (notebooks run in notebooks/).

    Raises FileNotFoundError, saying how to make it, if the folder holds no runs.
    """
    path = Path(results_dir) if results_dir is not None else Path(base) / "results" / profile
    if not runfolder.has_runs(path):
        raise FileNotFoundError(
            f"no results in {path} (no runs/ folder, nor a manifest reading other folders' runs);"
            " make them with "
            f"`paper-repro sweep --profile {profile}` or pass results_dir"
        )
    return path


def read_run_progress(path: Path, epochs: int | None, algo: str | None = None) -> pd.DataFrame:
    """A run's ``progress.csv`` as a frame, checked by :func:`paper_repro.runfolder.read_progress`
    (for a finished run, ``epochs`` from its done record: exactly that many rows), so a damaged
    file stops the analysis naming it instead of changing a table's numbers. With the run's
    ``algo`` (its config's), the multipliers are under today's names
    (:func:`paper_repro.runfolder.nu_from_eta`: the authors' nu in ``nu``, never in ``eta``)."""
    rows = runfolder.read_progress(path, epochs)
    frame = read_table(path)
    if algo in nu_loggers():  # the same rows, the multipliers under today's names
        named = runfolder.nu_from_eta(rows, algo)
        for col in ("eta", "nu"):
            frame[col] = pd.Series([r[col] for r in named], index=frame.index, dtype=float)
    return frame


def profile_name(results: str | os.PathLike, default: str) -> str:
    """The profile that made a results folder (its manifest's), else ``default``."""
    return str(runfolder.read_manifest(results).get("profile") or default)


RUN_COLUMNS = [
    "algo",
    "env_id",
    "seed",
    "run_dir",
    "done",
    "epochs",
    "total_steps",
    "best_ret_mean",
    "base_algo",
    "gamma",
    "trainer",
    "cpu",
]
# Trainers whose runs may be compared with each other: the single-seed trainer and seed groups
# with the exact critic fit give the same numbers bit for bit (tests/test_group.py); the batched
# critic fit rounds differently and counts as another trainer until shown equivalent.
REFERENCE_TRAINER = "reference"
BATCHED_TRAINER = "batched-critic"


def trainer_of(meta: Mapping[str, Any]) -> str:
    """The trainer class of a run from its ``meta.json`` (runs older than the field: reference)."""
    t = meta.get("trainer") or {}
    return BATCHED_TRAINER if t.get("batched_critic") else REFERENCE_TRAINER


UNKNOWN_CPU = "unknown"


def cpu_of(meta: Mapping[str, Any]) -> str:
    """The kind of CPU a run was trained on, from its ``meta.json``: the model and the flags
    that change float results (runs older than the record: :data:`UNKNOWN_CPU`)."""
    cpu = meta.get("cpu")
    if not isinstance(cpu, Mapping) or not cpu.get("model"):
        return UNKNOWN_CPU
    flags = [k for k in sorted(cpu) if k != "model" and cpu[k] is True]
    return f"{cpu['model']} ({' '.join(flags) or 'no listed flags'})"


# CPU kinds (:func:`cpu_of`) shown to train and evaluate the same numbers bit for bit, on the
# tasks named (another task takes other code paths in MuJoCo, so it needs its own showing):
# check_one_trainer counts the kinds of one entry as one. How each was shown is in ``shown``
# and in docs/performance.md ("Reproducing across machines").
SAME_NUMBERS: tuple[dict[str, Any], ...] = (
    {
        "kinds": ("AMD EPYC (avx2 fma)", "AMD EPYC (avx2 avx512f fma)"),
        "envs": ("Hopper-v5",),
        "shown": "2026-12-24 on the AVX-512 kind, with the code of ac2a647 (the dose-hopper "
        "study's): benchmarks/same_trainer.py gives identical progress.csv rows for 3 epochs of "
        "cppo-code seed 3, ppo-gamma0.999 seed 3 and cppo-code-dose30 seed 0, and for all 750 "
        "epochs of cppo-code-dose30 seed 0; benchmarks/same_evaluator.py gives identical rows "
        "for 2 levels of every disturbance of cppo-code-dose30 seed 2 and ppo-gamma0.999 seed 5",
    },
    {
        "kinds": ("AMD EPYC (avx2 fma)", "AMD EPYC (avx2 avx512f fma)"),
        "envs": ("Ant-v5", "HalfCheetah-v5"),
        "shown": "2026-12-24 on the kind without AVX-512, with the code of ac2a647 (the "
        "paper-rest study's), against the four paper-rest runs trained on the AVX-512 kind "
        "(ppo and cppo-code seed 0 on Ant-v5 and HalfCheetah-v5): benchmarks/same_trainer.py "
        "gives identical progress.csv rows (22 columns) for their first 3 epochs, and "
        "benchmarks/same_evaluator.py identical rows for 2 levels of each of their 7 "
        "disturbance tables (28 tables)",
    },
    {
        "kinds": ("AMD EPYC (avx2 fma)", "AMD EPYC (avx2 avx512f fma)"),
        "envs": ("Walker2d-v5", "Swimmer-v5"),
        "shown": "2026-12-25 on the AVX-512 kind, with the code of ac2a647 (the paper-rest "
        "study's), against paper-rest runs trained on the kind without AVX-512: "
        "benchmarks/same_trainer.py gives identical progress.csv rows (22 columns) for the "
        "first 3 epochs of seed 0 of all six cells (ppo and cppo-code on Walker2d-v5; ppo, "
        "ppo-gamma0.999, cppo-code and cppo-code-gamma0.99 on Swimmer-v5), and "
        "benchmarks/same_evaluator.py identical rows for 2 levels of each of the 7 disturbance "
        "tables of ppo and cppo-code seed 0 on both tasks (28 tables)",
    },
)


def numeric_kind(cpu: str, env_id: str) -> str:
    """The CPU kind that stands for ``cpu`` on ``env_id``: the first kind of the
    :data:`SAME_NUMBERS` entry that holds both, else ``cpu`` itself."""
    for entry in SAME_NUMBERS:
        if cpu in entry["kinds"] and env_id in entry["envs"]:
            return entry["kinds"][0]
    return cpu


def _cells_by(runs: pd.DataFrame, column: str) -> str:
    """``"<value>: <cells>; ..."``: the cells (algo labels) of each value of ``column``."""
    by = runs.groupby(column)["algo"].unique().to_dict()
    return "; ".join(f"{k}: {', '.join(map(str, v))}" for k, v in by.items())


def check_one_trainer(runs: pd.DataFrame) -> None:
    """Raise ValueError if ``runs`` (:func:`list_runs`) mixes trainers, or runs trained on two
    kinds of CPU (which train other numbers from the first epoch, docs/performance.md): their
    runs may not be compared in one claim until shown equivalent. Kinds shown to give the same
    numbers on a task (:data:`SAME_NUMBERS`) count as one there. Runs without a CPU record
    (older than it) are not counted against the others."""
    if runs.empty or "trainer" not in runs:
        return
    if "cpu" in runs:
        if "env_id" in runs:  # kinds shown to give the same numbers on a task count as one
            cpus = {numeric_kind(c, e) for c, e in zip(runs["cpu"], runs["env_id"], strict=True)}
        else:
            cpus = set(runs["cpu"])
        cpus -= {UNKNOWN_CPU}
        if len(cpus) > 1:
            raise ValueError(
                f"these results mix runs trained on {len(cpus)} kinds of CPU ("
                + _cells_by(runs, "cpu")
                + "); one CPU kind trains other numbers than another from the first epoch, so "
                "retrain the runs of one kind on the other, or show that the two give the same "
                "numbers on these tasks (benchmarks/same_trainer.py, same_evaluator.py) and "
                "record it in paper_repro.analysis.results.SAME_NUMBERS"
            )
    kinds = sorted(set(runs["trainer"]))
    if len(kinds) > 1:
        raise ValueError(
            f"these results mix runs of two trainers ({', '.join(kinds)}: "
            + _cells_by(runs, "trainer")
            + "); claims compare runs of one trainer only until the trainers are shown equivalent"
        )


def _run_dirs(results: Path) -> list[Path]:
    """The run folders of ``results/runs``, then those its manifest references elsewhere."""
    own = sorted(p.parent for p in (results / runfolder.RUNS).glob("*/*/seed*/config.json"))
    referenced = [
        results / e["run_dir"]
        for e in runfolder.read_manifest(results).get("jobs", [])
        if e.get("reference") and (results / e["run_dir"] / runfolder.CONFIG).is_file()
    ]
    return own + referenced


def list_runs(
    results: str | os.PathLike,
    envs: Sequence[str] | None = None,
    algos: Sequence[str] | None = None,
) -> pd.DataFrame:
    """One row per run folder under ``<results>/runs`` (:data:`RUN_COLUMNS`), and per run of
    another results folder that the manifest references (``run_dir`` ``../lite/runs/...``).

    ``algo`` is the run's label: its folder name under ``runs/``, the name of a variant (such
    as ``ppo-gamma0.999``) or the algorithm's; ``base_algo`` is the algorithm of its
    ``config.json``, and ``env_id``, ``seed`` and ``gamma`` come from there too. ``done`` says
    whether it has ``done.json`` (finished); ``epochs``/``total_steps`` are those of its
    config; ``best_ret_mean`` is ``done.json``'s (NaN if unfinished). ``run_dir`` is relative
    to ``results`` (as in the merged evaluation tables).
    """
    results = Path(results)
    rows = []
    for rd in _run_dirs(results):
        cfg = read_json(rd / runfolder.CONFIG, fix=runfolder.RUN_FILE_FIX)
        meta_path = rd / runfolder.META
        meta = read_json(meta_path, fix=runfolder.RUN_FILE_FIX) if meta_path.is_file() else {}
        done = runfolder.read_done(rd)
        spe = int(cfg.get("steps_per_epoch", 0)) or 1
        total = int(cfg.get("total_steps", 0))
        # done.json's epochs (what was trained) where it says; a run trains whole epochs
        epochs = int((done or {}).get("epochs") or math.ceil(total / spe))
        rows.append(
            {
                "algo": rd.parent.parent.name,  # runs/<label>/<env>/seed<k>
                "env_id": cfg["env_id"],
                "seed": int(cfg["seed"]),
                "run_dir": portable_path(rd, results),
                "done": done is not None,
                "epochs": epochs,
                "total_steps": epochs * spe,
                "best_ret_mean": _finite_or_nan(done.get("best_ret_mean")) if done else math.nan,
                "base_algo": cfg["algo"],
                "gamma": float(cfg.get("gamma", math.nan)),
                "trainer": trainer_of(meta),
                "cpu": cpu_of(meta),
            }
        )
    df = pd.DataFrame(rows, columns=RUN_COLUMNS)
    return order_rows(filter_runs(df, envs, algos))


COMPUTE_COLUMNS = ["env_id", "algo", "runs", "steps", "train_hours", "eval_hours", "sps_median"]


def compute_table(results: str | os.PathLike) -> pd.DataFrame:
    """Compute spent on the finished runs, per (env, algorithm) (:data:`COMPUTE_COLUMNS`).

    ``train_hours``: the summed training wall time of the runs (the last ``time`` of each
    ``progress.csv``, which counts resumed parts and not the pauses, divided among the seeds
    of a seed group that shared it); ``sps_median``: the median
    over runs of steps / training wall time; ``eval_hours``: the evaluation wall time the sweep
    manifest recorded (NaN where it has none). Wall times overlap when jobs ran in parallel.
    """
    results = Path(results)
    runs = list_runs(results)
    runs = runs[runs["done"]]
    if runs.empty:
        return pd.DataFrame(columns=COMPUTE_COLUMNS)
    eval_s = {
        e.get("run_dir"): e.get("eval_seconds")
        for e in runfolder.read_manifest(results).get("jobs", [])
        if e.get("eval_seconds") is not None
    }
    from paper_repro.runfolder import seeds_sharing_clock

    progress = load_progress(results, finished_only=True)
    wall = (
        progress.groupby("run_dir")["time"].last() if "time" in progress else pd.Series(dtype=float)
    )
    # A seed group's runs share one clock: each is charged its share, as in the manifest.
    wall = wall / [seeds_sharing_clock(results / rd) for rd in wall.index]
    rows = [
        {
            "env_id": r.env_id,
            "algo": r.algo,
            "steps": int(r.total_steps),
            "train_s": float(wall.get(r.run_dir, math.nan)),
            "eval_s": eval_s.get(r.run_dir, math.nan),
        }
        for r in runs.itertuples()
    ]
    df = pd.DataFrame(rows)
    df["sps"] = df["steps"] / df["train_s"]
    out = (
        df.groupby(["env_id", "algo"], sort=False)
        .agg(
            runs=("steps", "size"),
            steps=("steps", "sum"),
            train_hours=("train_s", lambda x: x.sum() / 3600.0),
            eval_hours=("eval_s", lambda x: x.sum(min_count=1) / 3600.0),
            sps_median=("sps", "median"),
        )
        .reset_index()
    )
    return order_rows(out)[COMPUTE_COLUMNS]


def order_rows(df: pd.DataFrame, extra: Sequence[str] = ()) -> pd.DataFrame:
    """Sort by env (paper order), algorithm (paper order), seed, then ``extra``."""
    if df.empty:
        return df.reset_index(drop=True)
    key = pd.DataFrame(
        {
            "_e": [env_sort_key(e) for e in df["env_id"]],
            "_a": [algo_sort_key(a) for a in df["algo"]],
        },
        index=df.index,
    )
    tmp = pd.concat([df, key], axis=1)
    cols = ["_e", "_a", *(["seed"] if "seed" in df else []), *extra]
    return tmp.sort_values(cols, kind="stable").drop(columns=["_e", "_a"]).reset_index(drop=True)


def load_progress(
    results: str | os.PathLike,
    envs: Sequence[str] | None = None,
    algos: Sequence[str] | None = None,
    finished_only: bool = False,
) -> pd.DataFrame:
    """Every run's ``progress.csv``, stacked: ``algo, env_id, seed, run_dir`` + its columns.

    Empty cells (an epoch without a complete episode) are NaN. ``finished_only`` keeps the runs
    with ``done.json``; otherwise unfinished runs contribute the epochs they have.
    """
    results = Path(results)
    runs = list_runs(results, envs, algos)
    if finished_only:
        runs = runs[runs["done"]]
    frames = []
    for r in runs.itertuples():
        p = results / r.run_dir / runfolder.PROGRESS
        if not p.is_file():
            continue
        prog = read_run_progress(p, r.epochs if r.done else None, r.base_algo)
        if prog.empty:
            continue
        prog.insert(0, "run_dir", r.run_dir)
        prog.insert(0, "seed", r.seed)
        prog.insert(0, "env_id", r.env_id)
        prog.insert(0, "algo", r.algo)
        frames.append(prog)
    if not frames:
        return pd.DataFrame(columns=["algo", "env_id", "seed", "run_dir", "epoch", "total_steps"])
    return order_rows(pd.concat(frames, ignore_index=True), extra=["epoch"])


def final_return(ret: pd.Series, final_fraction: float = FINAL_FRACTION) -> float:
    """The mean of a run's epoch returns ``ret`` over its last ``max(1, ceil(final_fraction *
    epochs))`` epochs (NaN epochs skipped; NaN for a run without epochs)."""
    if not len(ret):
        return math.nan
    return float(ret.tail(max(1, math.ceil(final_fraction * len(ret)))).mean())


def best_smoothed_return(ret: pd.Series, window: int = SMOOTH_EPOCHS) -> float:
    """The largest mean of ``window`` consecutive epoch returns (NaN epochs skipped; the mean
    of every epoch for a run shorter than ``window``; NaN without epochs).

    The paper's best-policy return is the largest single epoch's mean of about 4 episodes: a
    maximum of hundreds of noisy values, which favours runs whose returns swing. Averaging 10
    epochs first (about 40 episodes) keeps "the best the run reached" without that bias."""
    v = pd.to_numeric(ret, errors="coerce").dropna()
    if v.empty:
        return math.nan
    return float(v.rolling(min(int(window), len(v))).mean().max())


def load_best(
    results: str | os.PathLike,
    envs: Sequence[str] | None = None,
    algos: Sequence[str] | None = None,
    final_fraction: float = FINAL_FRACTION,
) -> pd.DataFrame:
    """Per finished run: its best-policy return and its final return.

    Columns ``algo, env_id, seed, run_dir, best_ret_mean, best_epoch, best_ret_smooth,
    final_ret, epochs, total_steps``. ``best_ret_mean`` is ``done.json``'s (the maximum over
    epochs of the epoch's training-batch mean return, SpinningUp's best-policy metric, the
    paper's Table 1 quantity); ``best_epoch`` is the first epoch attaining it in
    ``progress.csv``; ``best_ret_smooth`` the best 10-epoch running mean of the same returns
    (:func:`best_smoothed_return`: the stable measure); ``final_ret`` is the mean
    ``ret_mean`` over the last ``max(1, ceil(final_fraction * epochs))`` epochs (NaN epochs
    skipped). Unfinished runs are left out.
    """
    results = Path(results)
    runs = list_runs(results, envs, algos)
    runs = runs[runs["done"]]
    rows = []
    for r in runs.itertuples():
        p = results / r.run_dir / runfolder.PROGRESS
        if not p.is_file():
            raise CorruptFile(p, "missing from a finished run", runfolder.RUN_FILE_FIX)
        prog = read_run_progress(p, r.epochs, r.base_algo)
        ret = pd.to_numeric(prog["ret_mean"], errors="coerce")
        best_epoch = (
            int(prog["epoch"].iloc[int(np.nanargmax(ret.to_numpy()))]) if ret.notna().any() else -1
        )
        rows.append(
            {
                "algo": r.algo,
                "env_id": r.env_id,
                "seed": r.seed,
                "run_dir": r.run_dir,
                "best_ret_mean": r.best_ret_mean,
                "best_epoch": best_epoch,
                "best_ret_smooth": best_smoothed_return(ret),
                "final_ret": final_return(ret, final_fraction),
                "epochs": len(prog),
                "total_steps": int(prog["total_steps"].max()) if len(prog) else 0,
            }
        )
    cols = [
        "algo",
        "env_id",
        "seed",
        "run_dir",
        "best_ret_mean",
        "best_epoch",
        "best_ret_smooth",
        "final_ret",
        "epochs",
        "total_steps",
    ]
    return order_rows(pd.DataFrame(rows, columns=cols))


def _pick_policy(df: pd.DataFrame, policy: str | None, what: str) -> pd.DataFrame:
    if policy is None or df.empty:
        return df
    have = sorted(df["policy"].unique())
    if policy not in have:
        raise ValueError(f"{what} has no rows for policy {policy!r}; it has {have}")
    return df[df["policy"] == policy].reset_index(drop=True)


def available_disturbances(results: str | os.PathLike) -> list[str]:
    """Disturbances with a merged table ``<results>/eval/<disturbance>.csv``."""
    from paper_repro.disturbances import names

    have = {p.stem for p in (Path(results) / "eval").glob("*.csv")}
    return [d for d in names() if d in have] + sorted(have - set(names()))


def read_merged_table(results: str | os.PathLike, name: str, kind: str = "eval") -> pd.DataFrame:
    """A merged table of a results folder (``eval/<disturbance>.csv``, or ``risk.csv`` with
    ``kind="risk"``), checked as the per-run tables are: columns, complete last line, every
    required field, integer columns (:func:`paper_repro.evaluate.read_eval_table`); then against
    the runs it merges: every run the manifest counts as evaluated has rows, and a run whose own
    table is there (``<run>/eval/<name>.<policy>.csv``) has exactly its rows, value for value.
    A cut or edited table raises :class:`~paper_repro.io.CorruptFile` naming it and the command
    that rebuilds it (the sweep merges the per-run tables again)."""
    from paper_repro.evaluate import read_eval_table

    results = Path(results)
    path = results / ("risk.csv" if kind == "risk" else f"eval/{name}.csv")
    fix = (
        f"rebuild it with `paper-repro sweep --profile {profile_name(results, results.name)}`"
        " (it merges the runs' own tables again)"
    )
    try:
        df = read_eval_table(path, kind)
    except CorruptFile as err:
        raise CorruptFile(path, err.problem, fix) from None
    evaluated = [
        j["run_dir"]
        for j in runfolder.read_manifest(results).get("jobs", [])
        if j["state"] == "evaluated"
    ]
    groups = df.groupby("run_dir", sort=False).groups if len(df) else {}
    last = df["run_dir"].iloc[-1] if len(df) else None
    for run_dir in evaluated:
        if run_dir not in groups:
            raise CorruptFile(
                path, f"no rows for {run_dir}, which the manifest counts as evaluated", fix
            )
        part = df.loc[groups[run_dir]]
        for policy, rows in part.groupby("policy", sort=False):
            own = results / run_dir / "eval" / f"{name}.{policy}.csv"
            if not own.is_file():
                continue
            # Counting lines is enough to see rows cut off; the values of the last run, where a
            # cut file ends, are compared exactly (the merged rows carry the cell's label and
            # the folder relative to these results, the run's own table its own).
            if own.read_bytes().count(b"\n") - 1 != len(rows):
                raise CorruptFile(
                    path, f"its rows of {run_dir} are not that run's own table's", fix
                )
            if run_dir == last:
                mine = read_eval_table(own, kind)
                cols = [c for c in mine.columns if c not in ("algo", "run_dir")]
                if not np.array_equal(
                    mine[cols].to_numpy(dtype=str), rows[cols].to_numpy(dtype=str)
                ):
                    raise CorruptFile(
                        path, f"its rows of {run_dir} differ from that run's own table", fix
                    )
    return df


def load_eval(
    results: str | os.PathLike,
    disturbance: str,
    envs: Sequence[str] | None = None,
    algos: Sequence[str] | None = None,
    policy: str | None = "final",
) -> pd.DataFrame:
    """The merged evaluation table ``<results>/eval/<disturbance>.csv`` (evaluate.COLUMNS),
    checked (:func:`read_merged_table`).

    One row per (run, policy, level), ``ret_mean`` the mean return over its episodes. An empty
    frame (with the columns) if the sweep made no such table. ``policy`` selects the evaluated
    policy ("final", "best"; None keeps both).
    """
    from paper_repro.evaluate import COLUMNS

    p = Path(results) / "eval" / f"{disturbance}.csv"
    if not p.is_file():
        return pd.DataFrame(columns=COLUMNS)
    df = read_merged_table(results, disturbance)
    df = _pick_policy(df, policy, p.name)
    return order_rows(filter_runs(df, envs, algos), extra=["level"])


def load_risk(
    results: str | os.PathLike,
    envs: Sequence[str] | None = None,
    algos: Sequence[str] | None = None,
    policy: str | None = "final",
) -> pd.DataFrame:
    """``<results>/risk.csv``: per run ``ret_mean``, ``ret_cvar`` (-CVaR of -return, the mean of
    the worst 10 % at alpha 0.9) and the two VFR estimates, checked (:func:`read_merged_table`).
    Empty (with columns) if absent."""
    from paper_repro.evaluate import RISK_COLUMNS

    p = Path(results) / "risk.csv"
    if not p.is_file():
        return pd.DataFrame(columns=RISK_COLUMNS)
    df = _pick_policy(read_merged_table(results, "risk", "risk"), policy, p.name)
    return order_rows(filter_runs(df, envs, algos))
