"""Effect sizes, the equivalence verdict (two one-sided tests) and the smoothed best-policy
return: against hand computations, brute-force enumeration and simulations with a known truth."""

import math

import numpy as np
import pandas as pd
import pytest

from paper_repro.analysis import claims as C
from paper_repro.analysis import results as R
from paper_repro.analysis import stats as S


def brute_force_one_sided_u_p(x, y, alternative: str) -> float:
    """P(U* >= U) ("greater") or P(U* <= U) ("less") by enumeration."""
    from test_analysis import brute_force_u

    observed, us, _ = brute_force_u(x, y)
    if alternative == "greater":
        return float(np.mean(us >= observed - 1e-9))
    return float(np.mean(us <= observed + 1e-9))


def test_one_sided_mann_whitney_is_the_exact_one_sided_p():
    # By hand: x = [3, 4] above y = [1, 2]: U = 4, the largest of the 6 splits: P(U* >= 4) = 1/6.
    assert S.mann_whitney_p([3, 4], [1, 2], "greater") == pytest.approx(1 / 6)
    assert S.mann_whitney_p([3, 4], [1, 2], "less") == pytest.approx(1.0)
    rng = np.random.default_rng(11)
    for case in range(40):
        n, m = int(rng.integers(1, 6)), int(rng.integers(1, 6))
        x, y = rng.normal(0.5, 1.0, n), rng.normal(size=m)
        if case % 2:  # ties: the exact permutation path
            x, y = np.round(x), np.round(y)
        if np.unique(np.concatenate([x, y])).size == 1:
            continue
        for alt in ("greater", "less"):
            assert S.mann_whitney_p(x, y, alt) == pytest.approx(
                brute_force_one_sided_u_p(x, y, alt), rel=1e-9
            ), (x, y, alt)
    with pytest.raises(ValueError, match="alternative must be one of"):
        S.mann_whitney_p([1], [2], "bigger")


def test_one_sided_permutation_within_tasks_matches_mann_whitney_on_one_task():
    rng = np.random.default_rng(3)
    x, y = rng.normal(0.7, 1, 6), rng.normal(0, 1, 6)
    for alt in ("greater", "less"):
        perm = S.stratified_permutation_p({"a": x}, {"a": y}, n_perm=20000, alternative=alt)
        assert perm == pytest.approx(S.mann_whitney_p(x, y, alt), abs=0.015)
    # The two one-sided p-values cover the permutation distribution once, the observed value
    # twice: they sum to a little over 1, and x above y makes "greater" the small one.
    g = S.stratified_permutation_p({"a": x, "b": x}, {"a": y, "b": y}, alternative="greater")
    lt = S.stratified_permutation_p({"a": x, "b": x}, {"a": y, "b": y}, alternative="less")
    assert g < 0.1 < 0.9 < lt and 1.0 <= g + lt <= 1.1


def test_effect_point_estimates_by_hand():
    x, y = np.array([110.0, 120.0, 130.0]), np.array([100.0, 100.0, 100.0])
    # IQM of 3 values is their mean (floor(3/4) = 0 trimmed): 120 / 100 - 1 = 0.2.
    e = S.effect_interval(x, y, "ratio", n_boot=500)
    assert e.point == pytest.approx(0.2) and e.kind == "ratio"
    assert e.lo <= e.lo90 <= e.point <= e.hi90 <= e.hi
    # Two tasks: the geometric mean of the ratios 1.2 and 0.8, minus 1.
    e2 = S.effect_interval({"a": x, "b": y * 0.8}, {"a": y, "b": y}, "ratio", n_boot=200)
    assert e2.point == pytest.approx(math.sqrt(1.2 * 0.8) - 1)
    # A difference over a given scale: (120 - 100) / 400; by default over |IQM(y)| = 100.
    assert S.effect_interval(x, y, "difference", scale=400.0, n_boot=100).point == pytest.approx(
        0.05
    )
    assert S.effect_interval(x, y, "difference", n_boot=100).point == pytest.approx(0.2)
    # Over tasks: the mean of the relative differences 20/100 and -20/50.
    d = S.effect_interval(
        {"a": x, "b": y * 0.3}, {"a": y, "b": y * 0.5}, "difference", {"a": 100, "b": 50}, 100
    )
    assert d.point == pytest.approx((0.2 - 0.4) / 2)
    with pytest.raises(ValueError, match="needs positive values"):
        S.effect_interval([1.0, -1.0], [1.0, 2.0], "ratio")
    with pytest.raises(ValueError, match="must be positive"):
        S.effect_interval([1.0, 2.0], [0.0, 0.0], "difference")
    with pytest.raises(ValueError, match="kind must be one of"):
        S.effect_interval([1.0], [1.0], "log")


