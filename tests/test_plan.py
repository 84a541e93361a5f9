"""A study's analysis plan in its profile ([analysis]): parsing with clear errors, expansion into
planned rows, the new profile keys (env_algos, job_order), and the planned rows computed on the
shipped paper-hopper runs against its committed claims table, and a plan kept beside its profile."""

import dataclasses
import math

import numpy as np
import pandas as pd
import pytest

from paper_repro.analysis import results as R
from paper_repro.analysis import tables as T
from paper_repro.analysis.planned import planned_claims
from paper_repro.plan import Plan, PlannedRow, parse_plan
from paper_repro.profiles import PROFILES_DIR, load_plan, load_profile, parse_profile

ALGOS = ("ppo", "cppo-code", "ppo-gamma0.999")
ENVS = ("Hopper-v5", "Swimmer-v5")
DISTS = ("none", "mass", "noise")


def plan_of(*rows, margin=0.1):
    return parse_plan({"margin": margin, "rows": list(rows)}, ALGOS, ENVS, DISTS)


def test_a_row_spec_expands_per_env_measure_and_disturbance():
    plan = plan_of(
        {"family": "S1", "target": "cppo-code", "baseline": "ppo", "envs": list(ENVS),
         "measures": ["ret_disturbed", "drop"], "disturbances": ["mass", "noise"]},
        {"family": "primary", "target": "cppo-code", "baseline": "ppo", "envs": list(ENVS),
         "pooled": True, "measures": ["final_ret"]},
    )  # fmt: skip
    s1 = [r for r in plan.rows if r.family == "S1"]
    assert len(s1) == 2 * 2 * 2 and {r.env for r in s1} == set(ENVS)
    assert {r.higher_is_better for r in s1 if r.metric == "drop"} == {False}
    (primary,) = [r for r in plan.rows if r.family == "primary"]
    assert primary.env == "all" and primary.envs == ENVS
    assert plan.families == ["S1", "primary"] and plan.margin == 0.1


@pytest.mark.parametrize(
    "spec, message",
    [
        ({"family": "S", "target": "cppo-code", "baseline": "trpo", "envs": ["Hopper-v5"],
          "measures": ["final_ret"]}, "'trpo' is not trained on Hopper-v5"),
        ({"family": "S", "target": "ppo", "baseline": "cppo-code", "envs": ["Ant-v5"],
          "measures": ["final_ret"]}, "env 'Ant-v5' is not in the profile's envs"),
        ({"family": "S", "target": "ppo", "baseline": "cppo-code", "envs": ["Hopper-v5"],
          "measures": ["retrun"]}, "unknown measure 'retrun'"),
        ({"family": "S", "target": "ppo", "baseline": "cppo-code", "envs": ["Hopper-v5"],
          "measures": ["drop"]}, "drop needs a disturbance"),
        ({"family": "S", "target": "ppo", "baseline": "cppo-code", "envs": ["Hopper-v5"],
          "measures": ["final_ret"], "disturbances": ["fgsm"]}, "'fgsm' is not evaluated"),
        ({"family": "S", "kind": "trend", "cells": ["ppo"], "envs": ["Hopper-v5"],
          "measures": ["norm_drop"]}, "at least two ordered cells"),
        ({"family": "S", "kind": "paper", "target": "ppo", "baseline": "ppo",
          "envs": ["Hopper-v5"], "measures": ["best_ret_mean"]}, "baseline must be paper:"),
        ({"family": "S", "kind": "spearman", "cells": ["ppo"], "x": "vfr", "envs": ["Hopper-v5"],
          "measures": ["norm_drop"]}, "x must be a measure"),
        ({"family": "S", "kind": "anova", "envs": ["Hopper-v5"], "measures": ["final_ret"]},
         "kind must be one of"),
        ({"family": "S", "target": "ppo", "baseline": "cppo-code", "envs": ["Hopper-v5"],
          "measures": ["final_ret"], "seeds": 3}, "unknown key"),
    ],
)  # fmt: skip
def test_a_wrong_row_spec_is_refused_naming_what_is_wrong(spec, message):
    with pytest.raises(ValueError, match=message):
        plan_of(spec)


