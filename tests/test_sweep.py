"""Profiles and sweeps: validation, the smoke profile end to end (local and Ray), exact resume of
an interrupted sweep, skipping of complete jobs, failed and killed jobs."""

from __future__ import annotations

import json
import os
import signal
import tomllib
from pathlib import Path

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest

import toy_envs
from paper_repro.cli import main as cli_main
from paper_repro.config import make_config
from paper_repro.profiles import (
    available_profiles,
    load_profile,
    parse_profile,
)
from paper_repro.runfolder import comparable_progress, read_progress
from paper_repro.sweep import config_drift, stages_run, sweep, sweep_log, sweep_plan

KILL_FLAG_VAR = "PAPER_REPRO_TEST_KILL_FLAG"


# -- toy tasks for failure tests (reached by spawned workers as 'test_sweep:Name-v0') -----------
class KillOnce(toy_envs.PointTarget):
    """PointTarget that SIGKILLs its own process once, after ``kill_after`` steps, if the flag
    file named by $PAPER_REPRO_TEST_KILL_FLAG exists (it is removed first: the retry survives)."""

    kill_after = 500
    counter = 0

    def step(self, action):
        KillOnce.counter += 1
        flag = os.environ.get(KILL_FLAG_VAR)
        if KillOnce.counter > self.kill_after and flag and os.path.exists(flag):
            os.remove(flag)
            os.kill(os.getpid(), signal.SIGKILL)
        return super().step(action)


class AlwaysNaN(toy_envs.PointTarget):
    def step(self, action):
        obs, _, te, tr, info = super().step(action)
        return obs, float("nan"), te, tr, info


for _name, _cls in (("KillOnce-v0", KillOnce), ("AlwaysNaN-v0", AlwaysNaN)):
    if _name not in gym.registry:
        gym.register(id=_name, entry_point=_cls)


# -- helpers ------------------------------------------------------------------------------------
def toml_dumps(d: dict, prefix: str = "") -> str:
    """A minimal TOML writer for the test profiles: values first, then every dict as a table."""

    def val(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, list):
            return "[" + ", ".join(val(x) for x in v) + "]"
        return json.dumps(v) if isinstance(v, str) else repr(v)

    def is_tables(v):
        return isinstance(v, list) and v and all(isinstance(x, dict) for x in v)

    out = "".join(
        f"{json.dumps(k)} = {val(v)}\n"
        for k, v in d.items()
        if not isinstance(v, dict) and not is_tables(v)
    )
    for k, v in d.items():
        name = f"{prefix}.{json.dumps(k)}" if prefix else json.dumps(k)
        if isinstance(v, dict):
            out += f"\n[{name}]\n" + toml_dumps(v, name)
        elif is_tables(v):  # an array of tables
            out += "".join(f"\n[[{name}]]\n" + toml_dumps(x, name) for x in v)
    return out


def tiny_profile(**changes) -> dict:
    """A profile much smaller than smoke: 2 algorithms x Hopper x 1 seed, 3 epochs of 400 steps."""
    prof = {
        "name": "tiny",
        "algos": ["ppo", "cppo"],
        "envs": ["Hopper-v5"],
        "seeds": [0],
        "total_steps": 1200,
        "overrides": {
            "steps_per_epoch": 400,
            "num_envs": 2,
            "max_ep_len": 100,
            "checkpoint_every": 1,
            "hidden": [16],
        },
        "evaluate": {
            "episodes": 2,
            "none": {},
            "mass": {"levels": [0.8, 1.0]},
            "noise": {"levels": [0.2]},
            "fgsm": {"levels": [0.1]},
            "critic": {"levels": [0.1], "episodes": 1},
            "mad": {"levels": [0.1]},
        },
        "risk": {"episodes": 2},
    }
    prof.update(changes)
    return prof


def write_profile(tmp_path: Path, prof: dict, name: str = "tiny.toml") -> Path:
    path = tmp_path / name
    path.write_text(toml_dumps(prof))
    assert tomllib.loads(path.read_text()) == prof  # the helper writes what we mean
    return path


def manifest(results: Path) -> dict:
    return json.loads((results / "manifest.json").read_text())


def tables(results: Path) -> dict[str, pd.DataFrame]:
    out = {p.stem: pd.read_csv(p) for p in sorted((results / "eval").glob("*.csv"))}
    out["risk"] = pd.read_csv(results / "risk.csv")
    return out