def test_the_effect_interval_covers_the_truth_at_about_its_level():
    rng = np.random.default_rng(8)
    covered = 0
    for _ in range(150):
        x, y = rng.normal(1100, 80, 20), rng.normal(1000, 80, 20)
        e = S.effect_interval(x, y, "ratio", n_boot=1000, seed=int(rng.integers(1 << 30)))
        covered += e.lo <= 0.1 <= e.hi
    assert 0.86 <= covered / 150 <= 1.0  # 95 % nominal; the percentile bootstrap runs a bit low


def test_equivalence_p_and_verdict_by_hand():
    y = np.arange(100.0, 110.0)
    # x = y: against 0.9 y every x is larger (U = 100 of 100, p = 1/C(20, 10)), against 1.1 y
    # every x is smaller (the same p): TOST p = 1 / 184756.
    assert S.equivalence_p(y, y, 0.1, "ratio") == pytest.approx(1 / math.comb(20, 10))
    assert S.equivalence_p(2 * y, y, 0.1, "ratio") == pytest.approx(1.0)  # x above 1.1 y
    # A difference: y +- 0.1 * |IQM(y)| (about 10.45) brackets y itself the same way.
    assert S.equivalence_p(y, y, 0.1, "difference") == pytest.approx(1 / math.comb(20, 10))
    assert S.equivalence_verdict(-0.05, 0.08, 10, 0.1, p_value=0.001) == "equivalent"
    assert S.equivalence_verdict(-0.05, 0.12, 10, 0.1, p_value=0.001) == "not shown"
    assert S.equivalence_verdict(-0.11, 0.02, 10, 0.1, p_value=0.001) == "not shown"
    assert S.equivalence_verdict(-0.05, 0.08, 10, 0.1, p_value=0.2) == "not shown"  # test disagrees
    assert S.equivalence_verdict(-0.05, 0.08, 2, 0.1, p_value=0.001) == "not shown"  # 2 seeds
    assert S.equivalence_verdict(math.nan, 0.08, 10) == "no data"
    with pytest.raises(ValueError, match="margin must be in"):
        S.equivalence_p(y, y, 1.5)


@pytest.mark.parametrize("seeds", [5, 10])
def test_equivalence_is_rare_at_the_margins_edge_and_absent_beyond(seeds):
    # A population with a 5 % spread: identical pairs should often be equivalent at 10 seeds,
    # pairs at the margin's edge (ratio 1.1) at most 5 % of the time (the size of the two
    # one-sided tests), and pairs 30 % apart never.
    pop = np.random.default_rng(1).normal(1000, 50, 40)
    rates = S.null_equivalence_rates(pop, seeds, (1.0, 1.1, 0.9, 1.3), n_pairs=200, n_boot=500)
    assert rates[1.1] <= 0.08 and rates[0.9] <= 0.08  # 5 % plus binomial noise of 200 pairs
    assert rates[1.3] == 0.0
    if seeds == 10:
        assert rates[1.0] >= 0.7  # the power: what "undecided" would have hidden
    assert rates[1.0] > rates[1.1]


def test_many_seeds_without_an_effect_are_equivalent_and_a_large_effect_is_not():
    rng = np.random.default_rng(4)
    y = rng.normal(2000, 150, 50)
    same = rng.normal(2000, 150, 50)
    e = S.effect_interval(same, y, "ratio", n_boot=2000)
    p = S.equivalence_p(same, y, 0.1, "ratio")
    assert S.equivalence_verdict(e.lo90, e.hi90, e.n_min, 0.1, p_value=p) == "equivalent"
    far = rng.normal(2600, 150, 50)  # 30 % better: decided, never equivalent
    e = S.effect_interval(far, y, "ratio", n_boot=2000)
    p = S.equivalence_p(far, y, 0.1, "ratio")
    assert S.equivalence_verdict(e.lo90, e.hi90, e.n_min, 0.1, p_value=p) == "not shown"
    assert e.lo > 0.2


