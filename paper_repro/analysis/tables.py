"""Tables and curves over seeds: Table 1, training curves, robustness, VFR, multipliers.

This module owns what is computed *from* the loaded frames (:mod:`.results`) before any
statistics: means and spreads over seeds, the per-run robustness numbers, the Lagrangian
diagnostics, captions, and markdown rendering.

* **Mean and std over seeds**: the plain mean and the sample standard deviation (``ddof=1``;
  undefined, NaN, for one seed) of the per-run numbers.
* **Undisturbed return** of a run under a disturbance: its ``ret_mean`` at the undisturbed level
  of that disturbance's grid (mass scale k = 1, eps = 0); the evaluation uses common random
  numbers, so this equals the ``none`` row exactly. If the grid lacks that level, the ``none``
  table's row of the run is used.
* **Disturbed return** (:func:`robustness_table`, ``how="mean"``, the default): the mean of the
  run's ``ret_mean`` over every *other* level of the grid (k != 1, eps > 0). With
  ``how="largest"``: at the largest level only (largest eps; for mass the k farthest from 1 in
  ``|log k|``, the two values averaged if both ends are equally far).
* **Drop** = undisturbed return - disturbed return (positive: the disturbance hurts);
  ``rel_drop`` = drop / |undisturbed return|.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd

from paper_repro.analysis.results import (
    FINAL_FRACTION,
    algo_sort_key,
    env_family,
    final_return,
    order_rows,
    sorted_algos,
    sorted_envs,
    undisturbed_level,
)
from paper_repro.disturbances import DISTURBANCES, is_mass
from paper_repro.studies import Table1Cell

# The paper's Table 1 (Ying et al., IJCAI-22, cppo-ijcai22.tex, table "performance_table"; the
# means are also in docs/sources.md, "Published numbers"): best-policy return, mean +- std
# over 10 seeds, 3M steps, MuJoCo -v3. {algo: {env family: (mean, std)}}.
PAPER_TABLE1: dict[str, dict[str, tuple[float, float]]] = {
    "vpg": {
        "Ant": (12.8, 0.0),
        "HalfCheetah": (896.9, 531.1),
        "Walker2d": (628.6, 229.4),
        "Swimmer": (48.3, 11.3),
        "Hopper": (888.4, 209.5),
    },
    "trpo": {
        "Ant": (1625.4, 356.4),
        "HalfCheetah": (2073.8, 741.3),
        "Walker2d": (2005.6, 398.7),
        "Swimmer": (101.2, 29.3),
        "Hopper": (2391.4, 455.3),
    },
    "ppo": {
        "Ant": (3372.2, 301.4),
        "HalfCheetah": (3245.4, 947.3),
        "Walker2d": (2946.3, 944.3),
        "Swimmer": (122.0, 7.9),
        "Hopper": (2726.0, 886.0),
    },
    "pg-cmdp": {
        "Ant": (7.4, 3.6),
        "HalfCheetah": (928.7, 562.9),
        "Walker2d": (596.7, 219.9),
        "Swimmer": (55.4, 18.8),
        "Hopper": (1039.2, 21.1),
    },
    "cppo": {
        "Ant": (3514.7, 247.2),
        "HalfCheetah": (3680.5, 1121.3),
        "Walker2d": (3194.0, 648.2),
        "Swimmer": (182.5, 46.0),
        "Hopper": (3144.6, 158.4),
    },
}


PAPER_SEEDS = 10


PAPER_STEPS = 3_000_000


def seeds_per_group(df: pd.DataFrame, by: Sequence[str] = ("algo", "env_id")) -> pd.Series:
    """Number of distinct seeds per group."""
    if df.empty:
        return pd.Series(dtype=int)
    return df.groupby(list(by))["seed"].nunique()


def seeds_note(df: pd.DataFrame, by: Sequence[str] = ("algo", "env_id")) -> str:
    """'2 seeds' or '3-5 seeds' (per algorithm and env) for titles; 'no runs' if empty."""
    n = seeds_per_group(df, by)
    if n.empty:
        return "no runs"
    lo, hi = int(n.min()), int(n.max())
    return f"{lo} seed{'s' if lo != 1 else ''}" if lo == hi else f"{lo}-{hi} seeds"


def steps_note(runs: pd.DataFrame) -> str:
    """'8,000 steps' (per run) or '8,000-16,000 steps' for titles."""
    if runs.empty or "total_steps" not in runs:
        return "? steps"
    lo, hi = int(runs["total_steps"].min()), int(runs["total_steps"].max())
    return f"{lo:,} steps" if lo == hi else f"{lo:,}-{hi:,} steps"


def caption(profile: str, df: pd.DataFrame, runs: pd.DataFrame | None = None) -> str:
    """'profile smoke, 2 seeds, 8,000 steps per run' for figure titles."""
    parts = [f"profile {profile}", seeds_note(df)]
    if runs is not None and not runs.empty:
        parts.append(f"{steps_note(runs)} per run")
    return ", ".join(parts)


def seed_stats(df: pd.DataFrame, value: str, by: Sequence[str], ddof: int = 1) -> pd.DataFrame:
    """Mean, std (``ddof``; NaN for one value) and count of ``value`` over the rows of each group.

    NaN values are skipped (and not counted).
    """
    by = list(by)
    if df.empty:
        return pd.DataFrame(columns=[*by, "mean", "std", "n"])
    g = df.groupby(by, sort=False)[value]
    out = pd.DataFrame(
        {"mean": g.mean(), "std": g.std(ddof=ddof), "n": g.count().astype(int)}
    ).reset_index()
    return out


def training_curves(
    progress: pd.DataFrame, x: str = "total_steps", y: str = "ret_mean", smooth: int = 1
) -> pd.DataFrame:
    """Mean and std over seeds of ``y`` against ``x`` per (algo, env): paper Fig. 1.

    ``smooth`` > 1 first replaces each run's ``y`` by its trailing moving average over that many
    epochs (``min_periods=1``). Columns ``algo, env_id, <x>, mean, std, n``.
    """
    if progress.empty:
        return pd.DataFrame(columns=["algo", "env_id", x, "mean", "std", "n"])
    df = progress[["algo", "env_id", "seed", "run_dir", x, y]].copy()
    if smooth > 1:
        df[y] = df.groupby("run_dir")[y].transform(
            lambda s: s.rolling(int(smooth), min_periods=1).mean()
        )
    out = seed_stats(df, y, ["algo", "env_id", x])
    return order_rows(out, extra=[x])


def best_return_table(best: pd.DataFrame, value: str = "best_ret_mean") -> pd.DataFrame:
    """Mean, std (ddof=1) and number of seeds of ``value`` per (algo, env): our Table 1."""
    out = seed_stats(best, value, ["algo", "env_id"])
    if out.empty:
        return out
    out.insert(2, "env", [env_family(e) for e in out["env_id"]])
    return order_rows(out)


def paper_table1() -> pd.DataFrame:
    """The paper's Table 1 as a tidy frame: ``algo, env, mean, std, n`` (n = 10 seeds)."""
    rows = [
        {"algo": a, "env": e, "mean": m, "std": s, "n": PAPER_SEEDS}
        for a, per_env in PAPER_TABLE1.items()
        for e, (m, s) in per_env.items()
    ]
    return pd.DataFrame(rows)