def mtimes(results: Path) -> dict[str, int]:
    return {
        str(p.relative_to(results)): p.stat().st_mtime_ns
        for p in sorted((results / "runs").rglob("*"))
        if p.is_file()
    }


# -- profiles -----------------------------------------------------------------------------------
def test_shipped_profiles_load_and_say_what_the_brief_says():
    assert {"smoke", "lite", "paper"} <= set(available_profiles())
    smoke, lite, paper = (load_profile(n) for n in ("smoke", "lite", "paper"))
    assert set(smoke.algos) == {"ppo", "cppo"} and "Hopper-v5" in smoke.envs
    assert len(smoke.jobs()) <= 8 and smoke.total_steps <= 10_000

    all_algos = {"vpg", "trpo", "ppo", "pg-cmdp", "cppo", "cppo-code"}
    all_envs = {"Ant-v5", "HalfCheetah-v5", "Walker2d-v5", "Swimmer-v5", "Hopper-v5"}
    # lite adds the authors' PG-CMDP and the study's cppo-tuned to the paper's six.
    assert set(lite.algos) == all_algos | {"pg-cmdp-code", "cppo-tuned"}
    assert set(lite.envs) == all_envs
    assert lite.seeds == (0, 1, 2, 3, 4) and lite.total_steps == 1_000_000
    assert len(lite.jobs()) == 8 * 5 * 5
    # cppo-tuned is exactly the configuration the sensitivity study's rule selected.
    tuned = next(j for j in lite.jobs() if j.label == "cppo-tuned")
    assert tuned.algo == "cppo"
    assert tuned.overrides == {
        "eta_rule": "gradient",
        "eta_lr": 0.1,
        "lambda_lr": 1e-5,
        "penalty_normalization": "trajectory",
    }
    assert {e.disturbance for e in lite.evaluations} >= {"mass", "noise", "fgsm", "critic", "mad"}
    assert all(e.episodes == 5 and not e.deterministic for e in lite.evaluations)
    assert all(e.levels_for(env) is None for e in lite.evaluations for env in lite.envs)

    # paper lists the PG-CMDP behind the paper's row (pg-cmdp-code) and cppo-tuned too.
    assert set(paper.algos) == all_algos | {"pg-cmdp-code", "cppo-tuned"}
    assert set(paper.envs) == all_envs
    assert paper.seeds == tuple(range(10)) and paper.total_steps == 3_000_000
    for mode in ("mass", "mass-authors"):  # ours and the authors' mass mode, on their grid
        mass = next(e for e in paper.evaluations if e.disturbance == mode)
        assert mass.episodes == 5 and len(mass.levels_for("Hopper-v5")) == 100
        # The authors' torso masses 1.0..7.5 (paper units, Hopper 3.53) as mass scales.
        assert mass.levels_for("Hopper-v5")[0] == pytest.approx(1 / 3.53)
        assert mass.levels_for("Hopper-v5")[-1] == pytest.approx(7.5 / 3.53)
        assert mass.levels_for("Ant-v5") is None  # not in the paper's mass figure: default grid
    for d in ("noise", "fgsm"):
        assert (
            len(next(e for e in paper.evaluations if e.disturbance == d).levels_for("Ant-v5"))
            == 100
        )


def test_every_shipped_run_is_the_run_its_profile_trains_today():
    """The profiles of main give each finished run in results/ the config it was trained with
    (clocks and bookkeeping aside): a study whose runs came from a frozen checkout, or a
    profile edited since, still describes those runs (the sweep fails any that it does not)."""
    root = Path(__file__).resolve().parent.parent / "results"
    checked = {}
    for name in available_profiles():
        prof = load_profile(name)
        finished = [j for j in prof.jobs() if (j.run_dir(root / name) / "done.json").exists()]
        for job in finished:
            where = f"{name}: {job.key}"
            assert config_drift(job, job.run_dir(root / name), where) is None, where
        checked[name] = len(finished)
    assert checked["lite"] == 200 and checked["paper-hopper"] == 60 and checked["paper-rest"] >= 22