def test_compare_gives_the_effect_of_each_measure_its_own_reference():
    rng = np.random.default_rng(0)
    rows = []
    for algo, level, drop in (("cppo", 1000.0, 100.0), ("ppo", 1000.0, 300.0)):
        for seed in range(6):
            r0 = level + rng.normal(0, 5)
            rows.append(
                {
                    "algo": algo, "env_id": "Hopper-v5", "seed": seed,
                    "ret_undisturbed": r0, "drop": drop + rng.normal(0, 5),
                    "ret_disturbed": r0 - drop,
                }
            )  # fmt: skip
    df = pd.DataFrame(rows)
    drop = C.compare(df, "drop", "cppo", "ppo", ["Hopper-v5"], False, n_boot=500)
    # The drop's difference (about -200) over ppo's undisturbed return (about 1000).
    assert drop["effect_kind"] == "difference"
    iqm_ppo_r0 = S.iqm(df.loc[df["algo"] == "ppo", "ret_undisturbed"])
    iqm_diff = S.iqm(df.loc[df["algo"] == "cppo", "drop"]) - S.iqm(
        df.loc[df["algo"] == "ppo", "drop"]
    )
    assert drop["effect"] == pytest.approx(iqm_diff / iqm_ppo_r0)
    assert drop["equivalence"] == "not shown"  # 20 % of the return: outside +-10 %
    ret = C.compare(df, "ret_disturbed", "cppo", "ppo", ["Hopper-v5"], True, n_boot=500)
    assert ret["effect_kind"] == "ratio"
    assert ret["effect"] == pytest.approx(
        S.iqm(df.loc[df["algo"] == "cppo", "ret_disturbed"])
        / S.iqm(df.loc[df["algo"] == "ppo", "ret_disturbed"])
        - 1
    )
    same = C.compare(df, "ret_undisturbed", "cppo", "ppo", ["Hopper-v5"], True, n_boot=500)
    assert same["equivalence"] == "equivalent"  # 0.5 % spread, 6 seeds: well inside 10 %
    # A return measure with a non-positive run falls back to a difference over |IQM(baseline)|.
    df.loc[0, "ret_disturbed"] = -5.0
    neg = C.compare(df, "ret_disturbed", "cppo", "ppo", ["Hopper-v5"], True, n_boot=200)
    assert neg["effect_kind"] == "difference"


def test_holm_corrects_the_equivalence_tests_within_each_family_on_their_own():
    base = {c: math.nan for c in C.CLAIM_COLUMNS}
    rows = []
    for fam, p_equiv in (("a", 0.01), ("a", 0.03), ("b", 0.03), ("primary", 0.04)):
        rows.append(
            {
                **base, "family": fam, "p_value": 0.5, "verdict": "undecided",
                "equivalence": "equivalent", "p_equiv": p_equiv, "n_target": 10,
                "n_baseline": 10,
            }
        )  # fmt: skip
    out = C.correct_families(pd.DataFrame(rows), uncorrected=("primary",))
    # Family a: Holm gives 0.02 and 0.03 (max(2 x 0.01, 1 x 0.03)); b alone: 0.03; primary kept.
    assert out["p_equiv_holm"].tolist() == pytest.approx([0.02, 0.03, 0.03, 0.04])
    assert out["equivalence_corrected"].tolist() == ["equivalent"] * 4
    rows[1]["p_equiv"] = 0.04
    rows[0]["p_equiv"] = 0.03
    out = C.correct_families(pd.DataFrame(rows))  # family a: 0.06 and 0.06
    assert out["equivalence_corrected"].tolist()[:2] == [S.SUGGESTIVE_EQUIVALENT] * 2
    assert out["verdict_corrected"].tolist() == ["undecided"] * 4  # the rank tests untouched


def test_best_smoothed_return_by_hand():
    ret = pd.Series([0.0, 10.0, 0.0, 100.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 50.0, 50.0])
    # Windows of 10: the first holds 110 (11.0), the second 110, the third 110, the fourth
    # 100 + 100 = 200 -> 20.0 (epochs 3-12).
    assert R.best_smoothed_return(ret) == pytest.approx(20.0)
    assert R.best_smoothed_return(ret, window=1) == 100.0  # the paper's maximum
    assert R.best_smoothed_return(pd.Series([1.0, math.nan, 3.0])) == pytest.approx(2.0)
    assert math.isnan(R.best_smoothed_return(pd.Series([], dtype=float)))
    # A spike lifts the maximum by its height, the smoothed measure by a tenth of it.
    steady = pd.Series(np.full(100, 1000.0))
    spiky = steady.copy()
    spiky[50] = 3000.0
    assert R.best_smoothed_return(spiky) - R.best_smoothed_return(steady) == pytest.approx(200)