def best_in_column(table: pd.DataFrame, col: str = "env", value: str = "mean") -> pd.DataFrame:
    """``table`` plus a boolean ``best``: the largest ``value`` in each ``col`` (ties all True)."""
    out = table.copy()
    if out.empty:
        out["best"] = pd.Series(dtype=bool)
        return out
    top = out.groupby(col)[value].transform("max")
    out["best"] = out[value].notna() & (out[value] == top)
    return out


def seeds_label(counts: Sequence[int]) -> str:
    """'5 seeds', '1 seed', or '4-5 seeds' when the tasks of a row differ; 0 (no run) is ignored."""
    have = [int(c) for c in counts if c]
    lo, hi = (min(have), max(have)) if have else (0, 0)
    return f"{lo}-{hi} seeds" if lo != hi else f"{hi} seed{'' if hi == 1 else 's'}"


def format_mean_std(mean: float, std: float, digits: int = 1) -> str:
    """'3144.6 ± 158.4' ('3144.6 ± –' if std is NaN, '–' if mean is NaN)."""
    if mean is None or not np.isfinite(mean):
        return "–"
    s = "–" if std is None or not np.isfinite(std) else f"{std:.{digits}f}"
    return f"{mean:.{digits}f} ± {s}"


def table1_comparison(ours: pd.DataFrame, paper: pd.DataFrame | None = None) -> pd.DataFrame:
    """Our best-policy table next to the paper's: one row per (source, algo), one column per env.

    Cells are 'mean ± std'; ``<env>`` columns hold the text, ``<env>:best`` whether the cell is
    the best of its source and env (bold in the rendering). Envs: ours (paper order); the paper's
    rows are restricted to them. ``source`` is "ours (n seeds)" or "paper (10 seeds)".
    """
    paper = paper_table1() if paper is None else paper
    envs = [env_family(e) for e in sorted_envs(ours["env_id"])] if not ours.empty else []
    ours_b = best_in_column(ours)
    paper_b = best_in_column(paper[paper["env"].isin(envs)])
    rows = []
    for source, tab in (("ours", ours_b), ("paper", paper_b)):
        for algo in sorted_algos(tab["algo"]):
            sub = tab[tab["algo"] == algo].set_index("env")
            row: dict[str, Any] = {"source": source, "algo": algo}
            for e in envs:
                if e in sub.index:
                    r = sub.loc[e]
                    row[e] = format_mean_std(float(r["mean"]), float(r["std"]))
                    row[f"{e}:best"] = bool(r["best"])
                    row[f"{e}:n"] = int(r["n"])
                else:
                    row[e], row[f"{e}:best"], row[f"{e}:n"] = "", False, 0
            rows.append(row)
    return pd.DataFrame(rows)