def test_paper_hopper_profile_is_the_pre_registered_study():
    prof = load_profile("paper-hopper")
    text = prof.path.read_text()
    assert "PRE-REGISTERED" in text and "PRIMARY ENDPOINT" in text
    assert prof.envs == ("Hopper-v5",) and prof.seeds == tuple(range(10))
    assert prof.total_steps == 3_000_000 and prof.seeds_per_process == 1
    cells = {}
    for job in prof.jobs():
        cfg = make_config(
            job.algo,
            {
                **job.overrides,
                "env_id": job.env_id,
                "seed": job.seed,
                "total_steps": job.total_steps,
            },
        )
        cells[job.label] = (
            cfg.algo,
            cfg.gamma,
            getattr(cfg, "whole_buffer_bug", None),
            cfg.num_envs,
        )
        assert cfg.epochs == 750 and cfg.steps_per_epoch == 4000
    assert cells == {
        "ppo": ("ppo", 0.99, None, 4),
        "ppo-gamma0.999": ("ppo", 0.999, None, 4),
        "trpo": ("trpo", 0.99, None, 4),
        "cppo-code": ("cppo-code", 0.999, False, 4),
        "cppo-code-gamma0.99": ("cppo-code", 0.99, False, 4),
        "cppo-code-bug": ("cppo-code", 0.999, True, 1),
    }
    # Balanced order: every cell of seed k before any of seed k+1, the primary pair first.
    jobs = prof.jobs()
    assert [j.seed for j in jobs] == sorted(j.seed for j in jobs)
    for k in prof.seeds:
        labels = [j.label for j in jobs if j.seed == k]
        assert labels[:2] == ["cppo-code", "ppo-gamma0.999"] and len(set(labels)) == 6
    # The authors' protocol: both mass modes on their grid, 100 noise and FGSM levels, 5 episodes.
    ev = {e.disturbance: e for e in prof.evaluations}
    assert set(ev) == {"none", "mass", "mass-authors", "noise", "fgsm", "critic", "mad"}
    assert all(e.episodes == 5 and not e.deterministic for e in ev.values())
    for d in ("mass", "mass-authors"):
        np.testing.assert_allclose(
            np.array(ev[d].levels_for("Hopper-v5")) * 3.53, np.linspace(1.0, 7.5, 100)
        )
    assert (
        len(ev["noise"].levels_for("Hopper-v5")) == len(ev["fgsm"].levels_for("Hopper-v5")) == 100
    )
    assert ev["critic"].levels_for("Hopper-v5") is None and prof.risk.episodes == 10


def test_the_mass_mode_and_the_authors_grid_are_in_the_fingerprint():
    base = tiny_profile(evaluate={"episodes": 1, "mass": {"levels": "authors"}})
    other = tiny_profile(evaluate={"episodes": 1, "mass-authors": {"levels": "authors"}})
    a, b = parse_profile(base), parse_profile(other)
    assert a.eval_fingerprint() != b.eval_fingerprint()
    # "authors" is resolved into the fingerprint: a changed preset grid is another evaluation.
    import paper_repro.perturb as perturb

    before = a.eval_fingerprint()
    old = perturb.AUTHORS_TORSO_MASSES
    try:
        perturb.AUTHORS_TORSO_MASSES = np.linspace(1.0, 7.0, 100)
        assert parse_profile(base).eval_fingerprint() != before
    finally:
        perturb.AUTHORS_TORSO_MASSES = old


def test_tuning_profiles_use_no_seed_of_an_evaluation_profile():
    # Tuning (profiles without evaluation disturbances) must stay blind to the seeds whose
    # evaluations the claims are made from (the sensitivity study's protocol).
    profiles = [load_profile(n) for n in available_profiles()]
    tuning = [p for p in profiles if not p.evaluations]
    evaluation_seeds = {s for p in profiles if p.evaluations for s in p.seeds}
    assert {"cppo-sensitivity", "cppo-sensitivity-check"} <= {p.name for p in tuning}
    for p in tuning:
        assert not set(p.seeds) & evaluation_seeds, (p.name, set(p.seeds) & evaluation_seeds)


def test_overrides_are_layered_profile_env_algo():
    prof = parse_profile(
        tiny_profile(
            envs=["Hopper-v5", "Swimmer-v5"],
            env_overrides={"Swimmer-v5": {"gamma": 0.999, "total_steps": 1600}},
            algo_overrides={"cppo": {"gamma": 0.98, "eta_lr": 2.0}},
        )
    )
    jobs = {j.key: j for j in prof.jobs()}
    assert len(jobs) == 4
    assert jobs["ppo/Hopper-v5/seed0"].overrides.get("gamma") is None
    assert jobs["ppo/Swimmer-v5/seed0"].overrides["gamma"] == 0.999
    assert jobs["ppo/Swimmer-v5/seed0"].total_steps == 1600
    assert jobs["cppo/Swimmer-v5/seed0"].overrides["gamma"] == 0.98  # algo beats env
    assert jobs["cppo/Hopper-v5/seed0"].overrides["eta_lr"] == 2.0
    assert jobs["ppo/Hopper-v5/seed0"].run_dir("R") == Path("R/runs/ppo/Hopper-v5/seed0")