def test_calibrate_equivalence_reports_every_task_seed_count_and_ratio():
    rng = np.random.default_rng(2)
    best = pd.DataFrame(
        {
            "algo": ["ppo"] * 8 + ["cppo"] * 8,
            "env_id": ["Hopper-v5"] * 16,
            "final_ret": np.r_[rng.normal(1000, 40, 8), rng.normal(1500, 60, 8)],
        }
    )
    pops = C.relative_populations(best)
    assert list(pops) == ["Hopper-v5"] and abs(pops["Hopper-v5"].mean() - 1) < 1e-12
    cal = C.calibrate_equivalence(best, seeds=(5,), n_pairs=40, n_boot=200)
    assert cal["ratio"].tolist() == list(C.EQUIVALENCE_CALIBRATION_RATIOS)
    assert (cal["equivalent"] <= 1).all() and cal.loc[cal["ratio"] == 1.3, "equivalent"].item() == 0


def test_the_claims_table_and_the_study_reading_show_the_effect_and_its_equivalence():
    from paper_repro.frontdoor import _study_reading

    row = {c: math.nan for c in C.CLAIM_COLUMNS}
    row.update(
        section="5.2", claim="return", env="Hopper-v5", disturbance="none", metric="final_ret",
        better="higher", target="a", baseline="b", n_target=10, n_baseline=10, verdict="undecided",
        verdict_text="undecided at 10 seeds", effect_kind="ratio", effect=0.025, effect_lo=-0.03,
        effect_hi=0.09, effect_lo90=-0.024, effect_hi90=0.081, margin=0.1, p_equiv=0.01,
        equivalence="equivalent", equivalence_corrected="equivalent",
    )  # fmt: skip
    md = C.claims_markdown(pd.DataFrame([row]))
    assert "+2.5% [-3.0%, +9.0%] (ratio)" in md
    assert "[-2.4%, +8.1%] in ±10%: equivalent" in md
    # The study read in words from its summary's rows: robustness as the paper compares it
    # (2 disturbed returns hold, no drop), the range of the term's effect on the drops.
    rows = []
    for fam, t, b in (("S3 robustness", "cppo-code", "ppo"), ("S2 robustness", "cppo-code", "p9")):
        for d, v in (("mass", "holds"), ("noise", "holds"), ("fgsm", "undecided")):
            for m in ("ret_disturbed", "drop"):
                rows.append(
                    {"family": fam, "target": t, "baseline": b, "disturbance": d, "metric": m,
                     "verdict_corrected": v if m == "ret_disturbed" else "undecided",
                     "effect_lo90": -0.12 if d == "mass" else -0.05, "effect_hi90": 0.07,
                     "equivalence_corrected": "not shown", "p_value": 0.5}
                )  # fmt: skip
    text = "\n".join(
        _study_reading({"rows": rows, "undisturbed": {"cppo-code": 3000, "ppo": 2200}})
    )
    assert (
        "a higher return under 2 of 6 disturbances" in text
        and "(undisturbed: 3000 against 2200)" in text
    )
    assert "a smaller drop under 0 of 6" in text
    assert "within -12% to +7% of the undisturbed return" in text and "none is shown" in text
    assert _study_reading({}) == []


def test_a_comparison_in_words_says_what_its_interval_rules_out_on_each_side():
    rng = np.random.default_rng(8)

    def row(ratio: float, seeds: int, spread: float) -> dict:
        df = pd.DataFrame(
            [
                {"algo": a, "env_id": "Ant-v5", "seed": s, "final_ret": v}
                for a, r in (("cppo-code", ratio), ("ppo", 1.0))
                for s, v in enumerate(rng.normal(2000 * r, spread, seeds))
            ]
        )
        compared = C.compare(df, "final_ret", "cppo-code", "ppo", ["Ant-v5"], True, n_boot=500)
        return {**compared, "target": "cppo-code", "baseline": "ppo"}

    same = row(1.0, 40, 100.0)
    words = C.comparison_in_words(same)
    assert same["equivalence"] == "equivalent" and same["verdict"] == "undecided"
    assert words.startswith("**Undecided** which of `cppo-code` and `ppo`")
    assert "**equivalent**" in words and f"{same['effect']:+.1%}" in words
    better = row(1.3, 10, 100.0)
    words = C.comparison_in_words(better)
    assert better["verdict"] == "holds" and better["effect_lo90"] > 0.1
    assert words.startswith("**Yes**: `cppo-code` has the higher final return")
    assert "rule out a loss" in words and "lies beyond the margin of ±10%" in words
    assert "**equivalent**" not in words
    worse = row(0.7, 10, 100.0)
    words = C.comparison_in_words(worse, measure="disturbed return")
    assert words.startswith("**No**: `cppo-code` has the lower disturbed return")
    assert "rule out a gain, and a loss larger than" in words
    noisy = row(1.0, 3, 800.0)  # 3 seeds with a 40 % spread: wide on both sides
    words = C.comparison_in_words(noisy)
    assert noisy["effect_lo90"] < -0.1 and noisy["effect_hi90"] > 0.1
    assert "an effect of ±10% is not ruled out, so not shown equivalent" in words
    assert f"loss larger than {-noisy['effect_lo90']:.1%}" in words
    with pytest.raises(ValueError, match="no effect to put in words"):
        C.comparison_in_words({**noisy, "effect": math.nan})