def markdown_table(df: pd.DataFrame, bold: pd.DataFrame | None = None) -> str:
    """A GitHub markdown table of ``df`` (cells as str); cells where ``bold`` is True in **bold**.

    ``bold`` has the same index and columns as ``df`` (missing entries count as False).
    """

    def cell(v: Any) -> str:
        if isinstance(v, float):
            return "" if not np.isfinite(v) else f"{v:.4g}"
        return str(v).replace("|", "\\|").replace("\n", " ")

    cols = list(df.columns)
    lines = ["| " + " | ".join(map(str, cols)) + " |", "|" + "|".join("---" for _ in cols) + "|"]
    for idx, row in df.iterrows():
        out = []
        for c in cols:
            s = cell(row[c])
            is_bold = bold is not None and c in bold.columns and bool(bold.at[idx, c])
            out.append(f"**{s}**" if is_bold and s else s)
        lines.append("| " + " | ".join(out) + " |")
    return "\n".join(lines) + "\n"


def disturbance_curves(ev: pd.DataFrame) -> pd.DataFrame:
    """Mean and std over seeds of ``ret_mean`` per (algo, env, disturbance, level).

    Adds ``torso_mass`` (today's model, kg; NaN for observation disturbances) and, for mass,
    ``mass_paper`` = k times the paper's default torso mass (the x-axis of the paper's Fig. 2;
    NaN for envs the paper gives no mass for, e.g. Ant).
    """
    cols = ["algo", "env_id", "disturbance", "level", "torso_mass", "mass_paper"]
    if ev.empty:
        return pd.DataFrame(columns=[*cols, "mean", "std", "n"])
    keys = ["algo", "env_id", "disturbance", "level"]
    out = seed_stats(ev, "ret_mean", keys)
    tm = ev.assign(torso_mass=pd.to_numeric(ev["torso_mass"], errors="coerce"))
    tm = tm.groupby(keys, sort=False)["torso_mass"].mean().reset_index()
    out = out.merge(tm, on=keys, how="left")
    out["mass_paper"] = [paper_mass(e, d, k) for e, d, k in out[keys[1:]].to_numpy()]
    out = out[[*cols, "mean", "std", "n"]]
    return order_rows(out, extra=["level"])


def paper_mass(env_id: str, disturbance: str, k: float) -> float:
    if not is_mass(disturbance):
        return math.nan
    from paper_repro.perturb import TORSO_MASS_PAPER

    m = TORSO_MASS_PAPER.get(env_family(env_id))
    return math.nan if m is None else float(k) * m


def _largest_levels(levels: np.ndarray, disturbance: str) -> np.ndarray:
    """The largest disturbance(s) of a grid: max eps; for mass, the k with the largest |log k|."""
    entry = DISTURBANCES.get(disturbance)
    d = entry.distance(levels) if entry is not None else np.abs(levels)
    return levels[np.isclose(d, d.max(), rtol=1e-9, atol=1e-12)]


def robustness_table(
    ev: pd.DataFrame, none: pd.DataFrame | None = None, how: str = "mean"
) -> pd.DataFrame:
    """Per run and disturbance: undisturbed return, disturbed return and drop (module notes).

    Args:
        ev: rows of :func:`load_eval` (one disturbance or several stacked).
        none: the ``none`` table, used for runs whose grid lacks the undisturbed level.
        how: ``"mean"`` (over every disturbed level) or ``"largest"`` (the largest level only).

    Returns columns ``algo, env_id, seed, run_dir, policy, disturbance, ret_undisturbed,
    ret_disturbed, drop, rel_drop, n_levels`` (disturbed levels used) and ``level_max``.
    """
    if how not in ("mean", "largest"):
        raise ValueError(f"how must be 'mean' or 'largest'; got {how!r}")
    cols = [
        "algo",
        "env_id",
        "seed",
        "run_dir",
        "policy",
        "disturbance",
        "ret_undisturbed",
        "ret_disturbed",
        "drop",
        "rel_drop",
        "n_levels",
        "level_max",
    ]
    if ev.empty:
        return pd.DataFrame(columns=cols)
    base = {}
    if none is not None and not none.empty:
        base = {(r.run_dir, r.policy): r.ret_mean for r in none.itertuples()}
    rows = []
    for (run_dir, policy, dist), sub in ev.groupby(
        ["run_dir", "policy", "disturbance"], sort=False
    ):
        lv = sub["level"].to_numpy(dtype=float)
        ret = sub["ret_mean"].to_numpy(dtype=float)
        u = undisturbed_level(dist)
        at_u = np.isclose(lv, u, rtol=0, atol=1e-12)
        r0 = float(ret[at_u].mean()) if at_u.any() else float(base.get((run_dir, policy), np.nan))
        others = lv[~at_u]
        if others.size == 0:
            rd, used, lmax = math.nan, 0, math.nan
        elif how == "mean":
            rd, used = float(ret[~at_u].mean()), int(others.size)
            lmax = float(_largest_levels(others, dist)[0])
        else:
            big = _largest_levels(others, dist)
            sel = np.isin(lv, big)
            rd, used, lmax = float(ret[sel].mean()), int(sel.sum()), float(big[0])
        first = sub.iloc[0]
        drop = r0 - rd
        rows.append(
            {
                "algo": first["algo"],
                "env_id": first["env_id"],
                "seed": int(first["seed"]),
                "run_dir": run_dir,
                "policy": policy,
                "disturbance": dist,
                "ret_undisturbed": r0,
                "ret_disturbed": rd,
                "drop": drop,
                "rel_drop": drop / abs(r0) if np.isfinite(r0) and r0 != 0 else math.nan,
                "n_levels": used,
                "level_max": lmax,
            }
        )
    return order_rows(pd.DataFrame(rows, columns=cols), extra=["disturbance"])