def test_the_primary_family_must_be_one_test_and_the_margin_a_fraction():
    row = {"family": "primary", "target": "cppo-code", "baseline": "ppo", "envs": list(ENVS),
           "measures": ["final_ret"]}  # fmt: skip
    with pytest.raises(ValueError, match="must be one test; the plan gives it 2"):
        plan_of(row)
    with pytest.raises(ValueError, match=r"margin must be a number in \(0, 1\)"):
        plan_of({**row, "pooled": True}, margin=10)
    pooled = {"margin": 0.1, "rows": [{**row, "pooled": True}]}
    assert not parse_plan(pooled, ALGOS, ENVS, DISTS).margin_set_after  # registered by default
    after = parse_plan({**pooled, "margin_set_after": True}, ALGOS, ENVS, DISTS)
    assert after.margin_set_after
    with pytest.raises(ValueError, match="margin_set_after must be true or false; got 'yes'"):
        parse_plan({**pooled, "margin_set_after": "yes"}, ALGOS, ENVS, DISTS)


def test_env_algos_and_job_order_shape_the_grid():
    base = {
        "algos": ["ppo", "cppo-code", "ppo-gamma0.999"],
        "envs": ["Hopper-v5", "Swimmer-v5"],
        "seeds": [0, 1],
        "total_steps": 8000,
        "variants": {"ppo-gamma0.999": {"algo": "ppo", "overrides": {"gamma": 0.999}}},
        "env_algos": {"Hopper-v5": ["cppo-code", "ppo"]},
        "job_order": "seed",
    }
    prof = parse_profile(base)
    keys = [j.key for j in prof.jobs()]
    assert keys == [
        "cppo-code/Hopper-v5/seed0", "ppo/Hopper-v5/seed0",
        "ppo/Swimmer-v5/seed0", "cppo-code/Swimmer-v5/seed0", "ppo-gamma0.999/Swimmer-v5/seed0",
        "cppo-code/Hopper-v5/seed1", "ppo/Hopper-v5/seed1",
        "ppo/Swimmer-v5/seed1", "cppo-code/Swimmer-v5/seed1", "ppo-gamma0.999/Swimmer-v5/seed1",
    ]  # fmt: skip
    by_env = parse_profile({**base, "job_order": "env"}).jobs()
    assert [j.env_id for j in by_env] == ["Hopper-v5"] * 4 + ["Swimmer-v5"] * 6
    with pytest.raises(ValueError, match="job_order must be one of"):
        parse_profile({**base, "job_order": "random"})
    with pytest.raises(ValueError, match="'trpo', which is not in algos"):
        parse_profile({**base, "env_algos": {"Hopper-v5": ["trpo"]}})
    with pytest.raises(ValueError, match=r"trained on no env"):
        parse_profile({**base, "env_algos": {"Hopper-v5": ["ppo"], "Swimmer-v5": ["ppo"]}})


