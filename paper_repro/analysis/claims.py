"""The paper's claims of Secs. 5.2-5.4 as rows of evidence and a verdict each.

Each ``*_claims`` function turns a tidy frame (:mod:`.results`, :mod:`.tables`) into rows of
:data:`CLAIM_COLUMNS`: the IQMs of both sides with intervals, P(target better than baseline)
with its interval, a rank test and the verdict of :func:`paper_repro.analysis.stats.verdict`.
The overview and markdown renderings are here too. To change how a verdict is decided, see
:mod:`.stats`; to change which comparisons are made, see here.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from paper_repro.algos import with_role
from paper_repro.analysis.results import env_family, sorted_envs
from paper_repro.analysis.stats import (
    MARGIN,
    MIN_SEEDS,
    N_BOOT,
    N_PERM,
    effect_interval,
    equivalence_p,
    equivalence_verdict,
    iqm,
    iqm_ci,
    mann_whitney_p,
    probability_of_improvement_ci,
    stratified_permutation_p,
    verdict,
    verdict_text,
    wilcoxon_p,
)
from paper_repro.analysis.tables import markdown_table
from paper_repro.disturbances import DISTURBANCES, UNDISTURBED
from paper_repro.plan import TRAINING_MEASURES
from paper_repro.studies import load_studies

# The CPPOs whose claims are tested (notebooks/studies.toml [claims]; outside the repository
# the registry's methods).
_CLAIMS = load_studies()
TARGETS = tuple(t.cell for t in _CLAIMS.targets) or with_role("method")


BASELINES = with_role("baseline")  # the paper's baselines, in the registry's order


# The paper's Figs. 2, 3 and Appendix C; the mass claim in both mass modes (ours and the
# authors', whose rows belong to the same claim).
ROBUSTNESS_DISTURBANCES = ("mass", "mass-authors", "noise", "fgsm")
# A disturbance whose rows belong to another's claim (mass-authors: the mass claim).
CLAIM_OF_DISTURBANCE = {n: d.claim for n, d in DISTURBANCES.items() if d.claim != n}


STRONG_ATTACKS = ("critic", "mad")  # SA-PPO's attacks (not in the paper)


# Where the paper says CPPO's advantage is largest ("especially in ..."), per claim.
PAPER_EMPHASIS: dict[str, tuple[str, ...]] = {
    "return": ("HalfCheetah", "Swimmer", "Hopper"),  # Sec. 5.2
    "return_smoothed": ("HalfCheetah", "Swimmer", "Hopper"),
    "mass": ("Swimmer", "Hopper"),  # Sec. 5.3
    "noise": ("Swimmer", "Hopper"),  # Sec. 5.4
    "fgsm": ("Swimmer", "Hopper", "HalfCheetah"),  # Appendix C
}
# Table 1's numbers are the return claim's (Sec. 5.2).
PAPER_EMPHASIS["paper_number"] = PAPER_EMPHASIS["return"]


CLAIM_TEXT: dict[str, tuple[str, str]] = {
    "return": (
        "5.2",
        "CPPO learns a better policy than every baseline on every task (Fig. 1, Table 1)",
    ),
    # Exploratory (added after the paper-hopper study): Sec. 5.2 on a stable best-policy
    # measure, in a family of its own so that the families above keep their rows.
    "return_smoothed": (
        "5.2 (exploratory)",
        "CPPO learns a better policy than every baseline, on the best 10-epoch mean return",
    ),
    "mass": (
        "5.3",
        "CPPO achieves a higher return than the baselines when the mass changes (Fig. 2)",
    ),
    "noise": (
        "5.4",
        "CPPO is more robust to Gaussian observation noise than the baselines (Fig. 3)",
    ),
    "fgsm": (
        "App. C",
        "CPPO is more robust to FGSM observation attacks than the baselines (App. C figure)",
    ),
    "paper_number": ("5.2", "our runs give the paper's Table 1 numbers (mean, std, n)"),
    "degrades": (
        "5.3-5.4",
        "the return of every algorithm decreases under the disturbance (Theorems 1-2)",
    ),
    "low_vfr": (
        "5.3-5.4",
        "VPG and PG-CMDP have a low VFR and therefore stay robust (Theorems 1-2)",
    ),
    # Ours (the discount ablation), not the paper's: what cppo-code's gains are from.
    "cvar_term": (
        "ablation",
        "at a matched discount, cppo-code (PPO + the authors' CVaR penalty) beats PPO",
    ),
    "discount": (
        "ablation",
        "the same algorithm at gamma 0.999 beats itself at gamma 0.99",
    ),
}

# The discount ablation's 2 x 2 design (notebooks/studies.toml [claims]):
# (claim, target, baseline, the discount(s) compared).
DISCOUNT_ABLATION: tuple[tuple[str, str, str, str], ...] = tuple(
    (c.claim, c.target, c.baseline, c.compared) for c in _CLAIMS.discount_ablation
)
ABLATION_DISTURBANCES = (*ROBUSTNESS_DISTURBANCES, *STRONG_ATTACKS)


# -- how large the effect is, and what it rules out -------------------------------------------
# The smallest effect of interest, one place for every measure: a row is "equivalent" when the
# 90 % interval of its relative effect lies inside +-EQUIVALENCE_MARGINS[metric] (two one-sided
# tests, paper_repro.analysis.stats). 10 % of the baseline: a gain or loss of a tenth of PPO's
# return is the smallest a user would change algorithms for; at 10 seeds it is also about the
# smallest effect the study can bound (docs/results.md, "How a verdict is reached").
EQUIVALENCE_MARGINS: dict[str, float] = {
    "final_ret": MARGIN,
    "best_ret_mean": MARGIN,
    "best_ret_smooth": MARGIN,
    "ret_undisturbed": MARGIN,
    "ret_disturbed": MARGIN,
    "drop": MARGIN,
    "norm_drop": MARGIN,
    "vfr_critic": MARGIN,
    "vfr_mc": MARGIN,
    "vfr_mc_099": MARGIN,
    "ret_cvar": MARGIN,
}
# Measures whose difference is scaled by another column of the baseline (its IQM over the
# baseline's runs): a drop is a difference of returns, so it is read against the return it
# comes from. Every other measure is a ratio of IQMs where all values are positive, else a
# difference over the baseline's own |IQM|.
EFFECT_REFERENCE: dict[str, str] = {"drop": "ret_undisturbed"}
# Measures that are already shares of a return (a normalised drop): their effect is the plain
# difference, and the margin is in those units (0.10: a tenth of the return).
EFFECT_ABSOLUTE = frozenset({"norm_drop"})
EFFECT_COLUMNS = [
    "effect_kind", "effect", "effect_lo", "effect_hi", "effect_lo90", "effect_hi90",
    "margin", "p_equiv", "equivalence",
]  # fmt: skip


CLAIM_COLUMNS = [
    "claim",
    "section",
    "statement",
    "env",
    "disturbance",
    "metric",
    "better",
    "target",
    "baseline",
    "n_target",
    "n_baseline",
    "iqm_target",
    "iqm_target_lo",
    "iqm_target_hi",
    "iqm_baseline",
    "iqm_baseline_lo",
    "iqm_baseline_hi",
    "poi",
    "poi_lo",
    "poi_hi",
    "p_value",
    "test",
    "paper_emphasis",
    "verdict",
    "verdict_text",
    *EFFECT_COLUMNS,
]
# What :func:`correct_claims` adds: the row's family, how many rows of it have a test, its
# Holm-adjusted p-value, and the verdict after the correction (verdict_text follows it); the
# same for the equivalence test (its Holm-adjusted TOST p and the equivalence after it).
CORRECTION_COLUMNS = [
    "family", "family_rows", "p_holm", "verdict_corrected", "p_equiv_holm",
    "equivalence_corrected",
]  # fmt: skip


def run_values(df: pd.DataFrame, algo: str, value: str, env_id: str | None = None) -> np.ndarray:
    """The finite ``value`` of every run of ``algo`` (on ``env_id`` if given), one per run."""
    if value not in df:  # a measure these results do not have (yet): no runs to compare
        return np.array([])
    sub = df[df["algo"] == algo]
    if env_id is not None:
        sub = sub[sub["env_id"] == env_id]
    v = pd.to_numeric(sub[value], errors="coerce").to_numpy(dtype=float)
    return v[np.isfinite(v)]


def compare(
    df: pd.DataFrame,
    value: str,
    target: str,
    baseline: str,
    env_ids: Sequence[str],
    higher_is_better: bool = True,
    n_boot: int = N_BOOT,
    seed: int = 0,
    min_seeds: int = MIN_SEEDS,
) -> dict[str, Any]:
    """IQMs of ``value`` for two algorithms and P(target better than baseline) with intervals.

    With one env, the plain statistics; with several, P is averaged over envs and every
    bootstrap is stratified by env (the IQMs are then over pooled raw values of envs with
    different scales, so they are left NaN). "Better" is larger if ``higher_is_better`` else
    smaller. Returns the numeric columns of :data:`CLAIM_COLUMNS` plus the verdict.
    """
    sign = 1.0 if higher_is_better else -1.0
    xs = {e: run_values(df, target, value, e) for e in env_ids}
    ys = {e: run_values(df, baseline, value, e) for e in env_ids}
    n_t = min((v.size for v in xs.values()), default=0)
    n_b = min((v.size for v in ys.values()), default=0)
    out: dict[str, Any] = {
        "n_target": n_t,
        "n_baseline": n_b,
        "better": "higher" if higher_is_better else "lower",
    }
    nan3 = (math.nan, math.nan, math.nan)
    for who, data, n in (("target", xs, n_t), ("baseline", ys, n_b)):
        iv = nan3
        if n > 0 and len(env_ids) == 1:
            e = iqm_ci(data[env_ids[0]], n_boot=n_boot, seed=seed)
            iv = (e.point, e.lo, e.hi)
        out[f"iqm_{who}"], out[f"iqm_{who}_lo"], out[f"iqm_{who}_hi"] = iv
    if n_t > 0 and n_b > 0:
        p = probability_of_improvement_ci(
            {e: sign * xs[e] for e in env_ids},
            {e: sign * ys[e] for e in env_ids},
            n_boot=n_boot,
            seed=seed,
        )
        out["poi"], out["poi_lo"], out["poi_hi"] = p.point, p.lo, p.hi
        if len(env_ids) == 1:
            out["p_value"] = mann_whitney_p(xs[env_ids[0]], ys[env_ids[0]])
            out["test"] = "Mann-Whitney U"
        else:
            out["p_value"] = stratified_permutation_p(xs, ys, n_perm=min(n_boot, N_PERM), seed=seed)
            out["test"] = "permutation within tasks"
    else:
        out["poi"], out["poi_lo"], out["poi_hi"], out["p_value"] = (*nan3, math.nan)
        out["test"] = ""
    n_min = min(n_t, n_b)
    out["verdict"] = verdict(
        out["poi_lo"], out["poi_hi"], n_min, 0.5, min_seeds, p_value=out["p_value"]
    )
    out["verdict_text"] = verdict_text(out["verdict"], n_min)
    out.update(effect_columns(df, value, target, baseline, env_ids, n_boot, seed, min_seeds))
    return out


def effect_columns(
    df: pd.DataFrame,
    value: str,
    target: str,
    baseline: str,
    env_ids: Sequence[str],
    n_boot: int = N_BOOT,
    seed: int = 0,
    min_seeds: int = MIN_SEEDS,
) -> dict[str, Any]:
    """:data:`EFFECT_COLUMNS` of one comparison: the relative effect of ``target`` against
    ``baseline`` on ``value`` with its intervals (a ratio of IQMs, or a difference over the
    reference of :data:`EFFECT_REFERENCE` / the baseline's |IQM|), the margin of
    :data:`EQUIVALENCE_MARGINS`, the TOST p-value and the equivalence verdict. NaN / "no data"
    where a group is empty or the reference is not positive."""
    xs = {e: run_values(df, target, value, e) for e in env_ids}
    ys = {e: run_values(df, baseline, value, e) for e in env_ids}
    margin = EQUIVALENCE_MARGINS.get(value, MARGIN)
    out: dict[str, Any] = dict.fromkeys(EFFECT_COLUMNS, math.nan)
    out.update(effect_kind="", margin=margin, equivalence="no data")
    if not env_ids or any(not (xs[e].size and ys[e].size) for e in env_ids):
        return out
    positive = all((xs[e] > 0).all() and (ys[e] > 0).all() for e in env_ids)
    relative = value not in EFFECT_REFERENCE and value not in EFFECT_ABSOLUTE
    kind = "ratio" if positive and relative else "difference"
    scale = None
    if value in EFFECT_ABSOLUTE:
        scale = dict.fromkeys(env_ids, 1.0)
    elif value in EFFECT_REFERENCE:
        ref = {e: run_values(df, baseline, EFFECT_REFERENCE[value], e) for e in env_ids}
        scale = {e: abs(float(iqm(r))) if r.size else math.nan for e, r in ref.items()}
    elif kind == "difference":
        scale = {e: abs(float(iqm(ys[e]))) for e in env_ids}
    if scale is not None and not all(np.isfinite(v) and v > 0 for v in scale.values()):
        return out
    e = effect_interval(xs, ys, kind, scale, n_boot=n_boot, seed=seed)
    p = equivalence_p(xs, ys, margin, kind, scale, n_perm=min(n_boot, N_PERM), seed=seed)
    out.update(
        effect_kind=kind,
        effect=e.point, effect_lo=e.lo, effect_hi=e.hi, effect_lo90=e.lo90, effect_hi90=e.hi90,
        p_equiv=p,
        equivalence=equivalence_verdict(e.lo90, e.hi90, e.n_min, margin, min_seeds, p_value=p),
    )  # fmt: skip
    return out


def _claim_row(
    claim: str,
    env: str,
    disturbance: str,
    metric: str,
    target: str,
    baseline: str,
    stats: dict[str, Any],
) -> dict[str, Any]:
    section, statement = CLAIM_TEXT[claim]
    fam = env_family(env) if env != "all" else "all"
    emph = PAPER_EMPHASIS.get(claim, ())
    return {
        "claim": claim,
        "section": section,
        "statement": statement,
        "env": env,
        "disturbance": disturbance,
        "metric": metric,
        "target": target,
        "baseline": baseline,
        "paper_emphasis": fam in emph,
        **stats,
    }


# The claim a return measure's rows belong to: the smoothed best-policy return was added after
# the paper-hopper study, so its rows are exploratory and make a family of their own.
RETURN_CLAIM_OF_METRIC = {"best_ret_smooth": "return_smoothed"}


def return_claims(
    best: pd.DataFrame,
    targets: Sequence[str] = TARGETS,
    baselines: Sequence[str] = BASELINES,
    metrics: Sequence[str] = ("best_ret_mean", "final_ret", "best_ret_smooth"),
    n_boot: int = N_BOOT,
    min_seeds: int = MIN_SEEDS,
) -> pd.DataFrame:
    """Sec. 5.2: each target vs each baseline, per env and over all envs, per metric.

    ``best`` is :func:`load_best`'s frame. Only algorithms present are compared.
    """
    rows = []
    have = set(best["algo"]) if not best.empty else set()
    envs = sorted_envs(best["env_id"]) if not best.empty else []
    for metric in metrics:
        for t in [a for a in targets if a in have]:
            for b in [a for a in baselines if a in have and a != t]:
                for e in envs + (["all"] if len(envs) > 1 else []):
                    ids = envs if e == "all" else [e]
                    ids = [
                        i
                        for i in ids
                        if run_values(best, t, metric, i).size
                        and run_values(best, b, metric, i).size
                    ]
                    if not ids:
                        continue
                    s = compare(best, metric, t, b, ids, True, n_boot, min_seeds=min_seeds)
                    claim = RETURN_CLAIM_OF_METRIC.get(metric, "return")
                    rows.append(_claim_row(claim, e, "none", metric, t, b, s))
    return pd.DataFrame(rows, columns=CLAIM_COLUMNS)


def robustness_claims(
    robust: pd.DataFrame,
    targets: Sequence[str] = TARGETS,
    baselines: Sequence[str] = ("ppo",),
    disturbances: Sequence[str] = ROBUSTNESS_DISTURBANCES,
    n_boot: int = N_BOOT,
    min_seeds: int = MIN_SEEDS,
) -> pd.DataFrame:
    """Secs. 5.3-5.4 and App. C: per env and disturbance, target vs baseline on two metrics.

    ``ret_disturbed`` (higher is better: the paper's "higher outcome" under the disturbance) and
    ``drop`` (lower is better: robustness in the sense of Theorems 1-2). ``robust`` is
    :func:`robustness_table`'s frame.
    """
    rows = []
    if robust.empty:
        return pd.DataFrame(columns=CLAIM_COLUMNS)
    have = set(robust["algo"])
    for d in disturbances:
        sub = robust[robust["disturbance"] == d]
        if sub.empty:
            continue
        for t in [a for a in targets if a in have]:
            for b in [a for a in baselines if a in have and a != t]:
                for e in sorted_envs(sub["env_id"]):
                    for metric, higher in (("ret_disturbed", True), ("drop", False)):
                        if not (
                            run_values(sub, t, metric, e).size
                            and run_values(sub, b, metric, e).size
                        ):
                            continue
                        s = compare(sub, metric, t, b, [e], higher, n_boot, min_seeds=min_seeds)
                        claim = CLAIM_OF_DISTURBANCE.get(d, d)
                        rows.append(_claim_row(claim, e, d, metric, t, b, s))
    return pd.DataFrame(rows, columns=CLAIM_COLUMNS)


def degradation_claims(
    robust: pd.DataFrame,
    disturbances: Sequence[str] = ROBUSTNESS_DISTURBANCES,
    n_boot: int = N_BOOT,
    min_seeds: int = MIN_SEEDS,
    exclude_runs: Sequence[str] = (),
) -> pd.DataFrame:
    """Secs. 5.3-5.4 "performance decreases under the disturbance", per env and disturbance,
    with the *algorithm* as the unit.

    The runs of one algorithm are not independent of each other, and two algorithms may share
    runs (a CVaR run whose penalty never acted is its base algorithm's run, bit for bit), so
    pooling every run in one test would count the same behaviour many times. Each algorithm
    contributes one value, the IQM of its runs' drops (``exclude_runs``: run folders left out,
    such as :func:`.tables.identical_runs`' duplicates); the evidence is the IQM over
    algorithms with a bootstrap interval over algorithms, against 0, and a Wilcoxon
    signed-rank test of the per-algorithm values. The seed count of the verdict is the number
    of algorithms.
    """
    from paper_repro.analysis.stats import iqm

    rows = []
    skip = set(exclude_runs)
    for d in disturbances:
        sub = robust[robust["disturbance"] == d] if not robust.empty else robust
        if sub.empty:
            continue
        for e in sorted_envs(sub["env_id"]):
            se = sub[(sub["env_id"] == e) & sub["drop"].notna() & ~sub["run_dir"].isin(skip)]
            per_algo = np.array([iqm(g["drop"].to_numpy(float)) for _, g in se.groupby("algo")])
            if not per_algo.size:
                continue
            iv = iqm_ci(per_algo, n_boot=n_boot)
            p = wilcoxon_p(per_algo)
            v = verdict(iv.lo, iv.hi, per_algo.size, 0.0, min_seeds, p_value=p)
            stats = {
                "better": "positive",
                "n_target": int(per_algo.size),
                "n_baseline": 0,
                "iqm_target": iv.point,
                "iqm_target_lo": iv.lo,
                "iqm_target_hi": iv.hi,
                "iqm_baseline": math.nan,
                "iqm_baseline_lo": math.nan,
                "iqm_baseline_hi": math.nan,
                "poi": math.nan,
                "poi_lo": math.nan,
                "poi_hi": math.nan,
                "p_value": p,
                "test": "Wilcoxon signed-rank over algorithms",
                "verdict": v,
                "verdict_text": verdict_text(v, per_algo.size, per_seed=False),
            }
            rows.append(_claim_row("degrades", e, d, "drop", "every algorithm", "", stats))
    return pd.DataFrame(rows, columns=CLAIM_COLUMNS)


def low_vfr_claims(
    risk: pd.DataFrame,
    robust: pd.DataFrame,
    low: Sequence[str] = ("vpg", "pg-cmdp", "pg-cmdp-code"),
    others: Sequence[str] = ("ppo", "cppo"),
    disturbances: Sequence[str] = ROBUSTNESS_DISTURBANCES,
    n_boot: int = N_BOOT,
    min_seeds: int = MIN_SEEDS,
) -> pd.DataFrame:
    """Secs. 5.3-5.4 "VPG and PG-CMDP stay robust since their VFR is low": per env, P(VFR lower)
    for both VFR estimates, and per disturbance P(drop smaller), each low-VFR algorithm against
    each of ``others``. Empty if those algorithms are not in the results."""
    rows = []
    have = set(risk["algo"]) if not risk.empty else set()
    for t in [a for a in low if a in have]:
        for b in [a for a in others if a in have]:
            for e in sorted_envs(risk["env_id"]):
                for metric in ("vfr_critic", "vfr_mc"):
                    if not (
                        run_values(risk, t, metric, e).size and run_values(risk, b, metric, e).size
                    ):
                        continue
                    s = compare(risk, metric, t, b, [e], False, n_boot, min_seeds=min_seeds)
                    rows.append(_claim_row("low_vfr", e, "none", metric, t, b, s))
                for d in disturbances:
                    sub = robust[robust["disturbance"] == d] if not robust.empty else robust
                    if sub.empty or not (
                        run_values(sub, t, "drop", e).size and run_values(sub, b, "drop", e).size
                    ):
                        continue
                    s = compare(sub, "drop", t, b, [e], False, n_boot, min_seeds=min_seeds)
                    rows.append(_claim_row("low_vfr", e, d, "drop", t, b, s))
    return pd.DataFrame(rows, columns=CLAIM_COLUMNS)


def ablation_claims(
    best: pd.DataFrame,
    robust: pd.DataFrame,
    comparisons: Sequence[tuple[str, str, str, str]] = DISCOUNT_ABLATION,
    disturbances: Sequence[str] = ABLATION_DISTURBANCES,
    n_boot: int = N_BOOT,
    min_seeds: int = MIN_SEEDS,
) -> pd.DataFrame:
    """Each (claim, target, baseline) of ``comparisons``, per task and over all tasks: on the
    training returns (``best_ret_mean``, ``final_ret`` of ``best``) and the undisturbed
    evaluation return (``ret_undisturbed``), then per disturbance on ``ret_disturbed`` (higher
    is better) and ``drop`` (lower is better). ``best`` is :func:`load_best`'s frame,
    ``robust`` :func:`robustness_table`'s. Comparisons whose runs are absent are skipped."""
    undisturbed = (
        robust.drop_duplicates("run_dir")[["algo", "env_id", "run_dir", "ret_undisturbed"]]
        if not robust.empty
        else pd.DataFrame(columns=["algo", "env_id", "run_dir", "ret_undisturbed"])
    )
    tables: list[tuple[str, pd.DataFrame, str, bool]] = [
        ("none", best, "best_ret_mean", True),
        ("none", best, "final_ret", True),
        ("none", undisturbed, "ret_undisturbed", True),
    ]
    for d in disturbances:
        sub = robust[robust["disturbance"] == d] if not robust.empty else robust
        tables += [(d, sub, "ret_disturbed", True), (d, sub, "drop", False)]
    rows = []
    for claim, t, b, _ in comparisons:
        for dist, df, metric, higher in tables:
            if df.empty:
                continue
            envs = [
                e
                for e in sorted_envs(df["env_id"])
                if run_values(df, t, metric, e).size and run_values(df, b, metric, e).size
            ]
            for e in envs + (["all"] if len(envs) > 1 else []):
                ids = envs if e == "all" else [e]
                s = compare(df, metric, t, b, ids, higher, n_boot, min_seeds=min_seeds)
                rows.append(_claim_row(claim, e, dist, metric, t, b, s))
    return pd.DataFrame(rows, columns=CLAIM_COLUMNS)


# -- many questions: families and their correction ------------------------------------------------
def claim_family(claim: str, target: str, baseline: str, disturbance: str = "") -> str:
    """The family a verdict row belongs to: one claim x one comparison (target vs baseline),
    over its tasks, metrics and disturbances (both mass modes are the mass claim), with its
    pooled all-tasks row. ``degrades`` ("every algorithm's return decreases under the
    disturbance") is the paper's claim once per disturbance (Sec. 5.3 for mass, in both modes;
    5.4 for noise; App. C for FGSM), so one family per disturbance, over the tasks. The
    ablation's claims follow the same rule: one family per comparison of its 2 x 2 design."""
    if claim == "degrades":
        return f"degrades: {CLAIM_OF_DISTURBANCE.get(disturbance, disturbance)}"
    return f"{claim}: {target} vs {baseline}"


def correct_claims(claims: pd.DataFrame, level: float = 0.05) -> pd.DataFrame:
    """``claims`` with :data:`CORRECTION_COLUMNS`: within each family (:func:`claim_family`)
    the rank tests' p-values adjusted by Holm's method (:func:`~paper_repro.analysis.stats.
    holm_adjust`); a raw decided verdict stands only if its adjusted p is below ``level``, else
    it is *suggestive* (:func:`~paper_repro.analysis.stats.corrected_verdict`). ``verdict``
    keeps the raw verdict; ``verdict_text`` becomes the corrected one's. The equivalence tests
    are corrected the same way, on their own (:func:`correct_families`)."""
    out = claims.copy()
    if out.empty:
        for c in CORRECTION_COLUMNS:
            out[c] = pd.Series(dtype=object)
        return out
    out["family"] = [
        claim_family(c, t, b, d)
        for c, t, b, d in out[["claim", "target", "baseline", "disturbance"]].to_numpy(dtype=str)
    ]
    out = correct_families(out, level=level)
    return out[[c for c in out.columns if c not in CORRECTION_COLUMNS] + CORRECTION_COLUMNS]


def correct_families(
    rows: pd.DataFrame, uncorrected: Sequence[str] = (), level: float = 0.05
) -> pd.DataFrame:
    """``rows`` (with a ``family`` column) with :data:`CORRECTION_COLUMNS` filled in: Holm within
    each family, separately for the rank tests (``p_value`` -> ``p_holm``,
    ``verdict_corrected``) and for the equivalence tests (``p_equiv`` -> ``p_equiv_holm``,
    ``equivalence_corrected``); ``verdict_text`` follows the corrected verdict. Families named in
    ``uncorrected`` (a single pre-registered primary test) keep their raw p-values.

    At most one of a row's two null hypotheses is true (no effect, or an effect at least as
    large as the margin), so each kind of conclusion keeps its own family-wise error at
    ``level``: a false "holds / does not hold" and a false "equivalent" are each that rare."""
    from paper_repro.analysis.stats import corrected_equivalence, corrected_verdict, holm_adjust

    out = rows.copy()
    p = pd.to_numeric(out["p_value"], errors="coerce")
    pe = pd.to_numeric(out.get("p_equiv", pd.Series(np.nan, index=out.index)), errors="coerce")
    out["p_holm"] = np.nan
    out["p_equiv_holm"] = np.nan
    out["family_rows"] = 0
    for fam, idx in out.groupby("family", sort=False).groups.items():
        keep = fam in uncorrected
        out.loc[idx, "p_holm"] = p.loc[idx].to_numpy(float) if keep else holm_adjust(p.loc[idx])
        out.loc[idx, "p_equiv_holm"] = (
            pe.loc[idx].to_numpy(float) if keep else holm_adjust(pe.loc[idx])
        )
        out.loc[idx, "family_rows"] = int(p.loc[idx].notna().sum())
    out["verdict_corrected"] = [
        corrected_verdict(v, q, level) for v, q in zip(out["verdict"], out["p_holm"], strict=True)
    ]
    equiv = out["equivalence"] if "equivalence" in out else pd.Series("no data", index=out.index)
    out["equivalence_corrected"] = [
        corrected_equivalence(str(v), q, level)
        for v, q in zip(equiv, out["p_equiv_holm"], strict=True)
    ]
    n = np.minimum(out["n_target"].astype(int), out["n_baseline"].replace(0, 10**9).astype(int))
    # A row without a baseline tests one group of values (per algorithm, per run): not seeds.
    two_cells = out["n_baseline"].astype(int) > 0
    out["verdict_text"] = [
        verdict_text(v, int(k), bool(s))
        for v, k, s in zip(out["verdict_corrected"], n, two_cells, strict=True)
    ]
    return out


def family_table(claims: pd.DataFrame, per_row_null_rate: float = 0.05) -> pd.DataFrame:
    """Per family of a :func:`correct_claims` frame: rows with a test, rows decided by the raw
    rule and after the correction, and the false verdicts the raw rule is expected to give
    in that family if no claim held anywhere (``rows x per_row_null_rate``; the calibration of
    :func:`~paper_repro.analysis.stats.null_verdict_rates` measures the rate; 0.05 bounds it).
    """
    cols = ["family", "rows", "decided_raw", "decided_corrected", "expected_false_raw"]
    if claims.empty:
        return pd.DataFrame(columns=cols)
    decided = {"holds", "does not hold"}
    rows = []
    for fam, g in claims.groupby("family", sort=False):
        rows.append(
            {
                "family": fam,
                "rows": int(g["family_rows"].iloc[0]),
                "decided_raw": int(g["verdict"].isin(decided).sum()),
                "decided_corrected": int(g["verdict_corrected"].isin(decided).sum()),
                "expected_false_raw": round(float(g["family_rows"].iloc[0]) * per_row_null_rate, 2),
            }
        )
    return pd.DataFrame(rows, columns=cols)


def null_populations(best: pd.DataFrame, metric: str = "final_ret") -> dict[str, np.ndarray]:
    """Per task, every run's ``metric`` minus its algorithm's mean on that task: the spread of
    real runs around their algorithm, the population of :func:`calibrate_verdict_rule`."""
    out = {}
    for env_id, g in best.groupby("env_id", sort=False):
        v = pd.to_numeric(g[metric], errors="coerce")
        centred = (v - v.groupby(g["algo"]).transform("mean")).dropna()
        if centred.size >= 2:
            out[env_id] = centred.to_numpy(float)
    return {e: out[e] for e in sorted_envs(out)}


def calibrate_verdict_rule(
    best: pd.DataFrame,
    family_size: int,
    seeds: Sequence[int] = (5, 10),
    n_families: int = 500,
    n_boot: int = 1000,
    metric: str = "final_ret",
) -> pd.DataFrame:
    """The rule's false-positive rates for pairs of identical algorithms drawn from these runs'
    own spread (:func:`null_populations`; a family's rows cycle over the tasks), at each seed
    count: per row, per family of ``family_size`` rows without a correction, and with Holm's.
    """
    from paper_repro.analysis.stats import null_verdict_rates

    pops = list(null_populations(best, metric).values())
    rows = []
    for n in seeds:
        r = null_verdict_rates(pops, n, family_size, n_families=n_families, n_boot=n_boot, seed=n)
        rows.append({"seeds": n, "family_size": family_size, "families": n_families, **r})
    return pd.DataFrame(rows)


def relative_populations(best: pd.DataFrame, metric: str = "final_ret") -> dict[str, np.ndarray]:
    """Per task, every run's ``metric`` over its algorithm's mean on that task (algorithms
    whose runs are all positive): the relative spread of real runs around 1, the population of
    :func:`calibrate_equivalence`."""
    out = {}
    for env_id, g in best.groupby("env_id", sort=False):
        v = pd.to_numeric(g[metric], errors="coerce")
        ok = v.notna() & (v > 0)
        positive = ok.groupby(g["algo"]).transform("all")
        rel = (v / v.groupby(g["algo"]).transform("mean"))[positive].dropna()
        if rel.size >= 2:
            out[env_id] = rel.to_numpy(float)
    return {e: out[e] for e in sorted_envs(out)}


EQUIVALENCE_CALIBRATION_RATIOS = (1.0, 1.0 + MARGIN, 1.3)


def calibrate_equivalence(
    best: pd.DataFrame,
    seeds: Sequence[int] = (5, 10),
    ratios: Sequence[float] = EQUIVALENCE_CALIBRATION_RATIOS,
    n_pairs: int = 200,
    n_boot: int = 1000,
    metric: str = "final_ret",
    margin: float = MARGIN,
) -> pd.DataFrame:
    """How often the equivalence rule says "equivalent" for pairs with a known true ratio,
    drawn from these runs' own relative spread (:func:`relative_populations`), per task and
    seed count: ``ratio`` 1 (identical: the power), 1 + margin (the margin's edge: false
    equivalence, at most 5 %), and beyond (should be ~0). Columns ``env, seeds, ratio,
    equivalent, pairs``."""
    from paper_repro.analysis.stats import null_equivalence_rates

    rows = []
    for env, pop in relative_populations(best, metric).items():
        for n in seeds:
            rates = null_equivalence_rates(
                pop, n, ratios, margin, n_pairs=n_pairs, n_boot=n_boot, seed=n
            )
            rows += [
                {"env": env, "seeds": n, "ratio": r, "equivalent": v, "pairs": n_pairs}
                for r, v in rates.items()
            ]
    return pd.DataFrame(rows, columns=["env", "seeds", "ratio", "equivalent", "pairs"])


# -- a study's seeds and cells (its plan: paper_repro.plan; its rows: .planned) ------------------
def complete_seeds(
    best: pd.DataFrame, evaluated: pd.DataFrame, cells: list[str], env: str = "Hopper-v5"
) -> list[int]:
    """The seeds whose run is trained (a row of ``best``) and evaluated (a row of
    ``evaluated``, e.g. the ``none`` table) in every one of ``cells`` on ``env``. A study that
    trains seed by seed compares like with like only on these: a partial grid's runs of a seed
    whose other cells are still training are left out of its analysis until they are there."""

    def seeds(df: pd.DataFrame, cell: str) -> set[int]:
        if df.empty:
            return set()
        sel = df[(df["algo"] == cell) & (df["env_id"] == env)]
        return {int(s) for s in sel["seed"]}

    common = [seeds(best, c) & seeds(evaluated, c) for c in cells]
    return sorted(set.intersection(*common)) if common else []


def cells_by_env(profile: Any) -> dict[str, list[str]]:
    """Each task of a profile with the cells (algorithm or variant labels) it trains, in the
    profile's order (a profile's ``env_algos`` may give tasks different cells)."""
    out: dict[str, list[str]] = {}
    for job in profile.jobs():
        cells = out.setdefault(job.env_id, [])
        if job.label not in cells:
            cells.append(job.label)
    return out


def cell_discounts(profile: Any) -> dict[tuple[str, str], tuple[str, float]]:
    """``(env, cell) -> (algorithm, gamma)`` for every cell a profile trains on each task, the
    discount as the run's config resolves it (the algorithm's per-task settings included)."""
    return {
        (env, cell): (profile.base_algo(cell), float(profile.run_config(cell, env).gamma))
        for env, cells in cells_by_env(profile).items()
        for cell in cells
    }


def keep_seeds_by_env(df: pd.DataFrame, seeds: Mapping[str, Sequence[int]]) -> pd.DataFrame:
    """The rows of ``df`` (with ``env_id`` and ``seed``) whose seed is listed for its task;
    a frame without those columns as it is."""
    if df.empty or not {"env_id", "seed"} <= set(df.columns):
        return df
    keep = [int(s) in set(seeds.get(e, ())) for e, s in zip(df["env_id"], df["seed"], strict=True)]
    return df[np.asarray(keep, dtype=bool)].reset_index(drop=True)


def keep_complete_seeds(
    df: pd.DataFrame, best: pd.DataFrame, evaluated: pd.DataFrame, cells: list[str]
) -> pd.DataFrame:
    """The rows of ``df`` (with ``env_id`` and ``seed``) whose seed is complete on their task
    in every one of ``cells`` (:func:`complete_seeds`, task by task): like with like while a
    grid is partial; a complete grid keeps every row."""
    if df.empty:
        return df
    keep = {
        (env, seed)
        for env in set(df["env_id"])
        for seed in complete_seeds(best, evaluated, cells, env)
    }
    pairs = zip(df["env_id"], df["seed"].astype(int), strict=True)
    return df[[p in keep for p in pairs]]


def welch_against_published(values: np.ndarray, paper: tuple[float, float, int]) -> dict[str, Any]:
    """Our runs' mean against a published mean +- std over n runs: Welch's t-test from the
    summary statistics (the paper gives no runs), and a 95 % interval of our mean."""
    from scipy import stats as st

    m, sd, n = paper
    x = np.asarray(values, float)
    out: dict[str, Any] = {"n_target": int(x.size), "n_baseline": n, "better": "higher"}
    nan3 = (math.nan, math.nan, math.nan)
    if x.size < 2:
        out.update(dict(zip(["iqm_target", "iqm_target_lo", "iqm_target_hi"], nan3, strict=True)))
        out.update(p_value=math.nan)
    else:
        half = st.t.ppf(0.975, x.size - 1) * x.std(ddof=1) / math.sqrt(x.size)
        out.update(
            iqm_target=x.mean(), iqm_target_lo=x.mean() - half, iqm_target_hi=x.mean() + half
        )
        res = st.ttest_ind_from_stats(x.mean(), x.std(ddof=1), x.size, m, sd, n, equal_var=False)
        out["p_value"] = float(res.pvalue)
    ph = st.t.ppf(0.975, n - 1) * sd / math.sqrt(n)
    out.update(iqm_baseline=m, iqm_baseline_lo=m - ph, iqm_baseline_hi=m + ph)
    out.update(
        poi=math.nan, poi_lo=math.nan, poi_hi=math.nan, test="Welch t (paper's mean, std, n)"
    )
    # The claim is "our runs give the paper's number": evidence against it, or none either way.
    decided = np.isfinite(out["p_value"]) and out["p_value"] < 0.05 and x.size >= MIN_SEEDS
    out["verdict"] = "does not hold" if decided else ("undecided" if x.size else "no data")
    out["verdict_text"] = verdict_text(out["verdict"], int(x.size))
    return out


MASS_MODE_COLUMNS = ["env", "metric", "target", "baseline", "uniform", "authors", "same"]


def mass_mode_agreement(claims: pd.DataFrame) -> pd.DataFrame:
    """The mass claim's rows in both mass modes side by side: per (task, metric, comparison),
    the corrected verdict under ours (``uniform``: mass and inertia, constants recomputed) and
    under the authors' (``authors``: masses only), and whether they agree."""
    col = "verdict_corrected" if "verdict_corrected" in claims else "verdict"
    sub = claims[claims["claim"] == "mass"] if not claims.empty else claims
    if sub.empty:
        return pd.DataFrame(columns=MASS_MODE_COLUMNS)
    wide = sub.pivot_table(
        index=["env", "metric", "target", "baseline"], columns="disturbance", values=col,
        aggfunc="first", sort=False,
    )  # fmt: skip
    wide = wide.rename(
        columns={n: d.mass_mode for n, d in DISTURBANCES.items() if d.is_mass}
    ).reset_index()
    if not {"uniform", "authors"} <= set(wide.columns):
        return pd.DataFrame(columns=MASS_MODE_COLUMNS)  # one mode only: nothing to compare
    wide = wide.dropna(subset=["uniform", "authors"])
    wide["same"] = wide["uniform"] == wide["authors"]
    return wide[MASS_MODE_COLUMNS].reset_index(drop=True)


def lite_verdicts(figures_dir: str | Path) -> pd.DataFrame:
    """Every verdict row the lite grid's notebooks reported, for :func:`compare_with_lite`: the
    claims (``claims.csv``) and the discount ablation's rows (the ``verdicts`` of
    ``ablation_discount_summary.json``; its ``.csv`` is the figure's data, not the rows).
    FileNotFoundError naming the file (and how to make it) when one is missing."""
    import json

    folder = Path(figures_dir)
    paths = [folder / "claims.csv", folder / "ablation_discount_summary.json"]
    for path in paths:
        if not path.is_file():
            raise FileNotFoundError(
                f"{path}: lite's verdicts are missing; make them with "
                "`paper-repro figures --profile lite` (or pass the folder that has them)"
            )
    ablation = pd.DataFrame(json.loads(paths[1].read_text())["verdicts"])
    return pd.concat([pd.read_csv(paths[0]), ablation], ignore_index=True)


DECIDED = ("holds", "does not hold")  # the verdicts that decide a row

LITE_COMPARISON_COLUMNS = [
    "family", "env", "target", "baseline", "disturbance", "metric", "lite_verdict", "verdict",
    "outcome",
]  # fmt: skip


def compare_with_lite(
    study: pd.DataFrame, lite: pd.DataFrame, env: str | None = "Hopper-v5"
) -> pd.DataFrame:
    """Each row of a study's claims (``study``: :func:`.planned.planned_claims`) beside the
    verdict the lite grid reported for the same comparison on ``env`` (``lite``: rows of the
    lite claims and ablation tables, as :func:`lite_verdicts` reads them), both after their
    corrections, and what the study does to it: ``confirms`` (the same decided
    verdict), ``overturns`` (the opposite decided verdict), ``no longer decided`` (lite decided,
    the study not), ``decides`` (lite undecided, the study decided), ``leaves undecided``.
    Rows without a lite counterpart (the bug cell, the paper's numbers) are left out.

    ``env=None`` (a study of several tasks) matches each row of the study with lite's row of
    the same task; the study's pooled rows (``env`` "all") are left out, since lite pooled
    other tasks."""
    col = "verdict_corrected" if "verdict_corrected" in lite else "verdict"
    key = ["target", "baseline", "disturbance", "metric"]
    if env is not None:
        ref = lite[lite["env"] == env].drop_duplicates(key).set_index(key)[col]
    else:
        key = ["env", *key]
        ref = lite[lite["env"] != "all"].drop_duplicates(key).set_index(key)[col]

    def decided(v: str) -> str | None:
        return v if v in DECIDED else None

    rows = []
    for r in study.itertuples():
        k = (r.target, r.baseline, r.disturbance, r.metric)
        k = k if env is not None else (r.env, *k)
        if k not in ref.index:
            continue
        old, new = decided(str(ref[k])), decided(str(r.verdict_corrected))
        if old and new:
            outcome = "confirms" if old == new else "overturns"
        elif old:
            outcome = "no longer decided"
        else:
            outcome = "decides" if new else "leaves undecided"
        rows.append(
            {
                "family": r.family,
                "env": env or r.env,
                "target": r.target,
                "baseline": r.baseline,
                "disturbance": r.disturbance,
                "metric": r.metric,
                "lite_verdict": str(ref[k]),
                "verdict": r.verdict_corrected,
                "outcome": outcome,
            }  # fmt: skip
        )
    return pd.DataFrame(rows, columns=LITE_COMPARISON_COLUMNS)


def _comparison_label(target: str, baseline: str) -> str:
    if baseline.startswith("paper:"):
        baseline = f"the paper's {baseline.split(':', 1)[1]}"
    return f"{target} vs {baseline}"


def _measure_label(disturbance: str, metric: str) -> str:
    where = f" under {disturbance}" if disturbance and disturbance != UNDISTURBED else ""
    return METRIC_NAMES.get(metric, metric) + where


def row_label(target: str, baseline: str, disturbance: str, metric: str, env: str = "") -> str:
    """One claim row in words: ``"cppo-code vs ppo, drop under mass"``; a baseline
    ``paper:<algo>`` reads "the paper's <algo>"; with ``env``, the task follows: "..., on Ant"
    ("over the tasks" for a pooled row, env "all")."""
    label = f"{_comparison_label(target, baseline)}, {_measure_label(disturbance, metric)}"
    if not env:
        return label
    return label + (" over the tasks" if env == "all" else f" on {env_family(env)}")


def correlation_label(cells: str, x: str, metric: str, env: str = "") -> str:
    """A Spearman row (no target or baseline: one measure against another across the runs of
    ``cells``) in words: ``"cppo-code runs, dose against normalised drop on Ant"``."""
    label = f"{cells} runs, {METRIC_NAMES.get(x, x)} against {METRIC_NAMES.get(metric, metric)}"
    if not env:
        return label
    return label + (" over the tasks" if env == "all" else f" on {env_family(env)}")


def pooled_runs_label(runs_per_task: Mapping[str, int]) -> str:
    """How many runs per cell a pooled comparison reads on each task (env id -> count), in
    words: ``"6 runs against 6 per task"``, or each task's count when they differ (a partial
    grid), since a pooled row's ``n_target`` is only the smallest task's."""
    if not runs_per_task:
        raise ValueError("pooled_runs_label needs at least one task's count of runs")
    counts = set(runs_per_task.values())
    if len(counts) == 1:
        (n,) = counts
        return f"{n} runs against {n} per task"
    return "runs per cell: " + ", ".join(
        f"{env_family(env)} {n}" for env, n in runs_per_task.items()
    )


def _labels(claims: pd.DataFrame) -> list[str]:
    """:func:`row_label` of each row of ``claims`` (:func:`correlation_label` of a Spearman
    row), naming the task where the rows have several."""
    tasks = "env" in claims and claims["env"].nunique() > 1
    return [
        correlation_label(r.cells, r.x, r.metric, r.env if tasks else "")
        if getattr(r, "kind", "") == "spearman"
        else row_label(r.target, r.baseline, r.disturbance, r.metric, r.env if tasks else "")
        for r in claims.itertuples()
    ]


def decided_rows(claims: pd.DataFrame) -> dict[str, list[str]]:
    """``{family: ["<row label>: <verdict>", ...]}`` of the rows decided after the family's
    correction (``verdict_corrected``), in plan order; a family with none maps to []. Rows of
    several tasks name their task."""
    out: dict[str, list[str]] = {}
    for r, label in zip(claims.itertuples(), _labels(claims), strict=True):
        rows = out.setdefault(r.family, [])
        if r.verdict_corrected in DECIDED:
            rows.append(f"{label}: {r.verdict_corrected}")
    return out


# A claim row in a study's summary JSON: what the front door needs to read the study in words.
SUMMARY_ROW_COLUMNS = [
    "family", "target", "baseline", "disturbance", "metric", "n_target", "n_baseline",
    "iqm_target", "iqm_baseline", "poi", "p_value", "verdict", "verdict_corrected",
    "effect_kind", "effect", "effect_lo90", "effect_hi90", "margin", "equivalence_corrected",
]  # fmt: skip


def undisturbed_iqms(none: pd.DataFrame) -> dict[str, float]:
    """Per cell, the IQM over its runs of the undisturbed evaluation return (the ``none``
    table's ``ret_mean``, final policy)."""
    if none.empty:
        return {}
    sub = none[none["policy"] == "final"] if "policy" in none else none
    return {str(a): float(iqm(g.to_numpy(float))) for a, g in sub.groupby("algo")["ret_mean"]}


def equivalent_rows(claims: pd.DataFrame) -> dict[str, list[str]]:
    """``{family: ["<row label>: <effect> (90 % [lo, hi]) in +-<margin>", ...]}`` of the rows
    that are equivalent after the family's correction, in plan order (every family listed)."""
    out: dict[str, list[str]] = {}
    for r, label in zip(claims.itertuples(), _labels(claims), strict=True):
        rows = out.setdefault(r.family, [])
        if getattr(r, "equivalence_corrected", "") == "equivalent":
            rows.append(
                f"{label}: {r.effect:+.1%} (90 % [{r.effect_lo90:+.1%}, {r.effect_hi90:+.1%}]) "
                f"in ±{r.margin:.0%}"
            )
    return out


def family_numbers(claims: pd.DataFrame, family: str) -> list[str]:
    """The rows of one family in numbers, each "<comparison>, <measure>: <target> against
    <baseline> (P = .., p = ..; <verdict after the correction>)": the IQMs of the two groups
    and P(target better), or for a row against a published number our mean, the paper's and
    Welch's p."""
    out = []
    labels = dict(zip(claims.index, _labels(claims), strict=True))  # the task named by all rows
    for r in claims[claims["family"] == family].itertuples():
        label = labels[r.Index]
        if getattr(r, "kind", "") == "spearman":
            stats = f"rho = {r.rho:+.2f} across {r.n_target} runs, p = {r.p_value:.2g}"
        elif str(r.baseline).startswith("paper:") and not np.isfinite(r.p_value):
            stats = f"the paper's mean {r.iqm_baseline:.0f}; too few runs for Welch's test"
        elif str(r.baseline).startswith("paper:"):
            stats = (
                f"mean {r.iqm_target:.0f} against {r.iqm_baseline:.0f}, Welch p = {r.p_value:.2g}"
            )
        else:
            stats = (
                f"IQM {r.iqm_target:.0f} against {r.iqm_baseline:.0f}, P(better) = {r.poi:.2f}, "
                f"p = {r.p_value:.2g}"
            )
            if np.isfinite(getattr(r, "effect", math.nan)):
                stats += (
                    f", effect {r.effect:+.1%} (90 % [{r.effect_lo90:+.1%}, "
                    f"{r.effect_hi90:+.1%}]: {r.equivalence_corrected})"
                )
        out.append(f"{label}: {stats}; {r.verdict_corrected}")
    return out


def lite_outcome_rows(compared: pd.DataFrame) -> dict[str, list[str]]:
    """:func:`compare_with_lite`'s rows in words, for naming each outcome's rows in the Results:
    ``{outcome: ["<target> vs <baseline>: <measure> (lite: <verdict>, now: <verdict>), ...",
    ...]}``, one string per comparison in row order. The verdicts are left out where both are
    plain "undecided". Over several tasks each item names its task: "Ant final return"."""
    groups: dict[str, dict[str, list[str]]] = {}
    tasks = "env" in compared and compared["env"].nunique() > 1
    for r in compared.itertuples():
        item = _measure_label(r.disturbance, r.metric)
        item = f"{env_family(r.env)} {item}" if tasks else item
        if not r.lite_verdict == r.verdict == "undecided":
            item += f" (lite: {r.lite_verdict}, now: {r.verdict})"
        by_pair = groups.setdefault(r.outcome, {})
        by_pair.setdefault(_comparison_label(r.target, r.baseline), []).append(item)
    return {
        outcome: [f"{pair}: " + ", ".join(items) for pair, items in by_pair.items()]
        for outcome, by_pair in groups.items()
    }


def verdict_counts(claims: pd.DataFrame) -> dict[str, int]:
    """How many claim rows got each verdict."""
    if claims.empty:
        return {}
    col = "verdict_corrected" if "verdict_corrected" in claims else "verdict"
    return {str(k): int(v) for k, v in claims[col].value_counts().items()}


VERDICT_SYMBOL = {
    "holds": "✓",
    "does not hold": "✗",
    "suggestive: holds": "(✓)",
    "suggestive: does not hold": "(✗)",
    "undecided": "?",
    "no data": "",
}


CLAIM_OVERVIEW_KEYS = ("section", "claim", "disturbance", "metric", "target", "baseline")


def claims_overview(claims: pd.DataFrame) -> pd.DataFrame:
    """One row per comparison, one column per task (``all`` last): the verdict at a glance.

    A row is a (section, claim, disturbance, metric, target, baseline); a cell is the verdict's
    symbol (✓ holds, ✗ does not hold, ? undecided) followed by P(better), or by the IQM for
    ``degrades`` rows, whose evidence is not a probability. Tasks a comparison has no data for
    are left empty. This is the "verdict per claim" of the README's Results.
    """
    keys = list(CLAIM_OVERVIEW_KEYS)
    if claims.empty:
        return pd.DataFrame(columns=keys)
    envs = sorted_envs(claims.loc[claims["env"] != "all", "env"])
    cols = envs + (["all"] if (claims["env"] == "all").any() else [])

    def cell(r: pd.Series) -> str:
        sym = VERDICT_SYMBOL.get(str(r.get("verdict_corrected", r["verdict"])), "?")
        if r["claim"] == "degrades":
            v = float(r["iqm_target"])
            return f"{sym} IQM {v:.0f}" if np.isfinite(v) else sym
        v = float(r["poi"])
        return f"{sym} {v:.2f}" if np.isfinite(v) else sym

    cells = claims.assign(cell=claims.apply(cell, axis=1))
    wide = cells.pivot_table(index=keys, columns="env", values="cell", aggfunc="first", sort=False)
    wide = wide.reindex(columns=cols).fillna("")
    wide.columns.name = None
    order = list(dict.fromkeys(map(tuple, claims[keys].to_numpy())))
    return wide.reindex(pd.MultiIndex.from_tuples(order, names=keys)).reset_index()


def claims_overview_markdown(overview: pd.DataFrame, title: str = "") -> str:
    """:func:`claims_overview` as markdown, with the comparison in one readable column."""
    if overview.empty:
        return f"{title}\n\n(no claims)" if title else "(no claims)"
    envs = [c for c in overview.columns if c not in CLAIM_OVERVIEW_KEYS]
    what = [
        (c if d in ("none", c) else f"{c} ({d})") + f": {m}, " + (f"{t} vs {b}" if b else t)
        for c, d, m, t, b in overview[list(CLAIM_OVERVIEW_KEYS[1:])].to_numpy()
    ]
    table = pd.concat(
        [
            pd.DataFrame({"section": overview["section"], "comparison": what}),
            overview[envs].reset_index(drop=True),
        ],
        axis=1,
    )
    head = f"{title}\n\n" if title else ""
    return head + markdown_table(table)


def effect_text(row: Any) -> str:
    """A row's relative effect as text: "+2.5% [-3.1%, +8.0%] (ratio)"; "" without one."""
    e = float(getattr(row, "effect", math.nan))
    if not np.isfinite(e):
        return ""
    return (
        f"{e:+.1%} [{float(row.effect_lo):+.1%}, {float(row.effect_hi):+.1%}] ({row.effect_kind})"
    )


def equivalence_text(row: Any) -> str:
    """A row's equivalence as text: its 90 % interval, the margin and the verdict after the
    family's correction (else the raw one): "[-1.2%, +6.3%] in +-10%: equivalent"."""
    e = float(getattr(row, "effect", math.nan))
    if not np.isfinite(e):
        return ""
    verdict = getattr(row, "equivalence_corrected", None) or row.equivalence
    return (
        f"[{float(row.effect_lo90):+.1%}, {float(row.effect_hi90):+.1%}] in "
        f"±{float(row.margin):.0%}: {verdict}"
    )


def comparison_in_words(row: Mapping[str, Any], measure: str = "final return") -> str:
    """A ratio comparison (a row of :func:`paper_repro.analysis.planned.planned_claims` with a
    relative effect) in plain words for a reader new to the study: the answer with P(better) and
    p; the effect in percent of the baseline's ``measure`` with its 90 % interval; and what that
    interval rules out, including whether the row is equivalent within its margin.

    Uses the verdict and equivalence after the family's correction where the row has them.
    Raises ValueError when the row has no finite effect (too few runs to compare)."""
    effect = float(row.get("effect", math.nan))
    if not math.isfinite(effect):
        raise ValueError(
            f"`{row.get('target')}` vs `{row.get('baseline')}` has no effect to put in words "
            "(fewer than one run per group, or a measure without a ratio)"
        )
    target, baseline = f"`{row['target']}`", f"`{row['baseline']}`"
    lo, hi, margin = (float(row[k]) for k in ("effect_lo90", "effect_hi90", "margin"))
    verdict = row.get("verdict_corrected") or row["verdict"]
    stats = f"P(better) = {float(row['poi']):.2f}, p = {float(row['p_value']):.2g}"
    answer = {
        "holds": f"**Yes**: {target} has the higher {measure} ({stats})",
        "does not hold": f"**No**: {target} has the lower {measure} ({stats})",
    }.get(
        verdict,
        f"**Undecided** which of {target} and {baseline} has the higher {measure} ({stats})",
    )
    size = (
        f"{target}'s {measure} differs from {baseline}'s by {effect:+.1%} "
        f"(90% interval {lo:+.1%} to {hi:+.1%})"
    )
    equivalent = (row.get("equivalence_corrected") or row.get("equivalence")) == "equivalent"
    if equivalent:
        rules = (
            f"inside ±{margin:.0%}: **equivalent**; the data rule out a gain or a loss larger "
            "than that"
        )
    else:
        if lo > 0:
            rules = f"the data rule out a loss, and a gain larger than {hi:.1%}"
        elif hi < 0:
            rules = f"the data rule out a gain, and a loss larger than {-lo:.1%}"
        else:
            rules = (
                f"the data rule out a gain larger than {hi:.1%} and a loss larger than {-lo:.1%}"
            )
        if lo >= margin or hi <= -margin:
            rules += f"; the whole interval lies beyond the margin of ±{margin:.0%}"
        elif lo < -margin or hi > margin:
            rules += f"; an effect of ±{margin:.0%} is not ruled out, so not shown equivalent"
        else:  # inside the margin, but the two one-sided tests do not both reject
            rules += f"; inside ±{margin:.0%}, but the two one-sided tests do not both reject"
    return f"{answer}; {size}: {rules}."


def claims_markdown(claims: pd.DataFrame, title: str = "") -> str:
    """The verdict table as markdown: one line per claim row, intervals as '[lo, hi]'."""

    def iv(p: float, lo: float, hi: float, digits: int) -> str:
        if not np.isfinite(p):
            return ""
        return f"{p:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"

    table = pd.DataFrame(
        {
            "section": claims["section"],
            "claim": claims["claim"],
            "env": claims["env"],
            "disturbance": claims["disturbance"],
            "metric": [
                f"{m} ({b} is better)" if b in ("higher", "lower") else f"{m} ({b} claimed)"
                for m, b in zip(claims["metric"], claims["better"], strict=True)
            ],
            "target vs baseline": claims["target"]
            + np.where(claims["baseline"] != "", " vs " + claims["baseline"], ""),
            "n": claims["n_target"].astype(str) + " / " + claims["n_baseline"].astype(str),
            "IQM target [95% CI]": [
                iv(*r, 1)
                for r in claims[["iqm_target", "iqm_target_lo", "iqm_target_hi"]].to_numpy(float)
            ],
            "IQM baseline [95% CI]": [
                iv(*r, 1)
                for r in claims[["iqm_baseline", "iqm_baseline_lo", "iqm_baseline_hi"]].to_numpy(
                    float
                )
            ],
            "P(better) [95% CI]": [
                iv(*r, 2) for r in claims[["poi", "poi_lo", "poi_hi"]].to_numpy(float)
            ],
            "rank test p": [
                "" if not np.isfinite(v) else f"{v:.3g}"
                for v in pd.to_numeric(claims["p_value"], errors="coerce")
            ],
            "effect [95% CI]": [effect_text(r) for r in claims.itertuples()],
            "equivalence (90% CI in margin)": [equivalence_text(r) for r in claims.itertuples()],
            "verdict": claims["verdict_text"],
        }
    )
    if "p_holm" in claims:  # the raw verdict and what the family's correction made of it
        table.insert(
            len(table.columns) - 1,
            "Holm p (family rows)",
            [
                "" if not np.isfinite(q) else f"{q:.3g} ({k})"
                for q, k in zip(
                    pd.to_numeric(claims["p_holm"], errors="coerce"),
                    claims["family_rows"],
                    strict=True,
                )
            ],
        )
        table.insert(len(table.columns) - 1, "raw verdict", claims["verdict"].to_numpy())
    head = f"{title}\n\n" if title else ""
    return head + markdown_table(table.reset_index(drop=True))


# -- the claims as figures: one figure per question ----------------------------------------------
METRIC_NAMES = {
    "best_ret_mean": "best-policy return",
    "best_ret_smooth": "best 10-epoch mean return",
    "final_ret": "final return",
    "ret_undisturbed": "undisturbed return",
    "ret_disturbed": "disturbed return",
    "drop": "drop",
    "norm_drop": "normalised drop",
    "dose": "dose",
    "vfr_critic": "VFR (critic)",
    "vfr_mc": "VFR (Monte Carlo)",
}
# section -> (title, the claims it shows, the column whose values make its panels)
CLAIM_FIGURES: dict[str, tuple[str, tuple[str, ...], str]] = {
    "return": (
        "Sec. 5.2: does CPPO learn a better policy?",
        ("return", "return_smoothed"),
        "metric",
    ),
    "robustness": (
        "Secs. 5.3-5.4, App. C: is CPPO more robust than PPO?",
        ROBUSTNESS_DISTURBANCES,
        "metric",
    ),
    "low_vfr": (
        "Secs. 5.3-5.4: do VPG and PG-CMDP have a low VFR and stay robust?",
        ("low_vfr",),
        "panel",
    ),
}


# What a figure of P(better) shows of the effect beside it (:func:`figure_effect_columns`).
FIGURE_EFFECT_COLUMNS = [
    "effect", "effect_lo", "effect_hi", "effect_lo90", "effect_hi90", "margin", "equivalence",
]  # fmt: skip


def figure_effect_columns(rows: pd.DataFrame) -> dict[str, Any]:
    """The :data:`FIGURE_EFFECT_COLUMNS` of claim rows, for a figure's cells: the relative
    effect with its intervals, the margin, and the equivalence after the family's correction
    (``equivalence_corrected``, else the raw one; "no data" for rows without an effect)."""
    eq = "equivalence_corrected" if "equivalence_corrected" in rows else "equivalence"
    out: dict[str, Any] = {
        c: (rows[c] if c in rows else np.nan) for c in FIGURE_EFFECT_COLUMNS[:-1]
    }
    out["equivalence"] = rows[eq] if eq in rows else "no data"
    return out


def claim_figure_cells(claims: pd.DataFrame, section: str) -> pd.DataFrame:
    """The cells of one claims figure (:data:`CLAIM_FIGURES`): columns ``panel`` (a metric, or
    for low VFR the VFR estimate or the disturbance's drop), ``row`` (a label unique within
    its panel: "target vs baseline", with the disturbance where the panel holds several),
    ``col`` (the task, or "all"), ``poi``, ``poi_lo``, ``poi_hi``, ``verdict``, ``emphasis``,
    and the effect's :data:`FIGURE_EFFECT_COLUMNS`."""
    _, kinds, _ = CLAIM_FIGURES[section]
    sub = claims[claims["claim"].isin(kinds)]
    cols = ["panel", "row", "col", "poi", "poi_lo", "poi_hi", "verdict", "emphasis"]
    cols += FIGURE_EFFECT_COLUMNS
    if sub.empty:
        return pd.DataFrame(columns=cols)
    pair = sub["target"] + " vs " + sub["baseline"]
    if section == "low_vfr":
        panel = np.where(
            sub["metric"] == "drop", sub["disturbance"] + " drop", sub["metric"].map(METRIC_NAMES)
        )
        row = pair
    elif section == "robustness":
        panel = sub["metric"].map(METRIC_NAMES)
        row = sub["disturbance"] + ": " + pair
    else:
        panel = sub["metric"].map(METRIC_NAMES)
        row = pair
    out = pd.DataFrame(
        {
            "panel": panel,
            "row": row,
            "col": sub["env"],
            "poi": sub["poi"],
            "poi_lo": sub["poi_lo"],
            "poi_hi": sub["poi_hi"],
            "verdict": sub["verdict_corrected"] if "verdict_corrected" in sub else sub["verdict"],
            "emphasis": sub["paper_emphasis"].astype(bool),
            **figure_effect_columns(sub),
        }
    )
    dup = out.duplicated(["panel", "row", "col"])
    if dup.any():
        raise ValueError(
            f"claims figure {section}: cells named twice: {out[dup].head(3).to_dict('records')}"
        )
    return out.reset_index(drop=True)


# The rows that answer "does the CVaR term raise the return?" per task (the front door's table)
TERM_TARGET, TERM_BASELINE = "cppo-code", "ppo"  # the algorithms whose cells the table compares
TERM_MEASURE = "final_ret"
TERM_COLUMNS = (
    "env", "disturbance", "metric", "comparison", "target", "baseline", "gamma_target", "gamma_baseline", "family",
    "exploratory", "n_target", "n_baseline", "poi", "p_value", "effect", "effect_lo90",
    "effect_hi90", "margin", "verdict_corrected", "equivalence_corrected",
)  # fmt: skip


def cvar_term_rows(
    claims: pd.DataFrame,
    cells: Mapping[tuple[str, str], tuple[str, float]],
    exploratory: Sequence[str] = (),
    metric: str = TERM_MEASURE,
) -> pd.DataFrame:
    """Per task, the rows of a study's claims table on ``metric`` (the final return by default;
    for a measure under disturbance, its rows under every disturbance) that say what the
    authors' CVaR term does: ``comparison`` "term" for a cell of :data:`TERM_TARGET` against one of
    :data:`TERM_BASELINE` at the same discount (only the CVaR term differs), "paper" for
    ``cppo-code`` against ``ppo`` as the paper compares them (each at its task's discount; on a
    task where the two discounts match the row is both, and is given once, as "term").

    Args:
        claims: the rows of :func:`paper_repro.analysis.planned.planned_claims` (per-task rows;
            pooled ``env == "all"`` rows are left out).
        cells: ``(env, cell) -> (algorithm, gamma)`` for every cell of the study on each task.
        exploratory: the families added after the study; their rows are marked.
        metric: the measure (a column value of ``claims["metric"]``).

    Returns:
        :data:`TERM_COLUMNS`, one row per (task, disturbance, comparison pair), "term" rows
        first on each task, a registered family's row before an exploratory one's when a pair
        is asked twice.
    """
    rows = []
    sel = claims[
        (claims["metric"] == metric)
        & ((claims["disturbance"] == UNDISTURBED) == (metric in TRAINING_MEASURES))
        & (claims["env"] != "all")
    ]
    for r in sel.to_dict("records"):
        env, target, baseline = r["env"], r["target"], r["baseline"]
        if (env, target) not in cells or (env, baseline) not in cells:
            continue  # a published number, or a cell the study does not train there
        (algo_t, gamma_t), (algo_b, gamma_b) = cells[env, target], cells[env, baseline]
        if (algo_t, algo_b) != (TERM_TARGET, TERM_BASELINE):
            continue
        matched = math.isclose(gamma_t, gamma_b)
        if not matched and (target, baseline) != (TERM_TARGET, TERM_BASELINE):
            continue  # two variants at two discounts: neither question
        rows.append(
            {
                **{k: r.get(k) for k in TERM_COLUMNS},
                "comparison": "term" if matched else "paper",
                "gamma_target": gamma_t,
                "gamma_baseline": gamma_b,
                "exploratory": r["family"] in set(exploratory),
            }
        )
    out = pd.DataFrame(rows, columns=list(TERM_COLUMNS))
    if out.empty:
        return out
    out = out.sort_values(
        ["comparison", "exploratory"], ascending=[False, True], kind="stable"
    ).drop_duplicates(["env", "disturbance", "target", "baseline"])
    order = {e: i for i, e in enumerate(dict.fromkeys(sel["env"]))}
    return out.sort_values(
        ["env", "comparison"], key=lambda s: s.map(order) if s.name == "env" else s,
        ascending=[True, False], kind="stable",
    ).reset_index(drop=True)  # fmt: skip