RISK_STATS = ("ret_cvar", "vfr_critic", "vfr_mc", "vfr_mc_099")


def vfr_vs_drop(
    risk: pd.DataFrame, robust: pd.DataFrame, runs: pd.DataFrame | None = None
) -> pd.DataFrame:
    """Each run's risk statistics (:data:`RISK_STATS` that the risk table has) joined to its
    drops, and with ``runs`` (:func:`.results.list_runs`) the discount it trained with
    (``gamma``).

    One row per (run, disturbance); ``ret_mean_risk`` is the risk table's undisturbed return.
    """
    stats = [c for c in RISK_STATS if c in risk.columns]
    if risk.empty or robust.empty:
        return pd.DataFrame(columns=[*robust.columns, "ret_mean_risk", *stats, "gamma"])
    r = risk[["run_dir", "policy", "ret_mean", *stats]].rename(
        columns={"ret_mean": "ret_mean_risk"}
    )
    out = robust.merge(r, on=["run_dir", "policy"], how="inner")
    if runs is not None and not runs.empty:
        out = out.merge(runs[["run_dir", "gamma"]], on="run_dir", how="left")
    return order_rows(out, extra=["disturbance"])


def exact_spearman_p(x: np.ndarray, y: np.ndarray) -> float:
    """Two-sided p-value of Spearman's rho by enumerating every permutation of ``y`` against
    ``x`` (up to 9 points: :func:`paper_repro.analysis.stats.spearman_permutation_p`), else
    scipy's t approximation. Ties get average ranks."""
    from scipy import stats

    from paper_repro.analysis.stats import spearman_permutation_p

    x, y = np.asarray(x, float), np.asarray(y, float)
    if x.size > 9:
        return float(stats.spearmanr(x, y).pvalue)
    return spearman_permutation_p(x, y, exact_up_to=9)


CLUSTER_SPEARMAN_COLUMNS = ["env_id", "disturbance", "x", "rho", "p", "n", "n_runs"]


def cluster_spearman_table(
    df: pd.DataFrame,
    xs: Sequence[str],
    y: str = "drop",
    cluster: str = "algo",
    gamma_only: Mapping[str, float] | None = None,
) -> pd.DataFrame:
    """Spearman rho between ``x`` and ``y`` over *algorithms*, not runs: per (task,
    disturbance), each algorithm's mean ``x`` and mean ``y`` over its runs, then rho over those
    means with the exact permutation p (:func:`exact_spearman_p`).

    Runs of one algorithm are not independent draws (they share its behaviour; a variant may
    even repeat another algorithm's runs), so a p-value over runs overstates the evidence;
    over algorithms, n is the number of algorithms. ``gamma_only`` keeps, for an x, only the
    runs trained at that discount (the critic's VFR is a property of the discount it was
    trained for). Columns :data:`CLUSTER_SPEARMAN_COLUMNS` (``n``: algorithms, ``n_runs``: runs).
    """
    rows = []
    if df.empty:
        return pd.DataFrame(columns=CLUSTER_SPEARMAN_COLUMNS)
    for (env_id, dist), sub in df.groupby(["env_id", "disturbance"], sort=False):
        for x in xs:
            d = sub
            if gamma_only and x in gamma_only and "gamma" in d:
                d = d[np.isclose(d["gamma"].astype(float), gamma_only[x])]
            d = d[[cluster, x, y]].copy()
            d[[x, y]] = d[[x, y]].apply(pd.to_numeric, errors="coerce")
            d = d.dropna()
            means = d.groupby(cluster, sort=False)[[x, y]].mean()
            rho = p = math.nan
            if len(means) >= 3 and means[x].nunique() > 1 and means[y].nunique() > 1:
                from scipy import stats

                rho = float(stats.spearmanr(means[x], means[y]).statistic)
                p = exact_spearman_p(means[x].to_numpy(), means[y].to_numpy())
            rows.append(
                {
                    "env_id": env_id,
                    "disturbance": dist,
                    "x": x,
                    "rho": rho,
                    "p": p,
                    "n": int(len(means)),
                    "n_runs": int(len(d)),
                }
            )
    return pd.DataFrame(rows, columns=CLUSTER_SPEARMAN_COLUMNS)


IDENTITY_COLUMNS = ("ret_mean", "ret_std", "len_mean", "n_episodes", "kl", "entropy", "loss_v")