@pytest.mark.parametrize(
    "changes, match",
    [
        ({"algoz": ["ppo"]}, "unknown key.*'algoz'"),
        ({"algos": ["ppo", "sac"]}, "unknown algorithm 'sac'"),
        ({"algos": []}, "algos is empty: list the algorithms to train"),
        ({"envs": ["Hopper-v9"]}, "envs: unknown or unavailable environment 'Hopper-v9'"),
        ({"envs": ["no_such_module:X-v0"]}, "cannot import module"),
        ({"seeds": [0, -1]}, "seeds must be"),
        ({"seeds": [0, 0]}, "duplicates"),
        ({"seeds": {"start": 0, "count": 0}}, "seeds.count must be a positive integer"),
        ({"total_steps": 0}, "total_steps must be a positive integer"),
        ({"total_steps": 2.5}, "total_steps must be a positive integer"),
        ({"total_steps": 100}, "not even one epoch"),
        ({"overrides": {"gama": 0.9}}, "unknown config key.*gama"),
        ({"overrides": {"gamma": 1.5}}, r"gamma must be in \[0, 1\)"),
        ({"overrides": {"seed": 3}}, "may not set 'seed'"),
        ({"env_overrides": {"Ant-v5": {"gamma": 0.9}}}, "not in envs"),
        ({"algo_overrides": {"trpo": {"delta": 0.1}}}, "not in algos"),
        ({"algo_overrides": {"ppo": {"delta": 0.1}}}, "unknown config key.*delta"),
        ({"evaluate": {"fsgm": {"levels": [0.1]}}}, "unknown key.*'fsgm'"),
        ({"evaluate": {"episodes": 0}}, "evaluate.episodes must be a positive integer"),
        ({"evaluate": {"noise": {"episodes": "3"}}}, "evaluate.noise.episodes must be"),
        ({"evaluate": {"deterministic": "no"}}, "deterministic must be true or false"),
        ({"evaluate": {"policy": "worst"}}, "policy must be one of"),
        ({"evaluate": {"alpha": 1.5}}, "evaluate.alpha"),
        ({"evaluate": {"noise": {"levels": "all"}}}, 'must be "default", "authors" or'),
        ({"evaluate": {"noise": {"levels": []}}}, "non-empty list"),
        ({"evaluate": {"noise": {"levels": [-0.1]}}}, "must be >= 0"),
        ({"evaluate": {"mass": {"levels": [0.0, 1.0]}}}, "mass scale k must be > 0"),
        ({"evaluate": {"mass": {"levels": {"Ant-v5": [1.0]}}}}, "names env 'Ant-v5'"),
        ({"evaluate": {"none": {"levels": [0.0]}}}, "none takes no levels"),
        ({"evaluate": {"noise": {"lvls": [0.1]}}}, r"unknown key.*'lvls'.*\[evaluate.noise\]"),
        ({"envs": ["Ant-v5"], "evaluate": {"mass": {"levels": "authors"}}}, '"authors" on Ant'),
        ({"risk": {"policy": "final"}}, r"\[risk\] needs episodes"),
        ({"risk": {"episodes": -2}}, "risk.episodes must be a positive integer"),
    ],
)
def test_profile_validation_errors_name_the_entry(changes, match):
    with pytest.raises(ValueError, match=match):
        parse_profile(tiny_profile(**changes))


def test_load_profile_file_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="available: .*smoke"):
        load_profile("no-such-profile")
    bad = tmp_path / "bad.toml"
    bad.write_text("algos = [ppo]\n")
    with pytest.raises(ValueError, match="not valid TOML"):
        load_profile(bad)
    bad.write_text(toml_dumps(tiny_profile(algos=["ppo", "sac"])))
    with pytest.raises(ValueError, match=r"bad.toml: unknown algorithm 'sac'"):
        load_profile(bad)
    assert cli_main(["sweep", "--profile", str(bad), "--results", str(tmp_path / "r")]) == 2
    good = write_profile(tmp_path, tiny_profile())
    args = ["sweep", "--profile", str(good), "--address", "x:1"]
    assert cli_main(args) == 2  # --address is for Ray


