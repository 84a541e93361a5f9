"""The rows of a study's declared analysis plan (:mod:`paper_repro.plan`, a profile's
``[analysis]``), computed on its runs: one row per planned question in the columns of
:data:`paper_repro.analysis.claims.CLAIM_COLUMNS`, with its family, Holm within each family
(``primary`` uncorrected), and for trend and Spearman rows their rho.

Verdicts, by kind:

* ``compare``: :func:`paper_repro.analysis.claims.compare` (P(better) with its interval and the
  rank test must agree) and its effect and equivalence;
* ``paper``: our runs' mean against the paper's Table 1 mean, std and n by Welch's t-test;
  "does not hold" when they differ at 5 %, else undecided (a non-significant test is not
  evidence of equality);
* ``trend``: the two-sided Jonckheere-Terpstra permutation test over the ordered cells; "holds"
  when p < 0.05 and Spearman's rho of the runs' values against their level has the claimed sign
  (lower is better: falling), "does not hold" when p < 0.05 with the other sign. The row's
  effect is the last cell's against the first's;
* ``spearman``: Spearman's rho of ``x`` against the measure across the runs of the cells, with
  a permutation p (:func:`.stats.spearman_permutation_p`: exact up to 9 runs, else 100,000
  random permutations); "holds" / "does not hold" as for a trend.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd

from paper_repro.analysis.claims import (
    CLAIM_COLUMNS,
    CLAIM_OF_DISTURBANCE,
    CLAIM_TEXT,
    PAPER_EMPHASIS,
    compare,
    correct_families,
    effect_columns,
    run_values,
    welch_against_published,
)
from paper_repro.analysis.results import env_family
from paper_repro.analysis.stats import MIN_SEEDS, N_BOOT, verdict_text
from paper_repro.disturbances import UNDISTURBED
from paper_repro.plan import (
    PRIMARY,
    ROBUSTNESS_MEASURES,
    RUN_MEASURES,
    TRAINING_MEASURES,
    Plan,
    PlannedRow,
)

PLANNED_COLUMNS = [*CLAIM_COLUMNS, "family", "kind", "cells", "x", "rho"]
TREND_PERMUTATIONS = 100_000


def measure_frame(
    frames: Mapping[str, pd.DataFrame], metric: str, disturbance: str
) -> pd.DataFrame:
    """The per-run frame that holds ``metric``: ``frames["best"]`` for the training returns,
    ``frames["robust"]`` (one disturbance) for disturbed returns and drops, else the frame named
    by the measure's source (``norm_drop``, ``risk`` for the risk statistics, ``dose``)."""
    if metric in TRAINING_MEASURES:
        return frames["best"]
    if metric in ROBUSTNESS_MEASURES:
        rob = frames["robust"]
        return rob[rob["disturbance"] == disturbance] if not rob.empty else rob
    key = {"norm_drop": "norm_drop", "dose": "dose"}.get(metric, "risk")
    if key not in frames:
        raise KeyError(f"the plan needs the {key!r} table for {metric}; pass frames[{key!r}]")
    return frames[key]


def _verdict_of_sign(p: float, rho: float, higher: bool, n: int) -> str:
    if n < MIN_SEEDS or not np.isfinite(p) or not np.isfinite(rho):
        return "undecided" if n else "no data"
    if p >= 0.05 or rho == 0:
        return "undecided"
    return "holds" if (rho > 0) == higher else "does not hold"


def _trend_stats(row: PlannedRow, df: pd.DataFrame, n_boot: int) -> dict[str, Any]:
    from paper_repro.analysis.dose import dose_response

    env = row.envs[0]
    sub = df[df["env_id"] == env] if not df.empty else df
    levels = {c: i for i, c in enumerate(row.cells)}
    res = dose_response(sub, levels, row.metric, n_perm=TREND_PERMUTATIONS)
    n = min(res["n"]) if res["n"] else 0
    first, last = row.cells[0], row.cells[-1]
    ends = compare(sub, row.metric, last, first, [env], row.higher_is_better, n_boot)
    out = {**ends, "p_value": res["p"], "test": "Jonckheere-Terpstra (permutation)"}
    out["rho"] = res["rho"]
    out["verdict"] = _verdict_of_sign(res["p"], res["rho"], row.higher_is_better, n)
    out["verdict_text"] = verdict_text(out["verdict"], n)
    return out


