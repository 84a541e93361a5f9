"""The paper-rest notebook: the profile's pre-registered plan on synthetic results."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
import test_analysis as TA
from study_notebooks import run_for_summary
from test_analysis import assert_no_overprinted_text
from test_sweep import toml_dumps

from paper_repro.notebooks import NOTEBOOKS, run_notebook

ENVS = ("Ant-v5", "Walker2d-v5")


def test_the_paper_rest_notebook_pools_the_primary_and_waits_for_complete_seeds(
    tmp_path, monkeypatch
):
    """cppo-code made 20% better than ppo on every task: the pooled primary holds, with an
    effect near +20% and not equivalent within ±10%; a seed missing on one task leaves that
    task's seed out only, and the look is marked interim."""
    for algo, base in (("ppo", 1000.0), ("cppo-code", 1200.0)):
        monkeypatch.setitem(TA.BASE, algo, dict.fromkeys(ENVS, base))
        monkeypatch.setitem(TA.SENSITIVITY, algo, 0.2)
        monkeypatch.setitem(TA.EVAL_SECONDS, algo, 1.0)
    monkeypatch.setitem(TA.GRIDS, "mass-authors", [0.5, 1.0, 2.0])
    results = TA.write_synthetic_results(
        tmp_path / "results" / "tiny-rest", algos=("ppo", "cppo-code"), envs=ENVS,
        seeds=tuple(range(6)), unfinished=("ppo", "Walker2d-v5", 6),
        config_of={"cppo-code": {"algo": "cppo-code"}},
    )  # fmt: skip
    # S6's dose is read from training: each cppo-code run logs its penalised share.
    for k, prog_path in enumerate(
        sorted((results / "runs" / "cppo-code").glob("*/seed*/progress.csv"))
    ):
        prog = pd.read_csv(prog_path)
        prog["penalised_frac"] = 0.01 * (k + 1)
        prog.to_csv(prog_path, index=False)
    plan = {
        "name": "tiny-rest", "algos": ["ppo", "cppo-code"], "envs": list(ENVS),
        "seeds": list(range(7)), "total_steps": 1000, "overrides": {"steps_per_epoch": 100},
        "evaluate": {"none": {}, "mass": {"levels": [0.5, 1.0, 2.0]},
                     "mass-authors": {"levels": [0.5, 1.0, 2.0]}, "noise": {"levels": [0.1]},
                     "fgsm": {"levels": [0.1]}},
        "analysis": {"rows": [
            {"family": "primary", "target": "cppo-code", "baseline": "ppo", "envs": list(ENVS),
             "pooled": True, "measures": ["final_ret"]},
            {"family": "S1", "target": "cppo-code", "baseline": "ppo", "envs": list(ENVS),
             "measures": ["final_ret", "best_ret_mean"]},
            {"family": "S6 dose", "kind": "spearman", "cells": ["cppo-code"], "x": "dose",
             "sign": "negative", "envs": list(ENVS), "pooled": True, "measures": ["norm_drop"]},
        ]},
    }  # fmt: skip
    profile = tmp_path / "tiny-rest.toml"
    profile.write_text(toml_dumps(plan))
    monkeypatch.setenv("PAPER_REPRO_LAYOUT_DIR", str(tmp_path / "layout"))
    figures = tmp_path / "figures"

    def run_paper_rest() -> dict:
        return run_for_summary(
            "paper_rest", tmp_path, profile=str(profile), results_dir=str(results)
        )

    summary = run_paper_rest()
    # Walker2d's seed 6 has only its ppo run (unfinished): seed 6 waits on that task alone.
    assert summary["complete_seeds"] == {"Ant-v5": list(range(6)), "Walker2d-v5": list(range(6))}
    (primary,) = summary["primary"]
    assert primary["verdict"] == "holds" and primary["n_target"] == 6  # runs per task
    assert 0.15 < primary["effect"] < 0.25
    assert primary["equivalence_corrected"] != "equivalent"
    assert summary["primary_sentence"].startswith(
        "*Interim look, not the study's result* (complete seeds of 7 per task: Ant 6, Walker2d 6)"
    )
    assert "pooled over Ant, Walker2d; 6 runs against 6 per task" in summary["primary_sentence"]
    assert summary["answer"] is None  # no answer in words before every seed is in
    # Beside lite's verdict of the same task: S1's 4 per-task rows; the pooled primary has none.
    lite_rows = (figures / "paper_rest_vs_lite.md").read_text()
    assert sum(summary["vs_lite"].values()) == 4 and "| all |" not in lite_rows
    assert set(summary["decided_rows"]) == {"primary", "S1", "S6 dose"}
    assert summary["decided_rows"]["primary"] == [
        "cppo-code vs ppo, final return over the tasks: holds"
    ]
    assert len(summary["family_numbers"]["S1 return per task"]) == 0  # not a family here
    assert {r["family"] for r in summary["rows"]} == {"primary", "S1", "S6 dose"}
    claims = pd.read_csv(figures / "paper_rest_claims.csv")
    assert set(claims["family"]) == {"primary", "S1", "S6 dose"}
    (dose,) = claims[claims["family"] == "S6 dose"].to_dict("records")  # the dose table is read
    assert dose["n_target"] == 12 and dose["x"] == "dose"
    assert (claims.loc[claims["family"] == "S1", "n_target"] == 6).all()
    for ext in ("png", "pdf", "csv", "md"):
        assert (figures / f"paper_rest.{ext}").stat().st_size > 0
    # The penalised share over training (descriptive): each task's CPPO cell over its complete
    # seeds. Ant's six runs log 0.01-0.06 and Walker2d's 0.07-0.12 at every epoch.
    share = pd.read_csv(figures / "paper_rest_penalised_share.csv")
    assert set(share["algo"]) == {"cppo-code"} and (share["n"] == 6).all()
    for env, (lo, mid, hi) in {
        "Ant-v5": (0.01, 0.035, 0.06),
        "Walker2d-v5": (0.07, 0.095, 0.12),
    }.items():
        cell = share[share["env_id"] == env]
        assert len(cell) > 1 and np.allclose(cell[["lo", "median", "hi"]], [lo, mid, hi]), env
    phases = pd.read_csv(figures / "paper_rest_penalised_by_phase.csv").set_index("env_id")
    assert (phases["runs"] == 6).all()
    assert np.allclose(phases.loc["Ant-v5", ["part 1/3", "part 2/3", "part 3/3"]], 0.035)
    assert (figures / "paper_rest_penalised_share.png").stat().st_size > 0
    # S6's pooled row drawn run by run: the 12 cppo-code runs of the dose table, by task.
    scatter = pd.read_csv(figures / "paper_rest_dose_scatter.csv")
    assert len(scatter) == dose["n_target"] and set(scatter["algo"]) == {"cppo-code"}
    assert (figures / "paper_rest_dose_scatter.png").stat().st_size > 0
    assert_no_overprinted_text(
        tmp_path / "layout", ["paper_rest", "paper_rest_penalised_share", "paper_rest_dose_scatter"]
    )
    # With the profile's every seed in (here: a profile of the six finished ones), the look is
    # the study's result: no interim mark, and the answer in words for the README.
    profile.write_text(toml_dumps({**plan, "seeds": list(range(6))}))
    summary = run_paper_rest()
    assert not summary["primary_sentence"].startswith("*Interim")
    assert summary["answer"].startswith("**Yes**: `cppo-code` has the higher final return")
    assert f"{summary['primary'][0]['effect']:+.1%}" in summary["answer"]