def test_one_sweep_per_results_folder_at_a_time(tmp_path, capsys):
    import fcntl

    path = write_profile(tmp_path, tiny_profile())
    results = tmp_path / "res"
    results.mkdir()
    with open(results / ".sweep.lock", "w") as held:
        fcntl.flock(held, fcntl.LOCK_EX)
        with pytest.raises(RuntimeError, match="in use by another sweep"):
            sweep(path, results=results, progress=False)
        assert cli_main(["sweep", "--profile", str(path), "--results", str(results)]) == 2
    assert "in use by another sweep" in capsys.readouterr().err
    assert not (results / "manifest.json").exists()


# -- sweeps ---------------------------------------------------------------------------------------
def test_smoke_profile_end_to_end_local_then_everything_is_skipped(tmp_path):
    prof = load_profile("smoke")
    res = sweep("smoke", executor="local", results=tmp_path, progress=False)
    assert res.ok, res.manifest
    m = manifest(tmp_path)
    assert m["counts"]["evaluated"] == len(prof.jobs())
    assert sweep_log(tmp_path)[-1]["event"] == "finished"
    assert [j["id"] for j in m["jobs"]] == [j.key for j in prof.jobs()]
    t = tables(tmp_path)
    for e in prof.evaluations:
        rows = t[e.disturbance]
        n_levels = len(e.levels_for("Hopper-v5") or [0.0])  # none: its single level 0
        assert len(rows) == len(prof.jobs()) * n_levels, e.disturbance
        assert set(rows["run_dir"]) == {j["run_dir"] for j in m["jobs"]}  # relative paths
        assert (rows["episodes"] == e.episodes).all() and rows["ret_mean"].notna().all()
    assert len(t["risk"]) == len(prof.jobs()) and t["risk"]["vfr_critic"].notna().all()
    for j in prof.jobs():
        run = j.run_dir(tmp_path)
        assert (run / "done.json").exists()
        assert len(read_progress(run / "progress.csv")) == 4  # 8000 / 2000

    before, before_tables = mtimes(tmp_path), tables(tmp_path)
    again = sweep("smoke", results=tmp_path, progress=False)
    assert again.ok
    assert all(r == [] for r in again.ran.values()) and stages_run(tmp_path) == {}
    # The timings of the first sweep's stages are kept by the sweep that skipped them.
    for first, second in zip(m["jobs"], manifest(tmp_path)["jobs"], strict=True):
        assert first["train_seconds"] > 0 and first["eval_seconds"] > 0
        assert (second["train_seconds"], second["eval_seconds"]) == (
            first["train_seconds"],
            first["eval_seconds"],
        )
    assert mtimes(tmp_path) == before  # nothing retrained or re-evaluated
    for k, df in tables(tmp_path).items():
        pd.testing.assert_frame_equal(df, before_tables[k])
    # A lost manifest is rebuilt with the timings the sweep log recorded.
    (tmp_path / "manifest.json").unlink()
    assert sweep("smoke", results=tmp_path, progress=False).ok
    assert manifest(tmp_path)["jobs"] == m["jobs"]


def test_a_finished_run_counts_only_for_the_config_it_was_trained_with(tmp_path):
    """A profile edited after its runs finished is not credited with them: the run fails,
    naming each field that differs, and is left as it is (neither trained over nor evaluated
    again). A bookkeeping field (checkpoint_every) is no difference, and restoring the profile
    restores the run."""
    key = "ppo/Hopper-v5/seed0"
    prof = tiny_profile(algos=["ppo"])
    path = write_profile(tmp_path, prof)
    results = tmp_path / "tiny"
    assert sweep(path, results=results, progress=False).ok
    before = mtimes(results)

    prof["overrides"]["checkpoint_every"] = 2
    write_profile(tmp_path, prof)
    assert sweep(path, results=results, progress=False).ran == {key: []}

    prof["overrides"]["gamma"] = 0.95
    prof["overrides"]["hidden"] = [8, 8]
    write_profile(tmp_path, prof)
    (entry,) = sweep_plan(path, results=results)[1]
    assert (entry["state"], entry["on_disk"]) == ("failed", "evaluated")
    assert "run runs/ppo/Hopper-v5/seed0 was trained with another config" in entry["error"]
    assert "gamma: 0.99 in the run, 0.95 now; hidden: [16] in the run, [8, 8] now" in entry["error"]
    assert str(tmp_path) not in entry["error"]  # the manifest is tracked: no absolute path
    said: list[str] = []
    out = sweep(path, results=results, progress=False, log=said.append)
    assert out.failed == [key] and out.ran == {key: []}
    assert manifest(results)["jobs"][0]["error"] == entry["error"]
    assert f"FAILED check {key}: {entry['error']}" in said
    assert mtimes(results) == before

    del prof["overrides"]["gamma"]
    prof["overrides"]["hidden"] = [16]
    write_profile(tmp_path, prof)
    again = sweep(path, results=results, progress=False)
    assert again.ok and again.ran == {key: []} and mtimes(results) == before


