"""The paper-rest notebook: the profile's pre-registered plan on synthetic results."""

from __future__ import annotations

import json

import pandas as pd
import test_analysis as TA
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
    results = TA.write_synthetic_results(
        tmp_path / "results" / "tiny-rest", algos=("ppo", "cppo-code"), envs=ENVS,
        seeds=tuple(range(6)), unfinished=("ppo", "Walker2d-v5", 6),
        config_of={"cppo-code": {"algo": "cppo-code"}},
    )  # fmt: skip
    plan = {
        "name": "tiny-rest", "algos": ["ppo", "cppo-code"], "envs": list(ENVS),
        "seeds": list(range(7)), "total_steps": 1000, "overrides": {"steps_per_epoch": 100},
        "evaluate": {"none": {}, "mass": {"levels": [0.5, 1.0, 2.0]}},
        "analysis": {"rows": [
            {"family": "primary", "target": "cppo-code", "baseline": "ppo", "envs": list(ENVS),
             "pooled": True, "measures": ["final_ret"]},
            {"family": "S1", "target": "cppo-code", "baseline": "ppo", "envs": list(ENVS),
             "measures": ["final_ret", "best_ret_mean"]},
        ]},
    }  # fmt: skip
    profile = tmp_path / "tiny-rest.toml"
    profile.write_text(toml_dumps(plan))
    figures = tmp_path / "figures"
    run_notebook(
        NOTEBOOKS / "paper_rest.ipynb",
        {"figures_dir": str(figures), "quick": True, "profile": str(profile),
         "results_dir": str(results)},
        out_dir=tmp_path / "build",
    )  # fmt: skip
    summary = json.loads((figures / "paper_rest_summary.json").read_text())
    # Walker2d's seed 6 has only its ppo run (unfinished): seed 6 waits on that task alone.
    assert summary["complete_seeds"] == {"Ant-v5": list(range(6)), "Walker2d-v5": list(range(6))}
    (primary,) = summary["primary"]
    assert primary["verdict"] == "holds" and primary["n_target"] == 6  # runs per task
    assert 0.15 < primary["effect"] < 0.25
    assert primary["equivalence_corrected"] != "equivalent"
    assert summary["primary_sentence"].startswith("*Interim look at 6 of 10 seeds")
    assert "pooled over Ant, Walker2d; 6 runs against 6 per task" in summary["primary_sentence"]
    claims = pd.read_csv(figures / "paper_rest_claims.csv")
    assert set(claims["family"]) == {"primary", "S1"}
    assert (claims.loc[claims["family"] == "S1", "n_target"] == 6).all()
    for ext in ("png", "pdf", "csv", "md"):
        assert (figures / f"paper_rest.{ext}").stat().st_size > 0