def test_the_study_profiles_parse_and_their_plans_have_the_declared_families():
    rest = load_profile("paper-rest")
    assert len(rest.jobs()) == 100 and rest.job_order == "seed"
    # Seed by seed, the primary cells first within a seed: every prefix of whole seeds is
    # balanced, and the first jobs of a seed are the primary's.
    first = [j.key for j in rest.jobs()[:6]]
    assert all(k.split("/")[0] in ("cppo-code", "ppo") for k in first)
    assert all(k.endswith("seed0") for k in first)
    counts = pd.Series([r.family for r in rest.plan.rows]).value_counts().to_dict()
    assert counts == {
        "S2 robustness where the term acts": 48,
        "S3 Swimmer, the CVaR term at a matched discount": 26,
        "S4 Swimmer, the discount": 16,
        "S1 return per task": 12,
        "S5 the paper's numbers": 8,
        "S6 dose": 4,
        "primary": 1,
    }
    (primary,) = [r for r in rest.plan.rows if r.family == "primary"]
    assert primary.envs == ("Ant-v5", "HalfCheetah-v5", "Walker2d-v5")
    assert (primary.target, primary.baseline, primary.metric) == ("cppo-code", "ppo", "final_ret")
    # The authors' per-env settings, and their discounts: matched (0.99) on the three primary
    # tasks, 0.999 on Swimmer; the variants change the discount only.
    from paper_repro.algos.configs import CPPO_CODE_ENV_DEFAULTS
    from paper_repro.config import make_config

    for j in rest.jobs():
        cfg = make_config(j.algo, {**j.overrides, "env_id": j.env_id, "seed": j.seed})
        swimmer_cppo = j.label == "cppo-code" and j.env_id == "Swimmer-v5"
        want = 0.999 if j.label == "ppo-gamma0.999" or swimmer_cppo else 0.99
        assert cfg.gamma == want, j.key
        if j.algo == "cppo-code":
            authors = CPPO_CODE_ENV_DEFAULTS[j.env_id.split("-")[0]]
            for k, v in authors.items():
                if k != "gamma":
                    assert getattr(cfg, k) == v, (j.key, k)
        assert cfg.total_steps == 3_000_000 and cfg.seed in range(10)
    assert (PROFILES_DIR / "paper-rest.toml").is_file()


def test_the_shipped_study_table_is_what_its_plan_file_computes_on_its_runs():
    """profiles/plans/paper-hopper.toml on the committed paper-hopper runs gives the committed
    claims table, row for row: every quantity that does not depend on the bootstrap's
    replicates (the table has 10,000; this test 500)."""
    results = PROFILES_DIR.parent / "results" / "paper-hopper"
    plan = load_profile("paper-hopper").plan
    best, none = R.load_best(results), R.load_eval(results, "none")
    robust = pd.concat(
        [T.robustness_table(R.load_eval(results, d), none) for d in plan.disturbances],
        ignore_index=True,
    )
    got = planned_claims(plan, {"best": best, "robust": robust}, n_boot=500)
    want = pd.read_csv(PROFILES_DIR.parent / "figures" / "paper-hopper" / "paper_hopper_claims.csv")
    cols = ["family", "target", "baseline", "disturbance", "metric", "statement", "n_target",
            "n_baseline", "iqm_target", "iqm_baseline", "p_value", "p_holm", "effect",
            "family_rows"]  # fmt: skip
    assert len(want) == len(plan.rows) == 72
    pd.testing.assert_frame_equal(got[cols], want[cols], check_dtype=False)
    # A Welch row reads the paper's Table 1; statements are the plan's, family by family.
    assert set(got.loc[got["baseline"].str.startswith("paper:"), "claim"]) == {"paper_number"}
    for fam, text in plan.statements.items():
        assert set(got.loc[got["family"] == fam, "statement"]) == {text}


def _write_profile(folder, name, analysis=None, plan_file=None):
    base = (PROFILES_DIR / "smoke.toml").read_text()
    (folder / f"{name}.toml").write_text(base + (analysis or ""))
    if plan_file is not None:
        (folder / "plans").mkdir(exist_ok=True)
        (folder / "plans" / f"{name}.toml").write_text(plan_file)
    return folder / f"{name}.toml"