def test_the_five_task_table_joins_each_task_from_its_study_beside_the_paper_and_lite():
    """Hopper from one study and Ant from another, lite with one run of a cell: each cell is
    the mean, sample std and count of exactly its runs; a task without runs is empty; the
    paper's row is its Table 1 entry for that task."""
    import numpy as np

    from paper_repro.analysis.tables import PAPER_TABLE1, five_task_table1
    from paper_repro.studies import table1_cells

    rng = np.random.default_rng(3)
    frames = []
    for env_id, n in (("Hopper-v5", 10), ("Ant-v5", 7)):  # two studies, concatenated
        for algo in ("ppo", "cppo-code"):
            frames.append(pd.DataFrame({
                "algo": algo, "env_id": env_id, "seed": range(n),
                "best_ret_mean": rng.normal(2000, 300, n), "final_ret": rng.normal(1500, 300, n),
            }))  # fmt: skip
    study = pd.concat(frames, ignore_index=True)
    lite = pd.DataFrame({"algo": ["ppo"], "env_id": ["Ant-v5"], "seed": [0],
                         "best_ret_mean": [1234.4], "final_ret": [1000.0]})  # fmt: skip
    envs = ["Ant-v5", "Swimmer-v5", "Hopper-v5"]
    cells = table1_cells("paper-rest")
    assert [c.cell for c in cells] == ["ppo", "cppo-code"]
    table = five_task_table1(study, lite, envs, cells).set_index(["algo", "source"])
    assert list(table.columns) == ["what", *envs]
    assert len(table) == 8  # two cells x (paper, lite, best, final)
    for algo in ("ppo", "cppo-code"):
        for env_id, n in (("Hopper-v5", 10), ("Ant-v5", 7)):
            runs = study[(study["algo"] == algo) & (study["env_id"] == env_id)]
            for source, column in (("best", "best_ret_mean"), ("final", "final_ret")):
                v = runs[column].to_numpy()
                want = f"{v.mean():.0f} ± {np.std(v, ddof=1):.0f} ({n})"
                assert table.loc[(algo, source), env_id] == want
        assert table.loc[(algo, "best"), "Swimmer-v5"] == ""  # no runs there yet
        paper_row = {"ppo": "ppo", "cppo-code": "cppo"}[algo]
        m, sd = PAPER_TABLE1[paper_row]["Hopper"]
        assert table.loc[(algo, "paper"), "Hopper-v5"] == f"{m:.0f} ± {sd:.0f} (10)"
    assert table.loc[("ppo", "paper"), "Hopper-v5"] == "2726 ± 886 (10)"  # the paper's Table 1
    assert table.loc[("ppo", "lite"), "Ant-v5"] == "1234 (1)"  # one run: no std
    assert table.loc[("cppo-code", "lite"), "Ant-v5"] == ""