def identical_runs(progress: pd.DataFrame) -> pd.DataFrame:
    """Runs that repeat another algorithm's run of the same task and seed epoch for epoch
    (every :data:`IDENTITY_COLUMNS` value of every epoch equal): for example a CVaR run whose
    penalty never acted is its base algorithm's run. The run of the algorithm first in the
    paper's order is kept; the others are listed with ``same_as`` (its ``run_dir``), so that a
    test over algorithms does not count one run twice."""
    cols = ["run_dir", "algo", "env_id", "seed", "same_as"]
    if progress.empty:
        return pd.DataFrame(columns=cols)
    have = [c for c in IDENTITY_COLUMNS if c in progress.columns]
    rows = []
    for (env_id, seed), g in progress.groupby(["env_id", "seed"], sort=False):
        seen: dict[bytes, str] = {}
        runs = sorted(
            g.groupby("run_dir", sort=False), key=lambda kv: algo_sort_key(kv[1]["algo"].iloc[0])
        )
        for run_dir, r in runs:
            key = r.sort_values("epoch")[have].to_numpy(float).tobytes()
            if key in seen:
                rows.append(
                    {
                        "run_dir": run_dir,
                        "algo": r["algo"].iloc[0],
                        "env_id": env_id,
                        "seed": int(seed),
                        "same_as": seen[key],
                    }  # fmt: skip
                )
            else:
                seen[key] = run_dir
    return pd.DataFrame(rows, columns=cols)


def spearman_table(
    df: pd.DataFrame,
    xs: Sequence[str],
    y: str = "drop",
    by: Sequence[str] = ("env_id", "disturbance"),
) -> pd.DataFrame:
    """Spearman rank correlation of each ``x`` in ``xs`` with ``y`` within each group (scipy).

    Columns ``*by, x, rho, p, n``; rho and p are NaN with fewer than 3 points or a constant
    variable.
    """
    from scipy import stats

    rows = []
    if not df.empty:
        for key, sub in df.groupby(list(by), sort=False):
            key = key if isinstance(key, tuple) else (key,)
            for x in xs:
                d = sub[[x, y]].apply(pd.to_numeric, errors="coerce").dropna()
                rho = p = math.nan
                if len(d) >= 3 and d[x].nunique() > 1 and d[y].nunique() > 1:
                    res = stats.spearmanr(d[x], d[y])
                    rho, p = float(res.statistic), float(res.pvalue)
                rows.append(
                    {**dict(zip(by, key, strict=True)), "x": x, "rho": rho, "p": p, "n": len(d)}
                )
    return pd.DataFrame(rows, columns=[*by, "x", "rho", "p", "n"])


def within_rank(
    df: pd.DataFrame, col: str, by: Sequence[str] = ("env_id", "disturbance")
) -> pd.Series:
    """Ranks of ``col`` within each group scaled to (0, 1] (average ranks for ties)."""
    g = df.groupby(list(by))[col]
    return g.rank(method="average") / g.transform("count")


LAGRANGIAN_ALGOS = ("cppo", "cppo-tuned", "pg-cmdp")
# The authors' CPPO code logs its nu as eta, not a quantile: its lambda is comparable, its eta
# statistics are not. (pg-cmdp-code's eta is its nu too, and its lambda goes negative,
# unclipped as in the authors' code, which a log-scale lambda panel cannot show: left out.)
NU_ALGOS = ("cppo-code",)


def lagrangian_runs(runs: pd.DataFrame) -> tuple[list[str], list[str]]:
    """The labels of :func:`.results.list_runs`' ``runs`` with a CVaR Lagrangian, variants
    included by their ``base_algo``: (those whose eta is the quantile variable, of
    :data:`LAGRANGIAN_ALGOS`; those whose eta is the authors' nu, of :data:`NU_ALGOS`), for the
    ``algos`` and ``nu_algos`` of :func:`multiplier_diagnostics` and :func:`multiplier_curves`."""
    if runs.empty:
        return [], []
    base = runs.groupby("algo", sort=False)["base_algo"].first()
    return (
        [a for a, b in base.items() if b in LAGRANGIAN_ALGOS],
        [a for a, b in base.items() if b in NU_ALGOS],
    )


def penalty_acts(progress: pd.DataFrame) -> pd.Series:
    """Per epoch row: whether the CVaR penalty acted, i.e. eta lies above the smallest complete
    return, so that (eta - D_i)^+ > 0 for some trajectory (False where either is missing). Where
    it did not, the policy step is the base algorithm's."""
    return (
        (progress["eta"] > progress["ret_min"])
        & progress["eta"].notna()
        & progress["ret_min"].notna()
    )