def test_a_changed_evaluation_redoes_only_the_tables_that_changed(tmp_path, monkeypatch):
    prof = tiny_profile(algos=["ppo"])
    path = write_profile(tmp_path, prof)
    results = tmp_path / "res"
    assert sweep(path, results=results, progress=False).ok
    ev = parse_profile(prof).jobs()[0].run_dir(results) / "eval"
    before = {p.name: p.stat().st_mtime_ns for p in ev.glob("*.csv")}
    # A new disturbance (the authors' mass mode) and one grid changed: only those two tables
    # are computed; every other per-run table is kept as it is.
    prof["evaluate"]["mass-authors"] = {"levels": [0.8, 1.0]}
    prof["evaluate"]["noise"] = {"levels": [0.2, 0.4]}
    path = write_profile(tmp_path, prof)
    import paper_repro.evaluate as evaluate
    from paper_repro.sweep import _eval_files, _eval_stage

    asked = []  # the disturbance of every batch of episodes played
    real = evaluate.run_episodes
    monkeypatch.setattr(
        evaluate, "run_episodes", lambda *a, **k: asked.append(a[3]) or real(*a, **k)
    )
    job = parse_profile(prof).jobs()[0]
    task = {
        "stage": "eval", "run_dir": str(job.run_dir(results)), "results": str(results),
        "env_id": job.env_id, "files": _eval_files(parse_profile(prof), job),
        "fingerprint": parse_profile(prof).eval_fingerprint(),
    }  # fmt: skip
    out = _eval_stage(task)
    assert out["reused"] == len(task["files"]) - 2
    assert sorted(set(asked)) == ["mass-authors", "noise"]  # the noise cache has 0.2, not 0.4
    after = {p.name: p.stat().st_mtime_ns for p in ev.glob("*.csv")}
    changed = {n for n in after if after[n] != before.get(n)}
    assert changed == {"mass-authors.final.csv", "noise.final.csv"}
    # The next sweep finds everything evaluated with the new settings.
    again = sweep(path, results=results, progress=False)
    assert again.ok and all(r == [] for r in again.ran.values())


def test_a_table_of_an_earlier_version_is_evaluated_again_and_the_dry_run_says_so(tmp_path):
    # A per-run risk table written before vfr_mc_099 existed (the frozen code of a running
    # study writes such tables): not a finished evaluation for this code, in the dry run too.
    from paper_repro.evaluate import read_eval_table
    from paper_repro.io import CorruptFile
    from paper_repro.sweep import sweep_plan

    prof = tiny_profile(algos=["ppo"])
    path = write_profile(tmp_path, prof)
    results = tmp_path / "res"
    assert sweep(path, results=results, progress=False).ok
    key = parse_profile(prof).jobs()[0].key
    ev = parse_profile(prof).jobs()[0].run_dir(results) / "eval"
    risk, merged = ev / "risk.final.csv", results / "risk.csv"
    made = {p: p.read_bytes() for p in (risk, merged, ev / "mass.final.csv")}
    pd.read_csv(risk).drop(columns="vfr_mc_099").to_csv(risk, index=False)
    with pytest.raises(CorruptFile, match=r"earlier version .*\(no vfr_mc_099 column\)"):
        read_eval_table(risk, "risk")
    _, plan = sweep_plan(path, results)
    assert plan[0]["on_disk"] == "trained"
    assert "risk.final.csv" in plan[0]["error"] and "the sweep evaluates" in plan[0]["error"]
    again = sweep(path, results=results, progress=False)
    assert again.ok and again.ran[key] == ["eval"]
    assert {p: p.read_bytes() for p in made} == made  # recomputed exactly, the rest untouched
    assert sweep_plan(path, results)[1][0]["state"] == "evaluated"