def test_the_paper_budget_profile_reads_each_task_from_its_study_evaluated_alike():
    """profiles/paper-budget.toml trains nothing and reads Hopper from paper-hopper and the
    other four tasks from paper-rest; each read task is evaluated by its study exactly as this
    profile would (else the sweep would refuse the runs), at the same budget and seeds."""
    from paper_repro.profiles import load_profile
    from paper_repro.studies import table1_cells

    budget = load_profile("paper-budget")
    assert budget.jobs() == [] and budget.total_steps == 3_000_000
    read = {(j.env_id, j.label): j.reference for j in budget.reference_jobs()}
    assert {e for e, _ in read} == set(budget.envs) and len(budget.envs) == 5
    for (env_id, cell), folder in read.items():
        study = load_profile(folder.removeprefix("../"))
        assert cell in study.algos_for(env_id) and study.total_steps == budget.total_steps
        assert study.eval_settings(env_id) == budget.eval_settings(env_id), (env_id, folder)
        assert set(budget.seeds) <= set(study.seeds)
    assert {c.cell for c in table1_cells("paper-budget")} == {c for _, c in read}


def test_the_budget_figure_shows_every_run_beside_the_papers_number():
    import matplotlib.pyplot as plt
    import numpy as np

    from paper_repro.analysis.tables import PAPER_TABLE1
    from paper_repro.plotting import budget_figure, overlapping_texts, text_boxes
    from paper_repro.studies import Table1Cell

    rng = np.random.default_rng(0)
    envs = ["Ant-v5", "Hopper-v5"]
    study = pd.DataFrame(
        [{"algo": a, "env_id": "Hopper-v5", "seed": s, "best_ret_mean": rng.normal(3000, 100),
          "final_ret": rng.normal(2500, 100)} for a in ("ppo", "cppo-code") for s in range(10)]
    )  # fmt: skip
    lite = study[study["seed"] < 3].assign(best_ret_mean=lambda d: d["best_ret_mean"] - 500)
    cells = [Table1Cell("ppo", "PPO", "ppo"), Table1Cell("cppo-code", "CPPO", "cppo")]
    fig = budget_figure(study, lite, envs, cells, "a caption")
    panels = [ax for ax in fig.axes if ax.get_title()]
    assert [ax.get_title() for ax in panels] == envs
    for ax, env_id in zip(panels, envs, strict=True):
        points = [ln for ln in ax.get_lines() if ln.get_marker() == "o" and len(ln.get_xdata())]
        n_runs = sum(len(ln.get_ydata()) for ln in points)
        # Ant has no runs (only the paper's two bars); Hopper: 3 lite + 10 best + 10 final, x 2.
        assert n_runs == (0 if env_id == "Ant-v5" else 2 * (3 + 10 + 10)), env_id
        bars = [c for c in ax.containers]
        want = [PAPER_TABLE1[c.paper][env_id.split("-")[0]][0] for c in cells]
        assert [b.lines[0].get_ydata()[0] for b in bars] == pytest.approx(want)
        assert ax.get_xlim() == (-0.5, 3.5)  # every source has its place, with runs or not
    assert not overlapping_texts(text_boxes(fig))
    plt.close(fig)


