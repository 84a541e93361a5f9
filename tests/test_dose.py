"""The dose of the authors' CVaR term and the dose-response trend test: the Jonckheere-Terpstra
test against hand enumeration and simulated monotone and flat responses, the pilot's rule, the
pilot and study profiles, and the pilot notebook on a tiny real pilot."""

import itertools
import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from paper_repro.analysis import dose as D
from paper_repro.analysis import stats as S
from paper_repro.profiles import load_profile

NOTEBOOK_DIR = Path(__file__).resolve().parent.parent / "notebooks"


def brute_force_jt_p(groups) -> float:
    """Two-sided p over every assignment of the pooled values to groups of the same sizes."""
    pool = np.concatenate([np.asarray(g, float) for g in groups])
    sizes = [len(g) for g in groups]
    centre = (
        sum(sizes[i] * sizes[j] for i in range(len(sizes)) for j in range(i + 1, len(sizes))) / 2
    )
    obs = abs(S.jonckheere_terpstra(groups) - centre)
    hits = total = 0
    for perm in itertools.permutations(range(pool.size)):
        q, parts, k = pool[list(perm)], [], 0
        for n in sizes:
            parts.append(q[k : k + n])
            k += n
        total += 1
        hits += abs(S.jonckheere_terpstra(parts) - centre) >= obs - 1e-9
    return hits / total


def test_jonckheere_terpstra_statistic_and_p_by_hand():
    # Groups [1, 3], [2], [5, 4]: pairs (earlier < later): group 0 vs 1: 2 > 1 -> 1 (2 > 3: 0);
    # 0 vs 2: all 4; 1 vs 2: both 2. J = 7 of a possible 8.
    g = [[1.0, 3.0], [2.0], [5.0, 4.0]]
    assert S.jonckheere_terpstra(g) == 7.0
    assert S.jonckheere_terpstra([[1.0], [1.0]]) == 0.5  # a tie counts 1/2
    assert S.jonckheere_terpstra_p(g, n_perm=50_000) == pytest.approx(brute_force_jt_p(g), abs=0.01)
    h = [[0.5, 2.0], [1.0, 1.0], [3.0]]
    assert S.jonckheere_terpstra_p(h, n_perm=50_000) == pytest.approx(brute_force_jt_p(h), abs=0.01)
    with pytest.raises(ValueError, match="at least two non-empty groups"):
        S.jonckheere_terpstra_p([[1.0]])
    with pytest.raises(ValueError, match="NaN"):
        S.jonckheere_terpstra_p([[1.0], [math.nan]])


def test_trend_test_finds_a_monotone_response_and_keeps_its_level_on_a_flat_one():
    rng = np.random.default_rng(0)
    found = 0
    for i in range(40):  # five levels of 10 runs, the response falling by 0.4 sd per level
        groups = [rng.normal(-0.4 * k, 1.0, 10) for k in range(5)]
        p = S.jonckheere_terpstra_p(groups, n_perm=2000, seed=i)
        found += p < 0.05
        assert S.jonckheere_terpstra_p(groups, n_perm=2000, seed=i, alternative="less") <= p
    assert found >= 36  # the power of this design at that slope is about 0.99
    false = sum(
        S.jonckheere_terpstra_p([rng.normal(0, 1, 10) for _ in range(5)], n_perm=1000, seed=i)
        < 0.05
        for i in range(200)
    )
    assert false <= 18  # 5 % of 200 is 10; 18 is beyond the binomial's 99.5 % quantile


def test_dose_response_orders_cells_by_their_planned_level():
    rows = [
        {"algo": cell, "norm_drop": v}
        for cell, vals in (
            ("high", [0.1, 0.2, 0.15]),
            ("zero", [0.5, 0.6, 0.55]),
            ("mid", [0.3, 0.35, 0.4]),
        )
        for v in vals
    ]
    out = D.dose_response(pd.DataFrame(rows), {"zero": 0, "mid": 1, "high": 2}, "norm_drop", 20_000)
    assert out["cells"] == ["zero", "mid", "high"] and out["n"] == [3, 3, 3]
    # Spearman of the level (ranks 2, 2, 2, 5, 5, 5, 8, 8, 8) against a response that falls by
    # level (ranks 7, 9, 8, 4, 5, 6, 1, 3, 2): -54 / sqrt(54 x 60) = -sqrt(0.9).
    assert out["rho"] == pytest.approx(-math.sqrt(0.9))
    assert out["p"] < 0.01  # all 27 between-level pairs fall: the most extreme J
    assert out["iqm"] == pytest.approx([0.55, 0.35, 0.15])