@pytest.mark.xdist_group("ray")  # one local Ray instance at a time (see pyproject addopts)
def test_interrupted_local_sweep_resumes_to_the_results_of_an_uninterrupted_ray_sweep(tmp_path):
    path = write_profile(tmp_path, tiny_profile())
    # Uninterrupted, with Ray on a local instance (2 CPUs).
    full = sweep(path, executor="ray", jobs=2, results=tmp_path / "ray", progress=False)
    assert full.ok, full.manifest
    assert manifest(tmp_path / "ray")["counts"]["evaluated"] == 2

    # Local, stopped after one epoch of every run (as if killed), then run again.
    cut = tmp_path / "local"
    first = sweep(path, results=cut, jobs=2, progress=False, stop_after_epochs=1)
    # Not ok: both jobs it was asked for are incomplete, and it says why.
    assert not first.failed and not first.ok
    assert set(first.incomplete) == {j.key for j in parse_profile(tiny_profile()).jobs()}
    assert all("stopped after 1 epochs" in why for why in first.incomplete.values())
    m = manifest(cut)
    trained = [e for e in sweep_log(cut) if e["event"] == "train"]
    assert all(j["state"] == "pending" for j in m["jobs"]) and len(trained) == 2
    assert all(e["epochs"] == 1 and e["state"] == "pending" for e in trained)
    run = cut / "runs" / "ppo" / "Hopper-v5" / "seed0"
    assert (run / "checkpoint.safetensors").exists() and not (run / "done.json").exists()
    assert not (cut / "eval" / "mass.csv").exists()  # only evaluated runs reach the tables

    second = sweep(path, results=cut, jobs=2, progress=False)
    assert second.ok
    m = manifest(cut)
    assert all(j["state"] == "evaluated" for j in m["jobs"])
    assert all(e["resumed"] for e in sweep_log(cut) if e["event"] == "train")
    assert all(r == ["train", "eval"] for r in second.ran.values()) and len(second.ran) == 2
    # A resumed run's training time counts both sittings: the clock progress.csv carries over.
    for j in m["jobs"]:
        clock = read_progress(cut / j["run_dir"] / "progress.csv")[-1]["time"]
        assert j["train_seconds"] == round(clock, 2)
    # A manifest of an older version holds the last sitting's time; the next sweep corrects it.
    stale = manifest(cut)
    stale["jobs"][0]["train_seconds"] = 1e6
    (cut / "manifest.json").write_text(json.dumps(stale))
    assert sweep(path, results=cut, jobs=2, progress=False).ok
    assert manifest(cut)["jobs"] == m["jobs"]

    for j in parse_profile(tiny_profile()).jobs():
        a, b = (
            comparable_progress(read_progress(j.run_dir(r) / "progress.csv"))
            for r in (tmp_path / "ray", cut)
        )
        assert a == b and len(a) == 3
    ta, tb = tables(tmp_path / "ray"), tables(cut)
    assert set(ta) == set(tb) == {"none", "mass", "noise", "fgsm", "critic", "mad", "risk"}
    for k in ta:
        pd.testing.assert_frame_equal(ta[k], tb[k], check_exact=True)