def test_a_profile_keeps_its_plan_beside_it_but_never_two_plans(tmp_path):
    smoke = load_profile("smoke")
    algo, env = smoke.algos[0], smoke.envs[0]
    other = next(a for a in smoke.algos if a != algo)
    table = (
        '[analysis]\nexploratory = ["E1 later (exploratory)"]\n'
        '[analysis.statements]\n"primary" = "the first beats the second"\n'
        f'[[analysis.rows]]\nfamily = "primary"\ntarget = "{algo}"\nbaseline = "{other}"\n'
        f'envs = ["{env}"]\nmeasures = ["final_ret"]\n'
        f'[[analysis.rows]]\nfamily = "E1 later (exploratory)"\ntarget = "{other}"\n'
        f'baseline = "{algo}"\nenvs = ["{env}"]\nmeasures = ["best_ret_mean"]\n'
    )
    plan = load_profile(_write_profile(tmp_path, "beside", plan_file=table)).plan
    assert plan.families == ["primary", "E1 later (exploratory)"]
    assert plan.exploratory == ("E1 later (exploratory)",) and plan.cells == (algo, other)
    assert plan.statements == {"primary": "the first beats the second"}
    with pytest.raises(ValueError, match="one plan per study"):
        load_profile(_write_profile(tmp_path, "both", analysis=table, plan_file=table))
    with pytest.raises(ValueError, match=r"must hold only an \[analysis\] table"):
        load_profile(_write_profile(tmp_path, "extra", plan_file=table + "[overrides]\n"))
    wrong = table.replace('exploratory = ["E1 later (exploratory)"]', 'spelled_out = ["S9"]')
    with pytest.raises(ValueError, match="'S9' is not a family of the plan's rows"):
        load_profile(_write_profile(tmp_path, "unknown", plan_file=wrong))
    with pytest.raises(ValueError, match="declares no analysis plan"):
        load_plan("smoke")


def test_trend_and_spearman_rows_decide_by_p_and_the_claimed_sign():
    rng = np.random.default_rng(0)
    cells = ["zero", "low", "high"]
    rows = []
    for level, cell in enumerate(cells):
        for seed in range(8):
            v = 0.5 - 0.1 * level + rng.normal(0, 0.02)
            rows.append(
                {"algo": cell, "env_id": "Hopper-v5", "seed": seed, "run_dir": f"{cell}{seed}",
                 "norm_drop": v, "vfr_mc_099": 100 * v + rng.normal(0, 0.5)}
            )  # fmt: skip
    frame = pd.DataFrame(rows)
    plan = Plan(
        0.1,
        (
            PlannedRow("primary", "trend", "", "", ("Hopper-v5",), "none", "norm_drop", False, tuple(cells)),
            PlannedRow("S", "spearman", "", "", ("Hopper-v5",), "none", "norm_drop", True, tuple(cells), "vfr_mc_099"),
            PlannedRow("S", "spearman", "", "", ("Hopper-v5",), "none", "norm_drop", False, tuple(cells), "vfr_mc_099"),
        ),
    )  # fmt: skip
    out = planned_claims(
        plan, {"best": frame, "robust": frame.iloc[0:0], "norm_drop": frame, "risk": frame}
    )
    trend, pos, neg = out.to_dict("records")
    assert trend["verdict"] == "holds" and trend["rho"] < -0.9  # falls with the level
    assert (trend["target"], trend["baseline"]) == ("high", "zero")
    assert trend["effect"] == pytest.approx(
        np.quantile(frame.loc[frame.algo == "high", "norm_drop"], [0.5]).item() - 0.5, abs=0.05
    )
    assert pos["verdict"] == "holds" and neg["verdict"] == "does not hold" and pos["rho"] > 0.9
    assert math.isfinite(pos["p_value"]) and pos["p_value"] < 1e-3
    # A run measure's rows are the plan's own, not Sec. 5.2's return claim.
    assert {(r["claim"], r["section"]) for r in (trend, pos, neg)} == {("norm_drop", "plan")}