def test_normalised_drop_averages_the_four_grids_and_skips_incomplete_runs():
    rows = []
    for run, drops in (("a", [0.1, 0.2, 0.3, 0.4]), ("b", [0.5, 0.5, 0.5])):
        for d, rel in zip(D.PRIMARY_DISTURBANCES, drops, strict=False):
            rows.append(
                {"algo": "x", "env_id": "Hopper-v5", "seed": 0, "run_dir": run,
                 "disturbance": d, "rel_drop": rel}
            )  # fmt: skip
    rows.append({**rows[0], "disturbance": "critic", "rel_drop": 9.0})  # not in the measure
    out = D.normalised_drop(pd.DataFrame(rows))
    assert out["run_dir"].tolist() == ["a"] and out["norm_drop"].item() == pytest.approx(0.25)


def test_the_normalised_drop_is_one_minus_the_disturbed_over_the_undisturbed_return():
    rows = []
    for run, disturbed in (("a", [900.0, 800.0, 700.0, 600.0]), ("b", [500.0, 500.0, 500.0])):
        for d, ret in zip(D.PRIMARY_DISTURBANCES, disturbed, strict=False):
            rows.append(
                {"algo": "x", "env_id": "Hopper-v5", "seed": 0, "run_dir": run, "disturbance": d,
                 "ret_undisturbed": 1000.0, "ret_disturbed": ret, "rel_drop": 1 - ret / 1000.0}
            )  # fmt: skip
    robust = pd.DataFrame(rows)
    out = D.run_returns(robust)
    assert out["run_dir"].tolist() == ["a"]  # b lacks a grid
    assert out[["ret_undisturbed", "ret_disturbed"]].iloc[0].tolist() == [1000.0, 750.0]
    drop = D.normalised_drop(robust)["norm_drop"].item()
    assert drop == pytest.approx(1 - 750.0 / 1000.0)


def test_the_drop_decomposition_finds_the_return_that_moves():
    """The disturbed return falls with the level and the undisturbed one does not: only the
    disturbed return's trend is found; the drop does not follow the undisturbed return."""
    rng = np.random.default_rng(1)
    cells = ["zero", "mid", "high"]
    rows = []
    for level, cell in enumerate(cells):
        for seed in range(8):
            undisturbed = 1000.0 + rng.normal(0, 20)
            for d in D.PRIMARY_DISTURBANCES:
                ret = undisturbed * (0.8 - 0.1 * level) + rng.normal(0, 5)
                rows.append(
                    {"algo": cell, "env_id": "Hopper-v5", "seed": seed,
                     "run_dir": f"{cell}{seed}", "disturbance": d,
                     "ret_undisturbed": undisturbed, "ret_disturbed": ret,
                     "rel_drop": 1 - ret / undisturbed}
                )  # fmt: skip
    out = D.drop_decomposition(pd.DataFrame(rows), cells, n_perm=2000).set_index("measure")
    assert out["runs"].tolist() == [24, 24, 24]
    disturbed, undisturbed = out.loc["trend of ret_disturbed"], out.loc["trend of ret_undisturbed"]
    assert disturbed["p"] < 0.01 and disturbed["rho"] < -0.8
    assert undisturbed["p"] > 0.05
    assert out.iloc[2]["p"] > 0.05  # the drop is the level's, not the undisturbed return's