def spearman_points(row: PlannedRow, frames: Mapping[str, pd.DataFrame]) -> pd.DataFrame:
    """A Spearman row's points, one per run of its cells on its tasks with both values finite:
    columns ``algo, env_id, seed`` and ``x`` (the row's ``x`` measure) and ``y`` (its metric),
    in the units of those measures."""
    x_df = measure_frame(frames, row.x, row.disturbance if row.x in ROBUSTNESS_MEASURES else "")
    y_df = measure_frame(frames, row.metric, row.disturbance)
    key = ["algo", "env_id", "seed"]
    both = x_df[[*key, row.x]].merge(y_df[[*key, row.metric]], on=key, suffixes=("_x", "_y"))
    both = both[both["algo"].isin(row.cells) & both["env_id"].isin(row.envs)]
    points = both[key].copy()
    points["x"] = pd.to_numeric(both.iloc[:, 3], errors="coerce").to_numpy(float)
    points["y"] = pd.to_numeric(both.iloc[:, 4], errors="coerce").to_numpy(float)
    ok = np.isfinite(points["x"]) & np.isfinite(points["y"])
    return points[ok].reset_index(drop=True)


def _spearman_pairs(
    row: PlannedRow, frames: Mapping[str, pd.DataFrame]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    points = spearman_points(row, frames)
    return (
        points["x"].to_numpy(float),
        points["y"].to_numpy(float),
        points["env_id"].to_numpy(),
    )


def _finite(v: float) -> float | None:
    return v if math.isfinite(v) else None  # None, not NaN: the summary is strict JSON


def pooled_spearman_rows(plan: Plan) -> list[PlannedRow]:
    """The Spearman rows of ``plan`` pooled over several tasks (a per-task row has one)."""
    return [row for row in plan.rows if row.kind == "spearman" and len(row.envs) > 1]


def within_task_spearman(plan: Plan, frames: Mapping[str, pd.DataFrame]) -> list[dict[str, Any]]:
    """For each pooled Spearman row of ``plan``, the same correlation within tasks
    (:func:`paper_repro.analysis.stats.within_strata_spearman`): exploratory, not a planned row,
    it reads the pooled row without what the task sets in both measures (a task whose dynamics
    give a larger dose and a larger drop). One dict per row: ``family``, ``cells``, ``x``,
    ``metric``, ``rho`` and ``p`` (None for too few runs), ``n`` (runs), ``tasks``."""
    from paper_repro.analysis.stats import within_strata_spearman

    out = []
    for row in pooled_spearman_rows(plan):
        xs, ys, tasks = _spearman_pairs(row, frames)
        rho, p = within_strata_spearman(xs, ys, tasks, n_perm=TREND_PERMUTATIONS)
        out.append(
            {
                "family": row.family,
                "cells": ", ".join(row.cells),
                "x": row.x,
                "metric": row.metric,
                "rho": _finite(rho),
                "p": _finite(p),
                "n": int(xs.size),
                "tasks": len(set(tasks.tolist())),
            }
        )
    return out


def spearman_scatter_data(
    row: PlannedRow,
    frames: Mapping[str, pd.DataFrame],
    claims: pd.DataFrame,
    within: Sequence[Mapping[str, Any]] = (),
) -> tuple[pd.DataFrame, dict[str, tuple[float, int]], str]:
    """What :func:`paper_repro.plotting.spearman_scatter_figure` draws for a pooled Spearman
    ``row`` of a plan: its points (:func:`spearman_points`); each task's rho and number of
    runs, from the plan's per-task rows of the same family and measures in ``claims``
    (:func:`planned_claims`; a task without such a row is left out); and a note with the pooled
    row's rho and p, and the row's exploratory within-task reading from ``within``
    (:func:`within_task_spearman`) when it has one."""
    same = claims.iloc[0:0] if claims.empty else claims[
        (claims["family"] == row.family) & (claims["metric"] == row.metric)
        & (claims["better"] == row.x)
    ]  # fmt: skip
    by_task = {r.env: (float(r.rho), int(r.n_target)) for r in same.itertuples() if r.env != "all"}
    parts = []
    pooled = same[same["env"] == "all"]
    if not pooled.empty and math.isfinite(float(pooled["rho"].iloc[0])):
        r0 = pooled.iloc[0]
        parts.append(
            f"Pooled over the tasks (pre-registered): ρ = {r0['rho']:+.2f}, "
            f"p = {r0['p_value']:.2g}, {int(r0['n_target'])} runs."
        )
    mine = (row.family, row.x, row.metric)
    for w in within:
        if (w["family"], w["x"], w["metric"]) == mine and w["rho"] is not None:
            parts.append(
                f"Within tasks (exploratory, not in the plan): ρ = {w['rho']:+.2f}, p = {w['p']:.2g}."
            )
    return spearman_points(row, frames), by_task, " ".join(parts)


def _spearman_stats(row: PlannedRow, frames: Mapping[str, pd.DataFrame]) -> dict[str, Any]:
    from paper_repro.analysis.stats import spearman_permutation_p

    env = row.envs[0] if len(row.envs) == 1 else None
    xs, ys, _ = _spearman_pairs(row, frames)
    from scipy import stats as st

    rho = float(st.spearmanr(xs, ys).statistic) if xs.size >= 3 else math.nan
    p = spearman_permutation_p(xs, ys)
    nan3 = dict.fromkeys(["iqm_target", "iqm_target_lo", "iqm_target_hi"], math.nan)
    out: dict[str, Any] = {
        "n_target": int(xs.size), "n_baseline": 0, "better": row.x, **nan3,
        **dict.fromkeys(["iqm_baseline", "iqm_baseline_lo", "iqm_baseline_hi"], math.nan),
        "poi": math.nan, "poi_lo": math.nan, "poi_hi": math.nan, "p_value": p,
        "test": "Spearman rho (permutation)", "rho": rho,
    }  # fmt: skip
    out["verdict"] = _verdict_of_sign(p, rho, row.higher_is_better, int(xs.size))
    out["verdict_text"] = verdict_text(out["verdict"], int(xs.size))
    out["env"] = env or "all"
    return out


def _paper_stats(row: PlannedRow, df: pd.DataFrame) -> dict[str, Any] | None:
    from paper_repro.analysis.tables import paper_table1

    env = row.envs[0]
    x = run_values(df, row.target, row.metric, env)
    if not x.size:
        return None
    table = paper_table1()
    algo = row.baseline.split(":", 1)[1]
    hit = table[(table["algo"] == algo) & (table["env"] == env_family(env))]
    if hit.empty:
        return None
    m, sd, n = (float(hit[c].iloc[0]) for c in ("mean", "std", "n"))
    return welch_against_published(x, (m, sd, int(n)))


def planned_claims(
    plan: Plan, frames: Mapping[str, pd.DataFrame], n_boot: int = N_BOOT
) -> pd.DataFrame:
    """Every row of ``plan`` on the runs of ``frames`` (``best``: :func:`load_best`; ``robust``:
    :func:`robustness_table` rows of every evaluated disturbance; optionally ``risk``
    (:func:`load_risk`), ``norm_drop`` (:func:`.dose.normalised_drop`) and ``dose``), then Holm
    within each family (:func:`.claims.correct_families`; ``primary`` uncorrected). Rows whose
    runs are not there yet are left out, so a partial grid gives the rows it can."""
    rows = []
    for r in plan.rows:
        df = measure_frame(frames, r.metric, r.disturbance) if r.kind != "spearman" else None
        if r.kind == "compare":
            if df.empty or not all(
                run_values(df, r.target, r.metric, e).size
                and run_values(df, r.baseline, r.metric, e).size
                for e in r.envs
            ):
                continue
            stats = compare(
                df, r.metric, r.target, r.baseline, list(r.envs), r.higher_is_better, n_boot
            )
        elif r.kind == "paper":
            stats = None if df.empty else _paper_stats(r, df)
            if stats is None:
                continue
            stats.update(effect_columns(df, r.metric, r.target, "", []))
        elif r.kind == "trend":
            if df.empty:
                continue
            stats = _trend_stats(r, df, n_boot)
        else:
            stats = _spearman_stats(r, frames)
            if not stats["n_target"]:
                continue
        # A row of a run measure (the normalised drop, a VFR, -CVaR) is the plan's own, not
        # the paper's return claim of Sec. 5.2, though it is read off the undisturbed policy.
        claim = (
            "paper_number"
            if r.kind == "paper"
            else r.metric
            if r.metric in RUN_MEASURES
            else "return"
            if r.disturbance == UNDISTURBED
            else CLAIM_OF_DISTURBANCE.get(r.disturbance, r.disturbance)
        )
        section, statement = CLAIM_TEXT.get(claim, ("plan", ""))
        statement = plan.statements.get(r.family, statement)
        rows.append(
            {
                "claim": claim, "section": section, "statement": statement,
                "env": r.env, "disturbance": r.disturbance, "metric": r.metric,
                "target": r.target or (r.cells[-1] if r.kind == "trend" else ""),
                "baseline": r.baseline or (r.cells[0] if r.kind == "trend" else ""),
                "paper_emphasis": r.env != "all"
                and env_family(r.env) in PAPER_EMPHASIS.get(claim, ()),
                "rho": math.nan,
                **{k: v for k, v in stats.items() if k != "env"},
                "family": r.family, "kind": r.kind, "cells": ", ".join(r.cells), "x": r.x,
            }
        )  # fmt: skip
    out = pd.DataFrame(rows, columns=PLANNED_COLUMNS)
    if out.empty:
        for c in ("p_holm", "p_equiv_holm", "family_rows", "verdict_corrected"):
            out[c] = pd.Series(dtype=object)
        out["equivalence_corrected"] = pd.Series(dtype=object)
        return out
    return correct_families(out, uncorrected=(PRIMARY,))