def test_a_study_of_several_tasks_meets_lites_verdict_of_each_rows_own_task_never_its_pool():
    def row(family, env, metric, verdict, baseline="ppo"):
        return {
            "family": family, "env": env, "target": "cppo-code", "baseline": baseline,
            "disturbance": "none", "metric": metric, "verdict_corrected": verdict,
        }  # fmt: skip

    study = pd.DataFrame(
        [
            row("S1", "Ant-v5", "final_ret", "holds"),
            row("S1", "Walker2d-v5", "final_ret", "undecided"),
            row("S1", "Swimmer-v5", "final_ret", "does not hold"),
            row("primary", "all", "final_ret", "holds"),  # pooled over three tasks
            row("S5", "Ant-v5", "best_ret_mean", "undecided", baseline="paper:cppo"),
        ]
    )
    lite = pd.DataFrame(
        [
            row("x", "Ant-v5", "final_ret", "undecided"),
            row("x", "Walker2d-v5", "final_ret", "holds"),
            row("x", "Swimmer-v5", "final_ret", "holds"),
            row("x", "all", "final_ret", "holds"),  # lite's pool is of five tasks
            row("x", "Hopper-v5", "final_ret", "does not hold"),
        ]
    )
    both = C.compare_with_lite(study, lite, env=None)
    assert list(both.columns) == C.LITE_COMPARISON_COLUMNS
    assert dict(zip(both["env"], both["outcome"], strict=True)) == {
        "Ant-v5": "decides",
        "Walker2d-v5": "no longer decided",
        "Swimmer-v5": "overturns",
    }
    words = C.lite_outcome_rows(both)
    assert words["overturns"] == [
        "cppo-code vs ppo: Swimmer final return (lite: holds, now: does not hold)"
    ]
    # One task named: every study row is read as that task's (the single-task studies).
    one = C.compare_with_lite(study, lite, env="Hopper-v5")
    assert set(one["lite_verdict"]) == {"does not hold"} and len(one) == 4
    assert set(one["env"]) == {"Hopper-v5"}
    assert list(one["outcome"]) == ["overturns", "no longer decided", "confirms", "overturns"]
    assert C.lite_outcome_rows(one)["overturns"] == [
        "cppo-code vs ppo: final return (lite: does not hold, now: holds), final return "
        "(lite: does not hold, now: holds)"
    ]


def test_the_rows_of_a_study_of_several_tasks_are_named_with_their_task():
    def row(env, verdict, baseline="ppo", p=0.01):
        return {
            "family": "S", "env": env, "target": "cppo-code", "baseline": baseline,
            "disturbance": "none", "metric": "final_ret", "verdict_corrected": verdict,
            "iqm_target": 10.0, "iqm_baseline": 20.0, "poi": 0.1, "p_value": p,
            "effect": math.nan,
        }  # fmt: skip

    several = pd.DataFrame([row("Ant-v5", "holds"), row("all", "holds"), row("Swimmer-v5", "x")])
    assert C.decided_rows(several)["S"] == [
        "cppo-code vs ppo, final return on Ant: holds",
        "cppo-code vs ppo, final return over the tasks: holds",
    ]
    one = several.assign(env="Hopper-v5")
    assert C.decided_rows(one)["S"] == ["cppo-code vs ppo, final return: holds"] * 2
    # Against a published number with too few runs for Welch's test: said so, no "nan".
    paper = pd.DataFrame([row("Ant-v5", "undecided", "paper:cppo", math.nan), row("Ant-v5", "x")])
    (first, _) = C.family_numbers(paper, "S")
    assert first == (
        "cppo-code vs the paper's cppo, final return: the paper's mean 20; too few runs for "
        "Welch's test; undecided"
    )