def test_pick_doses_takes_rising_settings_nearest_the_targets_on_a_log_scale():
    summary = pd.DataFrame(
        {
            "algo": ["n35", "n375", "n4", "n45", "n5", "n6", "n7"],
            "nu_delay": [0.35, 0.375, 0.4, 0.45, 0.5, 0.6, 0.7],
            "cvar_clip_ratio": 0.027, "delay": 0.002, "beta": 2500.0, "gamma": 0.999,
            "penalised_frac_last": [0.0075, 0.0134, 0.0529, 0.1022, 0.1434, 0.2346, 0.319],
            # the final policy's share: noisy, not monotone in nu_delay
            "penalised": [0.0, 0.0002, 0.0781, 0.0713, 0.1495, 0.2298, 0.4083],
        }
    )  # fmt: skip
    picked = D.pick_doses(summary)
    # 2 %: 0.0134 (log distance 0.40) beats 0.0529 (0.97); 10 %: 0.1022 (0.02); 30 %: 0.319
    # (0.06) beats 0.2346 (0.25). Summed: the smallest of all 35 rising triples.
    assert picked["algo"].tolist() == ["n375", "n45", "n7"]
    assert picked["target"].tolist() == [0.02, 0.10, 0.30]
    # On the final-policy share, a greedy nearest-per-target rule would give n45 for 2 % and
    # n4 for 10 %, the same dose twice in reverse order; rising settings cannot.
    by_final = D.pick_doses(summary, measure="penalised")
    assert by_final["nu_delay"].is_monotonic_increasing and by_final["algo"].is_unique
    with pytest.raises(ValueError, match="fewer settings than targets"):
        D.pick_doses(summary.head(2))
    with pytest.raises(ValueError, match="no finished runs"):
        D.pick_doses(summary.iloc[0:0])


def test_the_pilot_profile_is_on_tuning_seeds_and_varies_nu_delay_only():
    prof = load_profile("dose-pilot")
    assert set(prof.seeds) == {100, 101} and prof.envs == ("Hopper-v5",)
    evaluation_seeds = set()
    for name in ("smoke", "lite", "paper-hopper", "ablation-discount", "paper-rest"):
        evaluation_seeds |= set(load_profile(name).seeds)
    assert not set(prof.seeds) & evaluation_seeds
    for label in prof.algos:
        assert prof.base_algo(label) == "cppo-code"
        assert set(prof.variants[label].overrides) == {"nu_delay"}


@pytest.fixture(scope="module")
def tiny_pilot(tmp_path_factory):
    """Two tiny cppo-code settings x 2 seeds (3 epochs of 400 Hopper steps), trained by a sweep."""
    from test_sweep import write_profile

    from paper_repro.sweep import sweep

    root = tmp_path_factory.mktemp("pilot")
    prof = {
        "name": "tiny-pilot",
        "algos": ["low", "high"],
        "envs": ["Hopper-v5"],
        "seeds": [100, 101],
        "total_steps": 1200,
        "overrides": {"steps_per_epoch": 400, "num_envs": 2, "max_ep_len": 100, "hidden": [16]},
        "variants": {
            "low": {"algo": "cppo-code", "overrides": {"nu_delay": 0.1}},
            "high": {"algo": "cppo-code", "overrides": {"nu_delay": 3.0}},
        },
    }
    outcome = sweep(write_profile(root, prof), results=root / "results", progress=False)
    assert not outcome.failed
    return root / "results"


def test_the_pilot_table_measures_each_runs_dose(tiny_pilot):
    table = D.pilot_table(tiny_pilot, epochs=1)
    assert len(table) == 4 and set(table["algo"]) == {"low", "high"}
    by = table.groupby("algo")
    # nu 3 x the mean estimate lies above nearly every step's estimate; 0.1 x it below nearly all.
    assert by["penalised"].min()["high"] > 0.5 > by["penalised"].max()["low"]
    assert (table["nu_delay"].isin([0.1, 3.0])).all()
    assert table["penalised_frac_train"].between(0, 1).all()
    summary = D.pilot_summary(table)
    assert summary["algo"].tolist() == ["low", "high"] and (summary["seeds"] == 2).all()