def multiplier_diagnostics(
    progress: pd.DataFrame, algos: Sequence[str] = LAGRANGIAN_ALGOS, nu_algos: Sequence[str] = ()
) -> pd.DataFrame:
    """Whether eta and lambda of the CVaR Lagrangian behaved, one row per run.

    ``progress``: :func:`load_progress`'s frame. For the algorithms of ``algos`` (those whose
    ``eta`` is the Rockafellar-Uryasev variable, which should track the (1 - alpha) quantile of
    the returns): ``lam_first``/``lam_final``/``lam_max``; ``eta_outside`` -- the fraction of
    epochs whose eta lies outside [ret_min, ret_max] of that epoch's returns (a quantile never
    does); ``penalty_off`` -- the fraction of epochs whose eta is at or below every complete
    return, where the penalty (eta - D_i)^+ is zero for every trajectory and the policy step is
    the base algorithm's (the logged eta is the one that epoch's policy step used);
    ``eta_abs_max``. The runs of ``nu_algos`` (cppo-code and its variants: their ``eta`` is
    the authors' nu, not a quantile) get their lambda columns only, the eta ones NaN.
    """
    cols = ["algo", "env_id", "seed", "epochs", "lam_first", "lam_final", "lam_max"]
    cols += ["eta_outside", "penalty_off", "eta_abs_max"]
    need = {"eta", "lam", "ret_min", "ret_max"}
    if progress.empty or not need <= set(progress.columns):
        return pd.DataFrame(columns=cols)
    rows = []
    sub = progress[progress["algo"].isin([*algos, *nu_algos])]
    for (algo, env_id, seed), g in sub.groupby(["algo", "env_id", "seed"], sort=False):
        g = g.sort_values("epoch")
        has = g["ret_min"].notna() & g["eta"].notna() & (algo not in nu_algos)
        eta, lo, hi = g.loc[has, "eta"], g.loc[has, "ret_min"], g.loc[has, "ret_max"]
        rows.append(
            {
                "algo": algo,
                "env_id": env_id,
                "seed": int(seed),
                "epochs": len(g),
                "lam_first": float(g["lam"].iloc[0]),
                "lam_final": float(g["lam"].iloc[-1]),
                "lam_max": float(g["lam"].max()),
                "eta_outside": float(((eta < lo) | (eta > hi)).mean()) if has.any() else math.nan,
                "penalty_off": float((~penalty_acts(g)[has]).mean()) if has.any() else math.nan,
                "eta_abs_max": math.nan if algo in nu_algos else float(g["eta"].abs().max()),
            }
        )
    return order_rows(pd.DataFrame(rows, columns=cols))


MULTIPLIER_SUMMARY_COLUMNS = [
    "algo",
    "env_id",
    "runs",
    "lam_final_min",
    "lam_final_median",
    "lam_final_max",
    "eta_outside_min",
    "eta_outside_max",
    "penalty_off_min",
    "penalty_off_max",
    "eta_abs_max",
]


def multiplier_summary(diagnostics: pd.DataFrame) -> pd.DataFrame:
    """:func:`multiplier_diagnostics` per (algorithm, task): the spread over runs of the final
    lambda, of the share of epochs with eta outside the returns and of the share with no penalty,
    and the largest abs eta."""
    if diagnostics.empty:
        return pd.DataFrame(columns=MULTIPLIER_SUMMARY_COLUMNS)
    out = (
        diagnostics.groupby(["algo", "env_id"], sort=False)
        .agg(
            runs=("seed", "size"),
            lam_final_min=("lam_final", "min"),
            lam_final_median=("lam_final", "median"),
            lam_final_max=("lam_final", "max"),
            eta_outside_min=("eta_outside", "min"),
            eta_outside_max=("eta_outside", "max"),
            penalty_off_min=("penalty_off", "min"),
            penalty_off_max=("penalty_off", "max"),
            eta_abs_max=("eta_abs_max", "max"),
        )
        .reset_index()
    )
    return order_rows(out)[MULTIPLIER_SUMMARY_COLUMNS]


DEPARTURE_COLUMNS = [
    "algo",
    "reference",
    "env_id",
    "seed",
    "epochs",
    "penalty_epochs",
    "first_penalty_epoch",
    "first_departure_epoch",
    "identical",
    "final_ret",
    "final_ret_reference",
]


def departure_from_reference(
    progress: pd.DataFrame,
    algo: str = "cppo-tuned",
    reference: str = "ppo",
    final_fraction: float = FINAL_FRACTION,
) -> pd.DataFrame:
    """When a CVaR-Lagrangian run leaves its base algorithm's run of the same seed, one row per
    (task, seed) that both have (:data:`DEPARTURE_COLUMNS`).

    While eta is at or below every return the penalty is zero and the policy step is the base
    algorithm's, so a run of ``algo`` whose penalty is never on is its ``reference`` run of the
    same seed (same random streams). ``penalty_epochs``: epochs where :func:`penalty_acts`;
    ``first_penalty_epoch``: the first of them (-1: none);
    ``first_departure_epoch``: the first epoch whose ``ret_mean`` differs from the reference's
    (-1: none over the common epochs; both NaN counts as equal); ``identical``: no departure and
    as many epochs; ``final_ret``/``final_ret_reference``: the mean ``ret_mean`` over the last
    ``max(1, ceil(final_fraction * epochs))`` epochs (:func:`.results.final_return`).
    """
    need = {"algo", "env_id", "seed", "epoch", "ret_mean", "ret_min", "eta"}
    if progress.empty or not need <= set(progress.columns):
        return pd.DataFrame(columns=DEPARTURE_COLUMNS)
    ref_runs = {
        (env_id, int(seed)): g.sort_values("epoch")
        for (env_id, seed), g in progress[progress["algo"] == reference].groupby(
            ["env_id", "seed"], sort=False
        )
    }

    rows = []
    for (env_id, seed), g in progress[progress["algo"] == algo].groupby(
        ["env_id", "seed"], sort=False
    ):
        ref = ref_runs.get((env_id, int(seed)))
        if ref is None:
            continue
        g = g.sort_values("epoch")
        on = penalty_acts(g)
        n = min(len(g), len(ref))
        a, b = g["ret_mean"].to_numpy(float)[:n], ref["ret_mean"].to_numpy(float)[:n]
        differs = np.flatnonzero(~((a == b) | (np.isnan(a) & np.isnan(b))))
        rows.append(
            {
                "algo": algo,
                "reference": reference,
                "env_id": env_id,
                "seed": int(seed),
                "epochs": len(g),
                "penalty_epochs": int(on.sum()),
                "first_penalty_epoch": int(g.loc[on, "epoch"].iloc[0]) if on.any() else -1,
                "first_departure_epoch": int(g["epoch"].iloc[differs[0]]) if differs.size else -1,
                "identical": bool(differs.size == 0 and len(g) == len(ref)),
                "final_ret": final_return(g["ret_mean"], final_fraction),
                "final_ret_reference": final_return(ref["ret_mean"], final_fraction),
            }
        )
    return order_rows(pd.DataFrame(rows, columns=DEPARTURE_COLUMNS))