def test_the_paper_budget_notebook_on_the_shipped_results_tabulates_what_is_there(tmp_path):
    """The five-task table from the committed paper-budget folder (Hopper read from
    paper-hopper so far): each cell's Hopper numbers are those of paper-hopper's runs, a task
    without runs is empty, and the paper's row is there for every task."""
    import numpy as np

    from paper_repro.analysis import results as R

    repo = NOTEBOOKS.parent
    figures = tmp_path / "figures"
    run_notebook(
        NOTEBOOKS / "paper_budget.ipynb",
        {"figures_dir": str(figures), "quick": True,
         "results_dir": str(repo / "results" / "paper-budget"),
         "lite_results_dirs": [str(repo / "results" / "lite")]},
        out_dir=tmp_path / "build",
    )  # fmt: skip
    table = pd.read_csv(figures / "paper_budget_table.csv", keep_default_na=False)
    assert list(table.columns)[:3] == ["algo", "what", "source"] and len(table) == 8
    hopper = R.load_best(repo / "results" / "paper-hopper")
    for algo in ("ppo", "cppo-code"):
        v = hopper.loc[hopper["algo"] == algo, "best_ret_mean"].to_numpy()
        row = table[(table["algo"] == algo) & (table["source"] == "best")].iloc[0]
        assert row["Hopper-v5"] == f"{v.mean():.0f} ± {np.std(v, ddof=1):.0f} ({len(v)})"
        assert (table.loc[table["source"] == "paper", "Ant-v5"] != "").all()
    for ext in ("png", "pdf", "md"):
        assert (figures / f"paper_budget.{ext}").stat().st_size > 0


def _claim(env, target, baseline, family="S1", effect=0.1, metric="final_ret", dist="none"):
    return {
        "env": env, "target": target, "baseline": baseline, "family": family,
        "metric": metric, "disturbance": dist, "effect": effect, "effect_lo90": effect - 0.05,
        "effect_hi90": effect + 0.05, "margin": 0.1, "poi": 0.6, "p_value": 0.3,
        "n_target": 10, "n_baseline": 10, "verdict_corrected": "undecided",
        "equivalence_corrected": "not shown",
    }  # fmt: skip


def test_the_cvar_term_rows_are_the_pairs_at_one_discount_and_the_papers_pair():
    """Per task: a cppo-code cell against a ppo cell at the same discount is the term; the
    paper's pair at two discounts is "paper"; other pairs, pooled rows, other measures and
    disturbed rows are left out; a pair asked twice is given once, from its registered family."""
    from paper_repro.analysis.claims import cvar_term_rows

    cells = {
        ("Ant-v5", "cppo-code"): ("cppo-code", 0.99), ("Ant-v5", "ppo"): ("ppo", 0.99),
        ("Swimmer-v5", "cppo-code"): ("cppo-code", 0.999),
        ("Swimmer-v5", "ppo-gamma0.999"): ("ppo", 0.999),
        ("Swimmer-v5", "ppo"): ("ppo", 0.99),
        ("Swimmer-v5", "cppo-code-gamma0.99"): ("cppo-code", 0.99),
    }  # fmt: skip
    claims = pd.DataFrame(
        [
            _claim("all", "cppo-code", "ppo", "primary"),
            _claim("Ant-v5", "cppo-code", "ppo", effect=-0.3),
            _claim("Ant-v5", "cppo-code", "ppo", "E1 (exploratory)", effect=9.0),
            _claim("Ant-v5", "cppo-code", "ppo", metric="best_ret_mean"),
            _claim("Ant-v5", "cppo-code", "ppo", metric="drop", dist="mass"),
            _claim("Swimmer-v5", "cppo-code", "ppo"),
            _claim("Swimmer-v5", "cppo-code", "ppo-gamma0.999", "S3", effect=0.2),
            _claim("Swimmer-v5", "cppo-code-gamma0.99", "ppo", "S3", effect=0.4),
            _claim("Swimmer-v5", "ppo-gamma0.999", "ppo", "S4"),  # the discount, not the term
            _claim("Swimmer-v5", "cppo-code-gamma0.99", "ppo-gamma0.999", "X"),  # two changes
            _claim("Swimmer-v5", "cppo-code", "paper:cppo", "S5"),
        ]
    )
    out = cvar_term_rows(claims, cells, exploratory=["E1 (exploratory)"])
    got = list(zip(out["env"], out["comparison"], out["target"], out["baseline"], strict=True))
    assert got == [
        ("Ant-v5", "term", "cppo-code", "ppo"),
        ("Swimmer-v5", "term", "cppo-code", "ppo-gamma0.999"),
        ("Swimmer-v5", "term", "cppo-code-gamma0.99", "ppo"),
        ("Swimmer-v5", "paper", "cppo-code", "ppo"),
    ]
    assert out["effect"].iloc[0] == -0.3 and not out["exploratory"].iloc[0]  # not E1's 9.0
    assert list(out["gamma_target"]) == [0.99, 0.999, 0.99, 0.999]
    assert list(out["gamma_baseline"]) == [0.99, 0.999, 0.99, 0.99]
    # Only the exploratory family asks it: the row is given, and marked.
    only_e1 = cvar_term_rows(claims.drop(index=1), cells, exploratory=["E1 (exploratory)"])
    ant = only_e1[only_e1["env"] == "Ant-v5"]
    assert list(ant["effect"]) == [9.0] and bool(ant["exploratory"].iloc[0])