def test_the_pilot_notebook_picks_its_doses_and_writes_its_figure(tiny_pilot, tmp_path):
    import shutil

    from study_notebooks import run_for_summary

    figures = tmp_path / "figures"
    # Three settings for three targets (two cannot fill them: pick_doses' own test): a copy of
    # the pilot with "high" once more under another name.
    pilot = tmp_path / "pilot"
    shutil.copytree(tiny_pilot, pilot)
    shutil.copytree(pilot / "runs" / "high", pilot / "runs" / "high2")
    summary = run_for_summary("dose_pilot", tmp_path, pilot_results_dir=str(pilot))
    assert [p["target"] for p in summary["picked"]] == [0.02, 0.10, 0.30]
    assert len({p["algo"] for p in summary["picked"]}) == 3
    for ext in ("png", "pdf", "csv", "md"):
        assert (figures / f"dose_pilot.{ext}").stat().st_size > 0


def test_the_dose_table_is_resumable_and_never_keeps_a_row_of_another_policy(
    tiny_pilot, tmp_path, monkeypatch
):
    import shutil

    from paper_repro.cli import main as cli_main

    results = tmp_path / "results"
    shutil.copytree(tiny_pilot, results)
    assert cli_main(["dose", str(results), "--epochs", "1", "--no-progress"]) == 0
    first = D.load_dose(results)
    assert len(first) == 4 and first["dose"].between(0, 1).all()
    # Run again: every row is kept, none recomputed.
    monkeypatch.setattr(D, "run_dose", lambda *a, **k: pytest.fail("a kept row was recomputed"))
    again = D.write_dose_table(results, epochs=1, progress=False)
    pd.testing.assert_frame_equal(again[D.DOSE_COLUMNS], first)
    # A run whose final policy changed (retrained) is refused by the reader, redone by the writer.
    run = results / first["run_dir"].iloc[0]
    other = results / first["run_dir"].iloc[-1]
    shutil.copy(other / "policy_final.safetensors", run / "policy_final.safetensors")
    with pytest.raises(ValueError, match=r"final policy of .* changed since its row; make it with"):
        D.load_dose(results)
    calls = []
    monkeypatch.setattr(
        D,
        "run_dose",
        lambda *a, **k: (
            calls.append(a) or {"penalised": 0.5, "capped": 0.0, "penalty_over_std": 0.1}
        ),
    )
    D.write_dose_table(results, epochs=1, progress=False)
    assert len(calls) == 1 and D.load_dose(results).loc[0, "dose"] == 0.5
    (results / D.DOSE_FILE).unlink()
    with pytest.raises(FileNotFoundError, match="no dose table; make it with `paper-repro dose"):
        D.load_dose(results)


DOSE_LEVELS = [
    "ppo-gamma0.999",
    "cppo-code",
    "cppo-code-dose02",
    "cppo-code-dose10",
    "cppo-code-dose30",
]