MULTIPLIER_CURVE_COLUMNS = [
    "algo",
    "env_id",
    "total_steps",
    "lam_median",
    "lam_min",
    "lam_max",
    "eta_outside",
    "n",
]


def multiplier_curves(
    progress: pd.DataFrame,
    algos: Sequence[str] = LAGRANGIAN_ALGOS,
    window: int = 10,
    nu_algos: Sequence[str] = (),
) -> pd.DataFrame:
    """lambda and eta's escapes against steps, per (algorithm, task) (:data:`MULTIPLIER_CURVE_COLUMNS`).

    ``lam_median``/``lam_min``/``lam_max``: over the runs at each ``total_steps``;
    ``eta_outside``: the mean over runs of each run's share of its last ``window`` epochs whose eta
    lay outside [ret_min, ret_max] of the epoch's returns (epochs without a complete episode do
    not count; NaN for the runs of ``nu_algos``, whose eta is not a quantile); ``n``: runs at
    that step.
    """
    if window < 1:
        raise ValueError(f"window must be a positive number of epochs; got {window}")
    need = {"algo", "env_id", "seed", "epoch", "total_steps", "eta", "lam", "ret_min", "ret_max"}
    if progress.empty or not need <= set(progress.columns):
        return pd.DataFrame(columns=MULTIPLIER_CURVE_COLUMNS)
    sub = progress[progress["algo"].isin([*algos, *nu_algos])]
    sub = sub.sort_values(["algo", "env_id", "seed", "epoch"])
    if sub.empty:
        return pd.DataFrame(columns=MULTIPLIER_CURVE_COLUMNS)
    has = sub["ret_min"].notna() & sub["eta"].notna() & ~sub["algo"].isin(nu_algos)
    outside = ((sub["eta"] < sub["ret_min"]) | (sub["eta"] > sub["ret_max"])).astype(float)
    sub = sub.assign(outside=outside.where(has))
    sub["outside"] = sub.groupby(["algo", "env_id", "seed"], sort=False)["outside"].transform(
        lambda x: x.rolling(window, min_periods=1).mean()
    )
    out = (
        sub.groupby(["algo", "env_id", "total_steps"], sort=False)
        .agg(
            lam_median=("lam", "median"),
            lam_min=("lam", "min"),
            lam_max=("lam", "max"),
            eta_outside=("outside", "mean"),
            n=("seed", "size"),
        )
        .reset_index()
    )
    return order_rows(out, extra=["total_steps"])[MULTIPLIER_CURVE_COLUMNS]


# -- named configurations side by side (the discount ablation) -----------------------------------
CONFIGURATION_COLUMNS = [
    "env_id",
    "algo",
    "base_algo",
    "gamma",
    "measure",
    "mean",
    "std",
    "n",
]


def configuration_summary(
    robust: pd.DataFrame, runs: pd.DataFrame, disturbances: Sequence[str]
) -> pd.DataFrame:
    """Mean and std over seeds per (env, configuration) of the undisturbed evaluation return
    (``measure`` "return") and of the disturbed return under each disturbance (``measure`` the
    disturbance's name). ``robust`` is :func:`robustness_table`'s frame, ``runs``
    :func:`paper_repro.analysis.results.list_runs`' (for each label's algorithm and gamma: the
    gamma of a label is per env, as cppo-code's is)."""
    if robust.empty:
        return pd.DataFrame(columns=CONFIGURATION_COLUMNS)
    und = robust.drop_duplicates("run_dir").assign(
        measure="return", value=lambda d: d["ret_undisturbed"]
    )
    dist = robust[robust["disturbance"].isin(list(disturbances))].assign(
        measure=lambda d: d["disturbance"], value=lambda d: d["ret_disturbed"]
    )
    both = pd.concat([und, dist], ignore_index=True)
    out = seed_stats(both, "value", ["env_id", "algo", "measure"])
    info = runs.groupby(["env_id", "algo"], sort=False).agg(
        base_algo=("base_algo", "first"), gamma=("gamma", "first")
    )
    out = out.merge(info.reset_index(), on=["env_id", "algo"], how="left")
    order = {m: i for i, m in enumerate(["return", *disturbances])}
    out = order_rows(out.assign(_m=out["measure"].map(order)), extra=["_m"]).drop(columns="_m")
    return out[CONFIGURATION_COLUMNS]