def test_the_cells_resolve_to_the_discounts_the_runs_train_with():
    from paper_repro.analysis.claims import cell_discounts
    from paper_repro.profiles import load_profile

    got = cell_discounts(load_profile("paper-rest"))
    for env in ("Ant-v5", "HalfCheetah-v5", "Walker2d-v5"):
        assert got[env, "cppo-code"] == ("cppo-code", 0.99) and got[env, "ppo"] == ("ppo", 0.99)
    assert got["Swimmer-v5", "cppo-code"] == ("cppo-code", 0.999)  # the authors' Swimmer setting
    assert got["Swimmer-v5", "ppo-gamma0.999"] == ("ppo", 0.999)
    assert got["Swimmer-v5", "cppo-code-gamma0.99"] == ("cppo-code", 0.99)
    with pytest.raises(ValueError, match="overrides for ppo on Ant-v5: .*gamma"):
        prof = load_profile("paper-rest")
        prof.overrides["gamma"] = 1.5
        prof.run_config("ppo", "Ant-v5")


def test_the_findings_open_with_the_five_task_table_each_task_from_its_study(tmp_path):
    """Each task's row comes from the claims table of the study that ran it: a running study's
    tasks say so and give no number, a complete one's give its rows; the pooled primary is
    answered only once its study is complete; without a study's figures there is no table."""
    import shutil
    from pathlib import Path

    from paper_repro.analysis.claims import comparison_in_words
    from paper_repro.frontdoor import _lead_lines

    repo = Path(__file__).resolve().parent.parent
    for study in ("paper-rest", "paper-hopper"):
        shutil.copytree(repo / "figures" / study, tmp_path / study)
    rest_summary = tmp_path / "paper-rest" / "paper_rest_summary.json"
    summary = json.loads(rest_summary.read_text())
    summary["finished_runs"] = {"ppo": 40, "cppo-code": 40}  # 80 of 100: still running
    summary["complete_seeds"] = {e: list(range(8)) for e in summary["complete_seeds"]}
    rest_summary.write_text(json.dumps(summary))

    def table(lines):
        rows = [r for r in lines if r.startswith("| ") and not r.startswith("| task")]
        return {r.split(" | ")[0][2:]: r.split(" | ")[1:] for r in rows}

    lines = _lead_lines(tmp_path)
    assert lines[0].startswith("**At the paper's budget, all five tasks**")
    assert "140 of 160 runs" in lines[0]  # 80 + paper-hopper's 60
    rows = table(lines)
    assert list(rows) == ["Ant", "HalfCheetah", "Walker2d", "Swimmer", "Hopper"]
    for task in ("Ant", "HalfCheetah", "Walker2d", "Swimmer"):
        assert rows[task][1:] == ["running: 8 of 10 seeds", "running: 8 of 10 seeds |"]
    assert [rows[t][0] for t in rows] == ["0.99", "0.99", "0.99", "0.999", "0.999"]
    hopper = pd.read_csv(tmp_path / "paper-hopper" / "paper_hopper_claims.csv")
    final = hopper[(hopper["metric"] == "final_ret") & (hopper["disturbance"] == "none")]

    def numbers(target, baseline, frame=final):
        r = frame[(frame["target"] == target) & (frame["baseline"] == baseline)].iloc[0]
        return f"{r.effect:+.1%} [{r.effect_lo90:+.1%}, {r.effect_hi90:+.1%}]"

    assert numbers("cppo-code", "ppo-gamma0.999") in rows["Hopper"][1]
    assert numbers("cppo-code-gamma0.99", "ppo") in rows["Hopper"][1]
    assert numbers("cppo-code", "ppo") in rows["Hopper"][2]
    assert "(margin set after the study)" in rows["Hopper"][1]  # paper-hopper's plan says so
    (pooled,) = [r for r in lines if r.startswith("- **Where the term acts**")]
    assert "no answer before every run is in (80 of 100 runs)" in pooled
    # The term's robustness rows: the tasks of complete studies only (Hopper: matched at 0.999).
    term_pairs = {
        "Hopper-v5": [("cppo-code", "ppo-gamma0.999"), ("cppo-code-gamma0.99", "ppo")],
        "Swimmer-v5": [("cppo-code", "ppo-gamma0.999"), ("cppo-code-gamma0.99", "ppo")],
        **{f"{e}-v5": [("cppo-code", "ppo")] for e in ("Ant", "HalfCheetah", "Walker2d")},
    }

    def drop_rows(frame):
        pairs = list(zip(frame["env"], frame["target"], frame["baseline"], strict=True))
        keep = [(t, b) in term_pairs.get(e, []) for e, t, b in pairs]
        return frame[(frame["metric"] == "drop") & pd.Series(keep, index=frame.index)]

    hopper_drops = drop_rows(hopper)
    (robust,) = [r for r in lines if r.startswith("- **Robustness, the CVaR term alone**")]
    assert robust.startswith("- **Robustness, the CVaR term alone** (Hopper: the drop under")
    assert f"of {len(hopper_drops)} rows" in robust and len(hopper_drops) == 6
    lo, hi = hopper_drops["effect_lo90"].min(), hopper_drops["effect_hi90"].max()
    assert f"within {lo:+.0%} to {hi:+.0%} of the undisturbed return" in robust

    summary["finished_runs"] = {"ppo": 50, "cppo-code": 50}  # complete
    rest_summary.write_text(json.dumps(summary))
    lines = _lead_lines(tmp_path)
    rows = table(lines)
    rest = pd.read_csv(tmp_path / "paper-rest" / "paper_rest_claims.csv")
    rest = rest[(rest["metric"] == "final_ret") & (rest["disturbance"] == "none")]
    for env in ("Ant", "HalfCheetah", "Walker2d"):
        on = rest[rest["env"] == f"{env}-v5"]
        assert numbers("cppo-code", "ppo", on) in rows[env][1]
        assert rows[env][2] == "the same comparison |"
    swimmer = rest[rest["env"] == "Swimmer-v5"]
    assert rows["Swimmer"][1].startswith(
        f"at 0.999 (`cppo-code` vs `ppo-gamma0.999`): {numbers('cppo-code', 'ppo-gamma0.999', swimmer)}"
    )
    assert numbers("cppo-code", "ppo", swimmer) in rows["Swimmer"][2]
    assert "margin set after" not in rows["Swimmer"][1]  # paper-rest's margin is registered
    (pooled,) = [r for r in lines if r.startswith("- **Where the term acts**")]
    primary = summary["primary"][0]
    assert pooled.endswith(comparison_in_words(primary))
    assert "(Ant, HalfCheetah, Walker2d pooled" in pooled
    (robust,) = [r for r in lines if r.startswith("- **Robustness, the CVaR term alone**")]
    rest_all = pd.read_csv(tmp_path / "paper-rest" / "paper_rest_claims.csv")
    n = len(hopper_drops) + len(drop_rows(rest_all))
    assert "(Ant, HalfCheetah, Walker2d, Swimmer, Hopper: the drop" in robust
    assert f"of {n} rows" in robust and n == 6 + 3 * 6 + 2 * 6

    shutil.rmtree(tmp_path / "paper-hopper")
    assert _lead_lines(tmp_path) == []