def test_the_dose_notebook_runs_the_profiles_plan_and_finds_a_built_in_trend(tmp_path, monkeypatch):
    """Synthetic runs whose sensitivity to every disturbance falls with the dose level: the
    notebook computes the profile's plan and its primary trend holds, with the effect of the
    highest level against the zero level; the figure and tables are written."""
    import test_analysis as TA
    from study_notebooks import run_for_summary
    from test_sweep import toml_dumps

    monkeypatch.setitem(TA.GRIDS, "mass-authors", [0.5, 1.0, 2.0])
    for rank, label in enumerate(DOSE_LEVELS):
        monkeypatch.setitem(TA.BASE, label, {"Hopper-v5": 1000.0})
        monkeypatch.setitem(TA.SENSITIVITY, label, 0.3 - 0.05 * rank)
        monkeypatch.setitem(TA.EVAL_SECONDS, label, 1.0)
    config_of = {
        lab: {"algo": "ppo" if lab.startswith("ppo") else "cppo-code"} for lab in DOSE_LEVELS
    }
    results = TA.write_synthetic_results(
        tmp_path / "results" / "tiny-dose", algos=tuple(DOSE_LEVELS), envs=("Hopper-v5",),
        seeds=(0, 1, 2, 3), unfinished=None, config_of=config_of,
    )  # fmt: skip
    # The dose is read from training: each cppo-code run logs penalised_frac, rising by level.
    for label in DOSE_LEVELS[1:]:
        for prog_path in (results / "runs" / label).glob("*/seed*/progress.csv"):
            prog = pd.read_csv(prog_path)
            prog["penalised_frac"] = 0.05 * DOSE_LEVELS.index(label)
            prog.to_csv(prog_path, index=False)
    cells = json.dumps(DOSE_LEVELS)
    plan = {
        "name": "tiny-dose", "algos": DOSE_LEVELS, "envs": ["Hopper-v5"], "seeds": [0, 1, 2, 3],
        "total_steps": 8000,
        "variants": {
            lab: {"algo": "ppo" if lab.startswith("ppo") else "cppo-code"}
            for lab in DOSE_LEVELS if lab not in ("cppo-code",)
        },
        "evaluate": {"none": {}, "mass": {"levels": [0.5, 1.0, 2.0]},
                     "mass-authors": {"levels": [0.5, 1.0, 2.0]}, "noise": {"levels": [0.1]},
                     "fgsm": {"levels": [0.1]}},
        "risk": {"episodes": 3},
        "analysis": {"rows": [
            {"family": "primary", "kind": "trend", "cells": json.loads(cells),
             "envs": ["Hopper-v5"], "measures": ["norm_drop"]},
            {"family": "S1", "kind": "trend", "cells": json.loads(cells), "envs": ["Hopper-v5"],
             "measures": ["drop"], "disturbances": ["mass", "noise"]},
            {"family": "S5", "kind": "spearman", "cells": json.loads(cells), "x": "dose",
             "envs": ["Hopper-v5"], "measures": ["norm_drop"]},
        ]},
    }  # fmt: skip
    profile = tmp_path / "tiny-dose.toml"
    profile.write_text(toml_dumps(plan))
    figures = tmp_path / "figures"
    summary = run_for_summary(
        "dose_hopper", tmp_path, profile=str(profile), results_dir=str(results)
    )
    (primary,) = summary["primary"]
    assert primary["verdict"] == "holds" and primary["rho"] < 0, primary  # the drop falls with dose
    assert primary["effect"] < 0 and primary["target"] == "cppo-code-dose30"
    claims = pd.read_csv(figures / "dose_hopper_claims.csv")
    assert set(claims["family"]) == {"primary", "S1", "S5"}
    assert claims.loc[claims["family"] == "S5", "verdict"].item() == "holds"  # more dose, less drop
    assert summary["answer"].startswith("Yes: more CVaR constraint bought more robustness")
    for ext in ("png", "pdf", "csv", "md"):
        assert (figures / f"dose_hopper.{ext}").stat().st_size > 0
    # The share over training: every penalised level, at the share its runs logged.
    phases = pd.read_csv(figures / "dose_by_phase.csv").set_index("algo")
    assert sorted(phases.index) == sorted(DOSE_LEVELS[1:])
    for label in DOSE_LEVELS[1:]:
        np.testing.assert_allclose(phases.loc[label, "part 3/3"], 0.05 * DOSE_LEVELS.index(label))
    assert (figures / "dose_over_training.png").stat().st_size > 0
    # Exploratory: the synthetic drop falls with the level at a flat undisturbed return.
    parts = pd.read_csv(figures / "dose_hopper_exploratory.csv").set_index("measure")
    assert parts.loc["trend of ret_disturbed", "rho"] > 0  # less lost, more kept
    assert parts.loc["trend of ret_undisturbed", "p"] > 0.05


def test_the_activity_table_gives_each_cells_range_over_its_runs():
    act = pd.DataFrame(
        {
            "algo": ["a", "a", "a", "b"],
            "dose": [0.0, 0.004, 0.008, 0.1],
            "capped": [math.nan, 0.5, 1.0, 1.0],
            "penalty_over_std": [0.0, 0.04, 0.09, 2.0],
        }
    )
    table = D.dose_activity_table(act).set_index("cell")
    assert table.loc["a", "steps penalised"] == "0.00%-0.80% (median 0.40%)"
    assert table.loc["a", "none penalised"] == 1 and table.loc["a", "runs"] == 3
    assert table.loc["a", "at the cap"] == "75%"
    assert table.loc["a", "penalty / advantage std"] == "0.04-0.09"  # penalised runs only
    assert table.loc["b", "steps penalised"] == "10.00%-10.00% (median 10.00%)"