def spearman_support(
    rho: pd.DataFrame, expected: dict[str, float], level: float = 0.05
) -> pd.DataFrame:
    """Per x-variable of a :func:`spearman_table` frame: in how many (task, disturbance) cells
    rho has the expected sign (``expected[x]`` is +1 or -1), in how many also with p < ``level``
    (what "a lower VFR goes with a smaller drop" needs), and in how many the opposite sign is
    significant. Cells with undefined rho are not counted."""
    rows = []
    for x, sign in expected.items():
        d = rho[(rho["x"] == x) & rho["rho"].notna()]
        agrees = np.sign(d["rho"]) == sign
        sig = d["p"] < level
        rows.append(
            {
                "x": x,
                "expected_sign": "+" if sign > 0 else "-",
                "cells": int(len(d)),
                "expected_sign_cells": int(agrees.sum()),
                "expected_and_significant": int((agrees & sig).sum()),
                "opposite_and_significant": int((~agrees & sig).sum()),
            }
        )
    return pd.DataFrame(rows)


PAPER_BUDGET_COLUMNS = ["algo", "what", "paper", "lite_best", "best", "final"]


def _mean_std_cell(df: pd.DataFrame, algo: str, env_id: str, value: str) -> str:
    """``"mean ± std (n)"`` of ``value`` over the runs of ``algo`` on ``env_id`` ("" if none,
    no std for one run)."""
    if df.empty or value not in df:
        return ""
    sel = (df["algo"] == algo) & (df["env_id"] == env_id)
    v = pd.to_numeric(df.loc[sel, value], "coerce").dropna()
    if v.empty:
        return ""
    sd = f" ± {v.std(ddof=1):.0f}" if len(v) > 1 else ""
    return f"{v.mean():.0f}{sd} ({len(v)})"


def _paper_cell(paper_row: str | None, env_id: str) -> str:
    m, sd = PAPER_TABLE1.get(paper_row or "", {}).get(env_family(env_id), (None, None))
    return "" if m is None else f"{m:.0f} ± {sd:.0f} ({PAPER_SEEDS})"


def paper_budget_table(
    study: pd.DataFrame,
    lite: pd.DataFrame,
    cells: Sequence[Table1Cell],
    env_id: str = "Hopper-v5",
) -> pd.DataFrame:
    """Table 1's column for ``env_id`` at the paper's budget: per cell of the study
    (``cells``: its rows in ``notebooks/studies.toml``, :func:`paper_repro.studies.table1_cells`),
    the paper's best-policy return (mean +- std, 10 seeds, for
    the cells that are the paper's rows), lite's (``lite``: :func:`.results.load_best` frames
    of the 1M grid, several folders concatenated) and the study's best-policy and final
    returns, each "mean +- std (n)". ``study`` and ``lite`` are :func:`.results.load_best`
    frames."""
    rows = [
        {
            "algo": c.cell,
            "what": c.what,
            "paper": _paper_cell(c.paper, env_id),
            "lite_best": _mean_std_cell(lite, c.cell, env_id, "best_ret_mean"),
            "best": _mean_std_cell(study, c.cell, env_id, "best_ret_mean"),
            "final": _mean_std_cell(study, c.cell, env_id, "final_ret"),
        }
        for c in cells
    ]
    return pd.DataFrame(rows, columns=PAPER_BUDGET_COLUMNS)


# The rows of each cell: (source, what its numbers are).
FIVE_TASK_SOURCES: tuple[tuple[str, str], ...] = (
    ("paper", "the paper: best policy, 10 seeds, 3M steps, MuJoCo -v3"),
    ("lite", "lite: best policy, 5 seeds, 1M steps"),
    ("best", "ours at the paper's budget: best policy, 10 seeds, 3M steps"),
    ("final", "ours at the paper's budget: final return, 10 seeds, 3M steps"),
)


def five_task_table1(
    study: pd.DataFrame, lite: pd.DataFrame, envs: Sequence[str], cells: Sequence[Table1Cell]
) -> pd.DataFrame:
    """Table 1 at the paper's budget over several tasks: for each of ``cells`` (a study's rows
    in ``notebooks/studies.toml``, :func:`paper_repro.studies.table1_cells`) one row per source (:data:`FIVE_TASK_SOURCES`), and one column per
    env of ``envs``, each "mean ± std (n)" ("" where a source has no runs of the cell there).
    ``study``: :func:`.results.load_best` frames of the paper-budget studies, concatenated
    (each task from the study that ran it); ``lite``: the same of the 1M grid."""
    frames = {"lite": (lite, "best_ret_mean"), "best": (study, "best_ret_mean"),
              "final": (study, "final_ret")}  # fmt: skip
    rows = []
    for c in cells:
        for source, _ in FIVE_TASK_SOURCES:
            row = {"algo": c.cell, "what": c.what, "source": source}
            for env_id in envs:
                if source == "paper":
                    row[env_id] = _paper_cell(c.paper, env_id)
                else:
                    df, value = frames[source]
                    row[env_id] = _mean_std_cell(df, c.cell, env_id, value)
            rows.append(row)
    return pd.DataFrame(rows, columns=["algo", "what", "source", *envs])