def test_the_dose_study_trains_the_pilots_picks_and_its_plan_orders_them_by_dose():
    import json

    repo = PROFILES_DIR.parent
    prof = load_profile("dose-hopper")
    picked = json.loads((repo / "figures" / "dose_pilot_summary.json").read_text())["picked"]
    by_target = {round(p["target"], 2): p for p in picked}
    for label, target in (
        ("cppo-code-dose02", 0.02),
        ("cppo-code-dose10", 0.1),
        ("cppo-code-dose30", 0.3),
    ):
        assert prof.base_algo(label) == "cppo-code"
        assert prof.variants[label].overrides == {"nu_delay": by_target[target]["nu_delay"]}
    assert prof.variants["ppo-gamma0.999"].overrides == {"gamma": 0.999}
    (primary,) = [r for r in prof.plan.rows if r.family == "primary"]
    assert primary.kind == "trend" and primary.metric == "norm_drop"
    assert primary.cells == ("ppo-gamma0.999", "cppo-code", "cppo-code-dose02",
                             "cppo-code-dose10", "cppo-code-dose30")  # fmt: skip
    # The levels rise with nu_delay (the authors' cppo-code is 0.3) and all run at gamma 0.999.
    from paper_repro.config import make_config

    cfgs = {
        j.label: make_config(j.algo, {**j.overrides, "env_id": j.env_id, "seed": j.seed})
        for j in prof.jobs()
        if j.seed == 0
    }
    nus = [cfgs[c].nu_delay for c in primary.cells[1:]]
    assert nus == sorted(nus) and nus[0] == 0.3 and len(set(nus)) == 4
    assert {c.gamma for c in cfgs.values()} == {0.999}
    assert len(prof.jobs()) == 50 and prof.seeds == tuple(range(10))
    # Seed by seed: the five levels of seed k before any run of seed k + 1.
    assert [j.seed for j in prof.jobs()] == sorted(j.seed for j in prof.jobs())


def test_a_pooled_spearman_row_is_read_again_within_tasks_where_the_task_sets_both_measures():
    from paper_repro.analysis.planned import spearman_scatter_data, within_task_spearman

    rng = np.random.default_rng(3)
    rows = []
    for t, env in enumerate(("Ant-v5", "HalfCheetah-v5", "Walker2d-v5")):
        for seed in range(6):
            # The task sets dose and drop together; within a task, more dose, less drop.
            dose = 0.05 * t + 0.01 * rng.normal()
            rows.append(
                {"algo": "cppo-code", "env_id": env, "seed": seed, "run_dir": f"{env}{seed}",
                 "dose": dose, "norm_drop": 0.3 * t - 2.0 * (dose - 0.05 * t)}
            )  # fmt: skip
    rows.append({**rows[0], "algo": "ppo", "seed": 9, "run_dir": "ppo", "dose": 9.0})
    frame = pd.DataFrame(rows)
    pooled = PlannedRow(
        "S6", "spearman", "", "", ("Ant-v5", "HalfCheetah-v5", "Walker2d-v5"), "none",
        "norm_drop", False, ("cppo-code",), "dose",
    )  # fmt: skip
    per_task = dataclasses.replace(pooled, envs=("Ant-v5",))
    frames = {"best": frame, "robust": frame.iloc[0:0], "norm_drop": frame, "dose": frame}
    plan = Plan(0.1, (per_task, pooled))
    claims = planned_claims(plan, frames)
    assert claims.iloc[1]["rho"] > 0.6 and claims.iloc[1]["verdict"] == "does not hold"
    (within,) = within_task_spearman(plan, frames)  # the pooled row only
    assert within["rho"] == pytest.approx(-1.0) and within["p"] < 0.001
    assert (within["n"], within["tasks"], within["x"], within["metric"]) == (
        18,
        3,
        "dose",
        "norm_drop",
    )  # the ppo run is not one of the row's cells
    points, by_task, note = spearman_scatter_data(pooled, frames, claims, [within])
    assert len(points) == 18 and set(points["algo"]) == {"cppo-code"}  # one point per cppo run
    assert points.groupby("env_id").size().to_dict() == dict.fromkeys(
        ("Ant-v5", "HalfCheetah-v5", "Walker2d-v5"), 6
    )
    ant = frame[(frame["env_id"] == "Ant-v5") & (frame["algo"] == "cppo-code")]
    assert sorted(points.loc[points["env_id"] == "Ant-v5", "x"]) == sorted(ant["dose"])
    # Only Ant has a per-task row in this plan; its rho is the planned row's.
    assert by_task == {"Ant-v5": (pytest.approx(claims.iloc[0]["rho"]), 6)}
    assert f"ρ = {claims.iloc[1]['rho']:+.2f}" in note and "Within tasks" in note
    assert "ρ = -1.00" in note  # the within-task reading, opposite in sign to the pooled one
    _, _, bare = spearman_scatter_data(pooled, frames, claims)
    assert "Pooled" in bare and "Within" not in bare