def test_the_penalised_share_over_training_by_hand():
    from paper_repro.analysis.dose import dose_by_phase, dose_over_training

    frac = {"a": [0.0, 0.0, 0.3, 0.3, 0.6, 0.6], "b": [0.6, 0.6, 0.3, 0.3, 0.0, 0.0]}
    rows = [
        {"algo": "cppo-code", "env_id": "Hopper-v5", "run_dir": run, "total_steps": 100 * (i + 1),
         "penalised_frac": f}
        for run, fs in frac.items()
        for i, f in enumerate(fs)
    ]  # fmt: skip
    ppo = {"algo": "ppo", "env_id": "Hopper-v5", "run_dir": "p", "total_steps": 100}
    progress = pd.DataFrame([*rows, ppo])  # PPO logs no share: left out
    curve = dose_over_training(progress, window=2)
    assert set(curve["algo"]) == {"cppo-code"} and (curve["n"] == 2).all()
    # Trailing means over 2 epochs: a 0, 0, .15, .3, .45, .6; b .6, .6, .45, .3, .15, 0.
    np.testing.assert_allclose(curve["median"], [0.3, 0.3, 0.3, 0.3, 0.3, 0.3])
    np.testing.assert_allclose(curve["lo"], [0.0, 0.0, 0.15, 0.3, 0.15, 0.0])
    np.testing.assert_allclose(curve["hi"], [0.6, 0.6, 0.45, 0.3, 0.45, 0.6])
    phases = dose_by_phase(progress, phases=3)
    assert phases["runs"].tolist() == [2]
    np.testing.assert_allclose(phases[["part 1/3", "part 2/3", "part 3/3"]].iloc[0], [0.3] * 3)
    one = dose_by_phase(progress[progress["run_dir"] == "a"], phases=3)
    np.testing.assert_allclose(one[["part 1/3", "part 2/3", "part 3/3"]].iloc[0], [0, 0.3, 0.6])
    assert dose_over_training(progress.drop(columns="penalised_frac")).empty


def test_the_primary_in_plain_words_follows_its_verdict_and_intervals():
    row = {"verdict": "does not hold", "p_value": 0.012, "iqm_target": 0.5, "iqm_baseline": 0.4, "effect": 0.1,
           "effect_lo": 0.02, "effect_hi": 0.2, "effect_lo90": 0.03, "effect_hi90": 0.18,
           "margin": 0.1}  # fmt: skip
    text = D.trend_in_words(row)
    assert text.startswith("No: more CVaR constraint bought less robustness, not more (p = 0.012)")
    assert "lost 50% of its return" in text and "CVaR term 40%" in text
    assert "+10 points, 95% interval +2 to +20" in text and "rule out a smaller drop" in text
    held = D.trend_in_words({**row, "verdict": "holds", "effect": -0.1, "effect_lo": -0.2,
                             "effect_hi": -0.02, "effect_lo90": -0.18, "effect_hi90": -0.03})  # fmt: skip
    assert held.startswith("Yes:") and "rule out a larger drop" in held
    flat = D.trend_in_words({**row, "verdict": "undecided", "effect": 0.0, "effect_lo": -0.08,
                             "effect_hi": 0.08, "effect_lo90": -0.06, "effect_hi90": 0.07})  # fmt: skip
    assert flat.startswith("Undecided:") and "rule out a difference beyond ±10 points" in flat
    wide = D.trend_in_words({**row, "verdict": "undecided", "effect_lo90": -0.004})
    assert wide.startswith("Undecided: no significant trend of the drop with the dose (p = 0.012)")
    assert "a smaller drop there by more than 0.4 points and a larger one by more than 18.0" in wide
    assert "90% interval -0.4 to +18 points" in wide