@pytest.mark.xdist_group("ray")  # one local Ray instance at a time (see pyproject addopts)
def test_ray_records_a_failed_and_a_killed_job_and_the_others_go_on(tmp_path, monkeypatch):
    """Ray's failure path: a job that raises and a worker that is killed are recorded as failed
    with their reason, the other job is evaluated, and the sweep exits 1 listing both (it once
    died with AttributeError at the first failure, leaving the manifest all pending)."""
    flag = tmp_path / "kill-once"
    flag.write_text("")
    monkeypatch.setenv(KILL_FLAG_VAR, str(flag))
    tests = str(Path(__file__).resolve().parent)
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([tests, os.environ.get("PYTHONPATH", "")]))
    prof = {
        "name": "ray-faults",
        "algos": ["ppo"],
        "envs": ["test_sweep:KillOnce-v0", "test_sweep:AlwaysNaN-v0", "toy_envs:PointTarget-v0"],
        "seeds": [0],
        "total_steps": 1000,
        "overrides": {"steps_per_epoch": 200, "num_envs": 2, "checkpoint_every": 1, "hidden": [8]},
        "evaluate": {"episodes": 2, "none": {}},
    }
    path = write_profile(tmp_path, prof)
    out = sweep(path, executor="ray", jobs=2, results=tmp_path / "res", progress=False)
    assert not out.ok and sorted(out.failed) == sorted(f"ppo/{e}/seed0" for e in prof["envs"][:2])
    jobs = {j["env_id"]: j for j in manifest(tmp_path / "res")["jobs"]}
    killed, nan, point = (jobs[e] for e in prof["envs"])
    assert killed["state"] == "failed" and "worker process died" in killed["error"]
    assert nan["state"] == "failed" and "TrainingDiverged" in nan["error"]
    assert point["state"] == "evaluated"
    events = [e for e in sweep_log(tmp_path / "res") if e["event"] == "failed"]
    assert {e["id"] for e in events} == set(out.failed)


def test_failed_and_killed_jobs_are_recorded_and_the_others_go_on(tmp_path, monkeypatch):
    flag = tmp_path / "kill-once"
    flag.write_text("")
    monkeypatch.setenv(KILL_FLAG_VAR, str(flag))
    prof = {
        "name": "faults",
        "algos": ["ppo"],
        "envs": ["test_sweep:KillOnce-v0", "test_sweep:AlwaysNaN-v0", "toy_envs:PointTarget-v0"],
        "seeds": [0],
        "total_steps": 1000,  # 5 epochs; KillOnce dies in epoch 3, after 2 checkpoints
        "overrides": {"steps_per_epoch": 200, "num_envs": 2, "checkpoint_every": 1, "hidden": [8]},
        "evaluate": {"episodes": 2, "none": {}, "noise": {"levels": [0.0, 0.5]}},
        "risk": {"episodes": 2},
    }
    path = write_profile(tmp_path, prof)
    results = tmp_path / "res"
    args = ["sweep", "--profile", str(path), "--results", str(results), "--jobs", "1"]
    args.append("--no-progress")
    assert cli_main(args) == 1  # some job failed
    jobs = {j["env_id"]: j for j in manifest(results)["jobs"]}
    killed, nan, point = (jobs[e] for e in prof["envs"])
    assert killed["state"] == "failed" and "worker process died" in killed["error"]
    assert nan["state"] == "failed" and "TrainingDiverged" in nan["error"]
    assert point["state"] == "evaluated"
    assert not flag.exists()
    assert len(pd.read_csv(results / "eval" / "noise.csv")) == 2  # PointTarget's two levels

    assert cli_main(args) == 1  # AlwaysNaN fails again; KillOnce resumes and finishes
    jobs = {j["env_id"]: j for j in manifest(results)["jobs"]}
    killed, nan, point = (jobs[e] for e in prof["envs"])
    assert killed["state"] == "evaluated" and killed["error"] is None
    assert [
        e["resumed"]
        for e in sweep_log(results)
        if e.get("id") == killed["id"] and e["event"] == "train"
    ] == [True]
    assert nan["state"] == "failed"
    assert point["id"] not in stages_run(results)  # complete: skipped
    noise = pd.read_csv(results / "eval" / "noise.csv")
    assert sorted(set(noise["env_id"])) == sorted([prof["envs"][0], prof["envs"][2]])
    assert len(pd.read_csv(results / "risk.csv")) == 2

    # A new evaluation grid: nothing is retrained, only evaluated again (cached rows reused).
    prof["evaluate"]["noise"]["levels"] = [0.0, 0.25, 0.5]
    write_profile(tmp_path, prof)
    point_run = results / point["run_dir"] / "policy_final.safetensors"
    before = point_run.stat().st_mtime_ns
    assert cli_main(args) == 1
    point = {j["env_id"]: j for j in manifest(results)["jobs"]}[prof["envs"][2]]
    assert stages_run(results)[point["id"]] == ["eval"] and point["state"] == "evaluated"
    assert point_run.stat().st_mtime_ns == before
    noise = pd.read_csv(results / "eval" / "noise.csv")
    assert noise.groupby("env_id")["level"].apply(list).to_dict() == {
        e: [0.0, 0.25, 0.5] for e in (prof["envs"][0], prof["envs"][2])
    }
