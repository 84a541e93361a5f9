"""The dose of the authors' CVaR term, and the response to it (profiles dose-pilot, dose-hopper).

The *dose* of a ``cppo-code`` run is how much its CVaR penalty acts: the share of steps whose
advantage the penalty lowers. Two readings: over training, the mean share over the last 10 % of
its epochs (progress.csv's ``penalised_frac``; :func:`training_dose`, the studies' dose), and on
its final policy, from fresh epochs of the final actor and critic with the run's last nu and
lambda (:func:`run_dose`, :func:`paper_repro.evaluate.penalty_activity`), which also gives how
large the penalty is against the advantages' spread and how many penalised steps are held at
the cap (the only reading for runs trained before the column). A run without the term (PPO) has
dose 0. The pilot picks the settings that give the study its dose levels (:func:`pick_doses`);
the study asks whether the robustness drop falls as the dose rises (:func:`dose_response`).
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from paper_repro import runfolder
from paper_repro.analysis.results import final_return, list_runs, read_run_progress
from paper_repro.io import read_json, read_table, write_table_atomic

# What a pilot run's config says of its dose knobs (the authors' own: docs/sources.md).
KNOBS = ("nu_delay", "cvar_clip_ratio", "delay", "beta", "gamma")

PILOT_COLUMNS = [
    "algo", "seed", *KNOBS, "final_ret", "penalised", "capped", "penalty_over_std",
    "penalised_frac_train", "penalised_frac_last", "nu_last", "lam_last",
]  # fmt: skip


def run_dose(run_dir: str | os.PathLike, epochs: int = 5, seed: int = 0) -> dict[str, Any]:
    """The dose of one finished ``cppo-code`` run (module notes): ``penalised`` (share of steps
    penalised), ``capped`` (share of those at the cap), ``penalty_over_std`` (mean penalty over
    the advantages' std), from ``epochs`` fresh epochs of its final policy."""
    from paper_repro.evaluate import penalty_activity

    act = penalty_activity(run_dir, epochs=epochs, seed=seed)
    ratio = act["penalty_mean"] / act["advantage_std"] if act["advantage_std"] else math.nan
    return {
        "penalised": act["penalised"],
        "capped": act["capped"],
        "penalty_over_std": ratio if act["penalised"] > 0 else 0.0,
    }


DOSE_COLUMNS = ["algo", "env_id", "seed", "run_dir", "dose", "capped", "penalty_over_std"]


def dose_table(results: str | os.PathLike, epochs: int = 5, progress: bool = False) -> pd.DataFrame:
    """The dose of every finished run of a results folder (:data:`DOSE_COLUMNS`): ``dose`` is
    :func:`run_dose`'s ``penalised`` for runs of an algorithm with the authors' per-step
    penalty, 0 for every other run (no CVaR term); ``capped`` and ``penalty_over_std`` NaN
    there."""
    from paper_repro.algos import PENALTY_ALGOS

    results = Path(results)
    runs = list_runs(results)
    runs = runs[runs["done"]]
    rows = []
    for r in runs.itertuples():
        if r.base_algo in PENALTY_ALGOS:
            d = run_dose(results / r.run_dir, epochs=epochs)
            vals = {
                "dose": d["penalised"],
                "capped": d["capped"],
                "penalty_over_std": d["penalty_over_std"],
            }
        else:
            vals = {"dose": 0.0, "capped": math.nan, "penalty_over_std": math.nan}
        rows.append(
            {"algo": r.algo, "env_id": r.env_id, "seed": r.seed, "run_dir": r.run_dir, **vals}
        )
        if progress:
            print(f"dose of {r.run_dir}: {vals['dose']:.4f}", flush=True)
    return pd.DataFrame(rows, columns=DOSE_COLUMNS)


DOSE_FILE = "dose.csv"  # <results>/dose.csv: every finished run's dose (paper-repro dose)
DOSE_FILE_COLUMNS = [*DOSE_COLUMNS, "epochs", "policy_sha256"]


def _policy_hash(run_dir: Path) -> str:
    import hashlib

    return hashlib.sha256((run_dir / runfolder.POLICY_FINAL).read_bytes()).hexdigest()[:16]


def write_dose_table(
    results: str | os.PathLike, epochs: int = 5, progress: bool = True
) -> pd.DataFrame:
    """``<results>/dose.csv``: :func:`dose_table`'s rows with the epochs used and a hash of each
    run's final policy. Resumable: a row is kept while its run's final policy and the epochs are
    unchanged, recomputed otherwise (a retrained folder never keeps an old row); written
    atomically, runs in the order of :func:`list_runs`."""
    from paper_repro.algos import PENALTY_ALGOS

    results = Path(results)
    path = results / DOSE_FILE
    old = read_table(path) if path.is_file() else pd.DataFrame(columns=DOSE_FILE_COLUMNS)
    kept = {(r.run_dir, r.policy_sha256, int(r.epochs)): r for r in old.itertuples(index=False)}
    runs = list_runs(results)
    rows = []
    for r in runs[runs["done"]].itertuples():
        digest = _policy_hash(results / r.run_dir)
        hit = kept.get((r.run_dir, digest, int(epochs)))
        if hit is not None:
            rows.append(hit._asdict())
            continue
        if r.base_algo in PENALTY_ALGOS:
            d = run_dose(results / r.run_dir, epochs=epochs)
            vals = {"dose": d["penalised"], "capped": d["capped"]}
            vals["penalty_over_std"] = d["penalty_over_std"]
        else:
            vals = {"dose": 0.0, "capped": math.nan, "penalty_over_std": math.nan}
        rows.append(
            {"algo": r.algo, "env_id": r.env_id, "seed": r.seed, "run_dir": r.run_dir, **vals,
             "epochs": int(epochs), "policy_sha256": digest}
        )  # fmt: skip
        if progress:
            print(f"{r.run_dir}: dose {vals['dose']:.4f}", flush=True)
        write_table_atomic(path, pd.DataFrame(rows, columns=DOSE_FILE_COLUMNS))  # resumable
    out = pd.DataFrame(rows, columns=DOSE_FILE_COLUMNS)
    write_table_atomic(path, out)
    return out


def load_dose(results: str | os.PathLike) -> pd.DataFrame:
    """``<results>/dose.csv`` (:func:`write_dose_table`), checked against the folder's finished
    runs: FileNotFoundError or ValueError naming the file and the command that (re)makes it when
    it is missing, or a run is missing from it or its final policy changed since."""
    results = Path(results)
    path = results / DOSE_FILE
    fix = f"make it with `paper-repro dose {results}`"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no dose table; {fix}")
    table = read_table(path)
    missing = sorted(set(list_runs(results).query("done")["run_dir"]) - set(table["run_dir"]))
    if missing:
        raise ValueError(f"{path} lacks {len(missing)} finished run(s), e.g. {missing[0]}; {fix}")
    stale = [
        r.run_dir
        for r in table.itertuples()
        if (results / r.run_dir / runfolder.POLICY_FINAL).is_file()
        and _policy_hash(results / r.run_dir) != r.policy_sha256
    ]
    if stale:
        raise ValueError(f"{path}: the final policy of {stale[0]} changed since its row; {fix}")
    return table[DOSE_COLUMNS]


def dose_activity(results: str | os.PathLike) -> pd.DataFrame:
    """:func:`load_dose`'s rows of the runs whose algorithm has the authors' penalty (the others
    have dose 0 by construction)."""
    from paper_repro.algos import PENALTY_ALGOS

    table = load_dose(results)
    runs = list_runs(results)[["run_dir", "base_algo"]]
    table = table.merge(runs, on="run_dir")
    return table[table["base_algo"].isin(PENALTY_ALGOS)].drop(columns="base_algo")


ACTIVITY_COLUMNS = [
    "cell",
    "runs",
    "steps penalised",
    "none penalised",
    "at the cap",
    "penalty / advantage std",
]


def dose_activity_table(activity: pd.DataFrame) -> pd.DataFrame:
    """Per cell of :func:`dose_activity`'s rows: the range over its runs of the share of steps
    penalised (and its median), how many runs had none, the median share of penalised steps at
    the cap, and the range of the penalty's mean over the advantages' std."""

    def rng(v: pd.Series, fmt: str) -> str:
        v = v.dropna()
        return "" if v.empty else f"{v.min():{fmt}}-{v.max():{fmt}}"

    rows = []
    for cell, g in activity.groupby("algo", sort=False):
        rows.append(
            {
                "cell": cell,
                "runs": len(g),
                "steps penalised": f"{rng(g['dose'], '.2%')} (median {g['dose'].median():.2%})",
                "none penalised": int((g["dose"] == 0).sum()),
                "at the cap": "" if g["capped"].dropna().empty else f"{g['capped'].median():.0%}",
                "penalty / advantage std": rng(g["penalty_over_std"][g["dose"] > 0], ".2f"),
            }
        )
    return pd.DataFrame(rows, columns=ACTIVITY_COLUMNS)


def pilot_table(
    results: str | os.PathLike, epochs: int = 5, final_fraction: float = 0.1
) -> pd.DataFrame:
    """One row per finished run of a pilot's results folder (:data:`PILOT_COLUMNS`): its knobs
    (from ``config.json``), final return, dose on the final policy (:func:`run_dose`), the share
    of steps penalised over all of training and over its last ``final_fraction`` of epochs
    (progress.csv's ``penalised_frac``), and its last nu and lambda."""
    results = Path(results)
    runs = list_runs(results)
    rows = []
    for r in runs[runs["done"]].itertuples():
        cfg = read_json(results / r.run_dir / runfolder.CONFIG)
        prog = read_run_progress(results / r.run_dir / runfolder.PROGRESS, r.epochs, r.base_algo)
        frac = pd.to_numeric(prog.get("penalised_frac"), errors="coerce")
        last = max(1, math.ceil(final_fraction * len(prog)))
        rows.append(
            {
                "algo": r.algo,
                "seed": r.seed,
                **{k: float(cfg[k]) for k in KNOBS},
                "final_ret": final_return(pd.to_numeric(prog["ret_mean"], errors="coerce")),
                **run_dose(results / r.run_dir, epochs=epochs),
                "penalised_frac_train": float(frac.mean()),
                "penalised_frac_last": float(frac.tail(last).mean()),
                "nu_last": float(prog["nu"].iloc[-1]),
                "lam_last": float(prog["lam"].iloc[-1]),
            }
        )
    return pd.DataFrame(rows, columns=PILOT_COLUMNS)


def pilot_summary(table: pd.DataFrame) -> pd.DataFrame:
    """Per setting (``algo``) of :func:`pilot_table`: its knobs, the number of seeds, and the
    median over seeds of every measured column, ordered by nu_delay."""
    if table.empty:
        return pd.DataFrame(columns=["algo", *KNOBS, "seeds", *PILOT_COLUMNS[2 + len(KNOBS) :]])
    measured = PILOT_COLUMNS[2 + len(KNOBS) :]
    out = table.groupby("algo", sort=False).agg(
        **{k: (k, "first") for k in KNOBS},
        seeds=("seed", "size"),
        **{m: (m, "median") for m in measured},
    )
    return out.reset_index().sort_values(list(KNOBS[:3])).reset_index(drop=True)


DOSE_TARGETS = (0.02, 0.10, 0.30)  # shares of penalised steps the study's three levels aim at
SHARE_FLOOR = 1e-4  # a share of 0 counts as this on the log scale (never nearest to a target)
PICK_MEASURE = "penalised_frac_last"  # the pilot's dose: the share over its last 10 % of epochs


def pick_doses(
    summary: pd.DataFrame, targets: Sequence[float] = DOSE_TARGETS, measure: str = PICK_MEASURE
) -> pd.DataFrame:
    """The pilot's rule: one setting per target share, the settings rising with nu_delay as the
    targets rise (the study's levels are ordered), chosen to minimise the summed distance on a
    log scale between each target and its setting's median ``measure`` (by default the share of
    steps penalised over the last 10 % of training epochs); ties to the smaller nu_delays.
    Columns ``target, algo, <measure>, distance`` plus the knobs."""
    from itertools import combinations

    if summary.empty:
        raise ValueError("the pilot has no finished runs to pick from")
    targets = sorted(targets)
    if len(summary) < len(targets):
        raise ValueError(f"the pilot has fewer settings than targets ({len(targets)})")
    ordered = summary.sort_values("nu_delay", kind="stable").reset_index(drop=True)
    logs = np.log(np.maximum(ordered[measure].to_numpy(float), SHARE_FLOOR))
    goal = np.log(np.asarray(targets, float))
    best = min(
        combinations(range(len(ordered)), len(targets)),
        key=lambda idx: (float(np.abs(logs[list(idx)] - goal).sum()), idx),
    )
    out = ordered.iloc[list(best)].copy()
    out.insert(0, "target", targets)
    out["distance"] = np.abs(logs[list(best)] - goal)
    cols = ["target", "algo", measure, "distance", *KNOBS]
    return out[cols + [c for c in out.columns if c not in cols]].reset_index(drop=True)


def training_dose(results: str | os.PathLike, final_fraction: float = 0.1) -> pd.DataFrame:
    """The dose of every finished run over training: the mean of progress.csv's
    ``penalised_frac`` (the share of an epoch's steps whose advantage the penalty lowered) over
    the last ``final_fraction`` of its epochs; 0 for a run of an algorithm without the
    penalty, NaN for a run trained before the column was logged. Columns of
    :data:`DOSE_COLUMNS` (``capped`` and ``penalty_over_std`` NaN: they need fresh epochs,
    :func:`run_dose`)."""
    from paper_repro.algos import PENALTY_ALGOS

    results = Path(results)
    runs = list_runs(results)
    rows = []
    for r in runs[runs["done"]].itertuples():
        dose = 0.0
        if r.base_algo in PENALTY_ALGOS:
            prog = read_run_progress(
                results / r.run_dir / runfolder.PROGRESS, r.epochs, r.base_algo
            )
            last = max(1, math.ceil(final_fraction * len(prog)))
            dose = math.nan  # trained before penalised_frac was logged
            if "penalised_frac" in prog:
                frac = pd.to_numeric(prog["penalised_frac"], errors="coerce")
                dose = float(frac.tail(last).mean())
        rows.append(
            {"algo": r.algo, "env_id": r.env_id, "seed": r.seed, "run_dir": r.run_dir,
             "dose": dose, "capped": math.nan, "penalty_over_std": math.nan}
        )  # fmt: skip
    return pd.DataFrame(rows, columns=DOSE_COLUMNS)


# -- the dose-response study ---------------------------------------------------------------------
# The drop measure of the primary: the drop under each of the four 100-level grids of the
# authors' protocol over the run's undisturbed return (rel_drop of robustness_table), averaged.
PRIMARY_DISTURBANCES = ("mass", "mass-authors", "noise", "fgsm")


def _over_grids(
    robust: pd.DataFrame, disturbances: Sequence[str], **measures: tuple[str, str]
) -> pd.DataFrame:
    """Per run, each of ``measures`` (name -> (column, "mean")) aggregated over the rows of
    ``disturbances``; runs missing one of them are left out. Columns ``algo, env_id, seed,
    run_dir`` and the measures' names."""
    cols = ["algo", "env_id", "seed", "run_dir", *measures]
    sub = robust[robust["disturbance"].isin(disturbances)] if not robust.empty else robust
    if sub.empty:
        return pd.DataFrame(columns=cols)
    g = sub.groupby(["algo", "env_id", "seed", "run_dir"], sort=False)
    out = g.agg(**measures, n=("disturbance", "nunique")).reset_index()
    return out[out["n"] == len(disturbances)][cols].reset_index(drop=True)


def normalised_drop(
    robust: pd.DataFrame, disturbances: Sequence[str] = PRIMARY_DISTURBANCES
) -> pd.DataFrame:
    """Per run: the mean of ``rel_drop`` (drop over the undisturbed return) over
    ``disturbances`` (:func:`paper_repro.analysis.tables.robustness_table` rows). Runs missing
    one of them are left out. Columns ``algo, env_id, seed, run_dir, norm_drop``."""
    return _over_grids(robust, disturbances, norm_drop=("rel_drop", "mean"))


def run_returns(
    robust: pd.DataFrame, disturbances: Sequence[str] = PRIMARY_DISTURBANCES
) -> pd.DataFrame:
    """Per run, the two returns the normalised drop is made of: ``ret_undisturbed`` (the
    undisturbed return the drops are taken from) and ``ret_disturbed`` (the mean over
    ``disturbances`` of the mean return over a grid's disturbed levels). Runs missing one of
    them are left out. Columns ``algo, env_id, seed, run_dir, ret_undisturbed, ret_disturbed``."""
    return _over_grids(
        robust,
        disturbances,
        ret_undisturbed=("ret_undisturbed", "mean"),
        ret_disturbed=("ret_disturbed", "mean"),
    )


def dose_response(
    values: pd.DataFrame, levels: Mapping[str, int], value: str, n_perm: int = 100_000
) -> dict[str, Any]:
    """The trend of ``value`` over the ordered dose levels (``levels``: cell -> rank, 0 the zero
    dose): the two-sided Jonckheere-Terpstra permutation test over runs, the Spearman rho of the
    runs' values against their level, and the groups' sizes and IQMs in level order."""
    from scipy import stats as st

    from paper_repro.analysis.stats import iqm, jonckheere_terpstra_p

    order = sorted(levels, key=levels.get)
    groups = [
        pd.to_numeric(values.loc[values["algo"] == c, value], errors="coerce").dropna().to_numpy()
        for c in order
    ]
    kept = [(c, g) for c, g in zip(order, groups, strict=True) if g.size]
    if len(kept) < 2:
        return {"cells": [c for c, _ in kept], "p": math.nan, "rho": math.nan, "n": []}
    x = np.concatenate([np.full(g.size, levels[c]) for c, g in kept])
    y = np.concatenate([g for _, g in kept])
    return {
        "cells": [c for c, _ in kept],
        "n": [int(g.size) for _, g in kept],
        "iqm": [float(iqm(g)) for _, g in kept],
        "p": jonckheere_terpstra_p([g for _, g in kept], n_perm=n_perm),
        "rho": float(st.spearmanr(x, y).statistic),
    }


DECOMPOSITION_COLUMNS = ["measure", "runs", "iqm_by_level", "p", "rho"]


def drop_decomposition(
    robust: pd.DataFrame, cells: Sequence[str], n_perm: int = 100_000
) -> pd.DataFrame:
    """Which of its two returns a trend of the normalised drop comes from (exploratory): the
    trend over the ordered ``cells`` (:func:`dose_response`) of the undisturbed return and of
    the disturbed one (:func:`run_returns`), and Spearman's rho across runs of the normalised
    drop against the undisturbed return, with its permutation p
    (:func:`paper_repro.analysis.stats.spearman_permutation_p`). Rows
    :data:`DECOMPOSITION_COLUMNS`; ``iqm_by_level`` lists the IQMs in level order."""
    from scipy import stats as st

    from paper_repro.analysis.stats import spearman_permutation_p

    ranks = {c: i for i, c in enumerate(cells)}
    returns = run_returns(robust)
    returns = returns[returns["algo"].isin(cells)]
    rows = []
    for col in ("ret_undisturbed", "ret_disturbed"):
        t = dose_response(returns, ranks, col, n_perm=n_perm)
        rows.append(
            {"measure": f"trend of {col}", "runs": int(sum(t["n"])),
             "iqm_by_level": ", ".join(f"{v:.4g}" for v in t.get("iqm", [])),
             "p": t["p"], "rho": t["rho"]}
        )  # fmt: skip
    both = returns.merge(normalised_drop(robust)[["run_dir", "norm_drop"]], on="run_dir")
    x, y = both["ret_undisturbed"].to_numpy(float), both["norm_drop"].to_numpy(float)
    rho = float(st.spearmanr(x, y).statistic) if len(both) > 2 else math.nan
    rows.append(
        {"measure": "rho of norm_drop against ret_undisturbed, across runs", "runs": len(both),
         "iqm_by_level": "", "p": spearman_permutation_p(x, y, n_perm=n_perm), "rho": rho}
    )  # fmt: skip
    return pd.DataFrame(rows, columns=DECOMPOSITION_COLUMNS)


def per_run_table(
    frames: Mapping[str, pd.DataFrame], cells: Sequence[str], disturbances: Sequence[str]
) -> pd.DataFrame:
    """One row per run of ``cells``: its dose, final return, normalised drop, drop under each
    of ``disturbances`` (``drop:<name>``), VFRs and -CVaR, from the frames of
    :func:`paper_repro.analysis.planned.planned_claims` (``best``, ``robust``, ``risk``,
    ``norm_drop``, ``dose``)."""
    out = frames["dose"][["run_dir", "dose"]].merge(
        frames["best"][["run_dir", "algo", "seed", "final_ret"]], on="run_dir"
    )
    out = out.merge(frames["norm_drop"][["run_dir", "norm_drop"]], on="run_dir", how="left")
    rob = frames["robust"]
    if not rob.empty:
        wide = rob[rob["disturbance"].isin(disturbances)].pivot_table(
            index="run_dir", columns="disturbance", values="drop", aggfunc="first"
        )
        out = out.merge(wide.add_prefix("drop:").reset_index(), on="run_dir", how="left")
    risk = frames["risk"]
    cols = [c for c in ("vfr_mc_099", "vfr_critic", "ret_cvar") if c in risk]
    out = out.merge(risk[["run_dir", *cols]], on="run_dir", how="left")
    out = out[out["algo"].isin(cells)]
    order = {c: i for i, c in enumerate(cells)}
    return out.sort_values(["algo", "seed"], key=lambda s: s.map(order) if s.name == "algo" else s)


def level_summary(
    per_run: pd.DataFrame, cells: Sequence[str], value: str, n_boot: int = 10_000
) -> pd.DataFrame:
    """Per dose level (cell, in order): its runs, the median dose, the IQM of ``value`` with its
    95 % bootstrap interval. Levels without a finite value are left out."""
    from paper_repro.analysis.stats import iqm_ci

    rows = []
    for rank, cell in enumerate(cells):
        sub = per_run[per_run["algo"] == cell].dropna(subset=[value])
        if sub.empty:
            continue
        iv = iqm_ci(sub[value].to_numpy(float), n_boot=n_boot)
        rows.append(
            {"level": rank, "algo": cell, "runs": len(sub), "dose": float(sub["dose"].median()),
             "iqm": iv.point, "iqm_lo": iv.lo, "iqm_hi": iv.hi}
        )  # fmt: skip
    return pd.DataFrame(rows, columns=["level", "algo", "runs", "dose", "iqm", "iqm_lo", "iqm_hi"])


DOSE_CURVE_COLUMNS = ["algo", "env_id", "total_steps", "median", "lo", "hi", "n"]


def dose_over_training(progress: pd.DataFrame, window: int = 25) -> pd.DataFrame:
    """The penalised share over training, per cell: each run's trailing mean of
    ``penalised_frac`` over ``window`` epochs (share of an epoch's steps, 0-1), then per
    (algo, env_id, total_steps) the median, min (``lo``) and max (``hi``) over runs and their
    count ``n``. ``progress``: :func:`paper_repro.analysis.results.load_progress`'s stacked
    frame; runs without the column (algorithms without the penalty) are left out."""
    if "penalised_frac" not in progress or progress.empty:
        return pd.DataFrame(columns=DOSE_CURVE_COLUMNS)
    df = progress.dropna(subset=["penalised_frac"]).sort_values(["run_dir", "total_steps"])
    df = df.assign(
        share=df.groupby("run_dir")["penalised_frac"].transform(
            lambda s: s.rolling(window, min_periods=1).mean()
        )
    )
    g = df.groupby(["algo", "env_id", "total_steps"], sort=False)["share"]
    out = pd.DataFrame(
        {"median": g.median(), "lo": g.min(), "hi": g.max(), "n": g.count().astype(int)}
    ).reset_index()
    return out[DOSE_CURVE_COLUMNS]


def dose_by_phase(progress: pd.DataFrame, phases: int = 3) -> pd.DataFrame:
    """The penalised share in each of ``phases`` equal parts of training, per cell: each run's
    mean ``penalised_frac`` over the epochs of a part, then the median over runs (columns
    ``algo, env_id, runs`` and one per part, ``part 1/3`` ...). Runs without the column are left
    out."""
    cols = [f"part {k + 1}/{phases}" for k in range(phases)]
    if "penalised_frac" not in progress or progress.empty:
        return pd.DataFrame(columns=["algo", "env_id", "runs", *cols])
    rows = []
    df = progress.dropna(subset=["penalised_frac"])
    for (algo, env), cell in df.groupby(["algo", "env_id"], sort=False):
        per_run = []
        for _, run in cell.sort_values("total_steps").groupby("run_dir"):
            parts = np.array_split(run["penalised_frac"].to_numpy(float), phases)
            per_run.append([float(p.mean()) for p in parts])
        med = np.median(np.asarray(per_run), axis=0)
        rows.append(
            {"algo": algo, "env_id": env, "runs": len(per_run), **dict(zip(cols, med, strict=True))}
        )
    return pd.DataFrame(rows, columns=["algo", "env_id", "runs", *cols])


def _points(x: float) -> str:
    """A difference in points of the return, signed; one decimal below one point."""
    return f"{x:+.1f}" if abs(x) < 1 else f"{x:+.0f}"


def trend_in_words(primary: Mapping[str, Any]) -> str:
    """The dose study's primary (a planned ``trend`` row of the normalised drop, as
    :func:`paper_repro.analysis.planned.planned_claims` gives it) in plain words for a reader
    new to the study: the answer with its p; how much of its return a policy at the highest
    dose and one without the CVaR term lost under disturbance (IQMs over runs), with the
    difference's 95 % interval in points of the return; and what its 90 % interval rules out."""
    pts = 100.0  # the drop is a share of the return: say it in points of the return
    effect, lo, hi = (pts * float(primary[k]) for k in ("effect", "effect_lo", "effect_hi"))
    lo90, hi90 = pts * float(primary["effect_lo90"]), pts * float(primary["effect_hi90"])
    margin = pts * float(primary["margin"])
    p = f"p = {float(primary['p_value']):.2g}"
    answer = {
        "holds": f"Yes: more CVaR constraint bought more robustness ({p})",
        "does not hold": f"No: more CVaR constraint bought less robustness, not more ({p})",
    }.get(primary["verdict"], f"Undecided: no significant trend of the drop with the dose ({p})")
    size = (
        f"under disturbance, a policy at the highest dose lost "
        f"{pts * float(primary['iqm_target']):.0f}% of its return and one without the CVaR term "
        f"{pts * float(primary['iqm_baseline']):.0f}% (IQMs over runs; the difference "
        f"{_points(effect)} points, 95% interval {_points(lo)} to {_points(hi)})"
    )
    span = f"90% interval {_points(lo90)} to {_points(hi90)} points"
    if -margin <= lo90 and hi90 <= margin:
        rules = f"the data rule out a difference beyond ±{margin:.0f} points ({span})"
    elif lo90 > 0 or hi90 < 0:
        rules = f"the data rule out a {'smaller' if lo90 > 0 else 'larger'} drop there ({span})"
    else:
        rules = (
            f"the data rule out a smaller drop there by more than {-lo90:.1f} points and a larger"
            f" one by more than {hi90:.1f} ({span})"
        )
    return f"{answer}: {size}; {rules}."