def test_a_spearman_row_is_named_by_its_two_measures_not_by_an_empty_comparison():
    # A dose row has no target or baseline; it reads as the two measures across the cell's runs.
    def row(env, rho, p, verdict):
        return {
            "family": "S6", "kind": "spearman", "cells": "cppo-code", "x": "dose", "env": env,
            "target": "", "baseline": "", "disturbance": "none", "metric": "norm_drop",
            "n_target": 10 if env == "all" else 3, "rho": rho, "p_value": p,
            "verdict_corrected": verdict, "iqm_target": math.nan, "iqm_baseline": math.nan,
            "poi": math.nan, "effect": math.nan,
        }  # fmt: skip

    rows = pd.DataFrame(
        [row("Ant-v5", -0.5, 0.67, "undecided"), row("all", 0.87, 0.002, "does not hold")]
    )
    assert C.decided_rows(rows)["S6"] == [
        "cppo-code runs, dose against normalised drop over the tasks: does not hold"
    ]
    assert C.family_numbers(rows, "S6") == [
        "cppo-code runs, dose against normalised drop on Ant: rho = -0.50 across 3 runs, "
        "p = 0.67; undecided",
        "cppo-code runs, dose against normalised drop over the tasks: rho = +0.87 across 10 "
        "runs, p = 0.002; does not hold",
    ]
    assert not any(" vs ," in s for s in C.family_numbers(rows, "S6"))


def test_within_task_spearman_ignores_what_the_task_sets_and_finds_what_varies_inside_it():
    from scipy import stats as st

    from paper_repro.analysis.stats import spearman_permutation_p, within_strata_spearman

    rng = np.random.default_rng(5)
    tasks = np.repeat([0, 1, 2], 6)
    false_alarms, pooled_alarms = 0, 0
    for _ in range(40):
        # The task sets both measures (a higher dose and a larger drop); inside a task, none.
        x = 3.0 * tasks + rng.normal(size=tasks.size)
        y = 3.0 * tasks + rng.normal(size=tasks.size)
        rho, p = within_strata_spearman(x, y, tasks, n_perm=2000, seed=1)
        false_alarms += p < 0.05
        pooled_alarms += spearman_permutation_p(x, y, n_perm=2000) < 0.05
        # A constant added to a task's x and y changes nothing; so does the task's order.
        shifted = within_strata_spearman(x + 7 * tasks, y - 5 * tasks, tasks, n_perm=2000, seed=1)
        assert shifted == pytest.approx((rho, p))
    assert pooled_alarms == 40  # the pooled test reads the tasks as a dose effect
    assert false_alarms <= 8  # 5 % expected; 8 of 40 has probability < 0.01 under the null
    # A real within-task relation (more x, less y) is found, with its sign.
    x = rng.normal(size=tasks.size) + 3.0 * tasks
    y = -x + 0.3 * rng.normal(size=tasks.size) + 6.0 * tasks
    rho, p = within_strata_spearman(x, y, tasks, n_perm=2000)
    assert rho < -0.8 and p < 0.01
    # One stratum: Spearman's rho itself.
    one = np.zeros(8)
    a, b = rng.normal(size=8), rng.normal(size=8)
    assert within_strata_spearman(a, b, one, n_perm=500)[0] == pytest.approx(
        st.spearmanr(a, b).statistic
    )
    # Strata of one point add nothing; too few points left: NaN; mismatched lengths: an error.
    assert math.isnan(within_strata_spearman([1, 2, 3], [3, 1, 2], [0, 1, 2])[0])
    with pytest.raises(ValueError, match="differ in length"):
        within_strata_spearman([1, 2, 3], [1, 2], [0, 0, 0])


def test_a_pooled_row_names_each_tasks_runs_when_a_partial_grid_has_unequal_tasks():
    # A pooled row's n_target is the smallest task's count; the label must not pass it off as
    # every task's (Ant 7 seeds against 6 elsewhere in an interim look).
    assert C.pooled_runs_label({"Ant-v5": 6, "Walker2d-v5": 6}) == "6 runs against 6 per task"
    unequal = C.pooled_runs_label({"Ant-v5": 7, "HalfCheetah-v5": 6, "Walker2d-v5": 6})
    assert unequal == "runs per cell: Ant 7, HalfCheetah 6, Walker2d 6"
    with pytest.raises(ValueError, match="at least one task"):
        C.pooled_runs_label({})
