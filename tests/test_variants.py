"""Named variants (an algorithm with config overrides, under its own name) and references to
the finished runs of another results folder."""

from __future__ import annotations

import pandas as pd
import pytest
from test_sweep import manifest, tiny_profile, write_profile

from paper_repro.analysis import results as R
from paper_repro.config import make_config
from paper_repro.profiles import parse_profile
from paper_repro.sweep import stages_run, sweep

VARIANTS = {"ppo-g999": {"algo": "ppo", "overrides": {"gamma": 0.999}}}


def assert_read_rows_are_the_sources(
    read: pd.DataFrame, column: str, value: str, source: pd.DataFrame
) -> None:
    """The rows of a reading profile's table whose ``column`` is ``value`` are the source
    folder's rows (``run_dir`` aside: it is relative to each folder)."""
    pd.testing.assert_frame_equal(
        read[read[column] == value].drop(columns="run_dir").reset_index(drop=True),
        source.drop(columns="run_dir"),
    )


def with_variants(**changes) -> dict:
    prof = tiny_profile(algos=["ppo", "ppo-g999"], variants=VARIANTS)
    prof.update(changes)
    return prof


def test_a_variant_is_its_algorithm_with_its_overrides_under_its_own_name():
    prof = parse_profile(with_variants(algo_overrides={"ppo-g999": {"gae_lambda": 0.9}}))
    jobs = {j.key: j for j in prof.jobs()}
    assert set(jobs) == {"ppo/Hopper-v5/seed0", "ppo-g999/Hopper-v5/seed0"}
    v = jobs["ppo-g999/Hopper-v5/seed0"]
    assert (v.algo, v.label) == ("ppo", "ppo-g999")
    assert v.run_dir("res").as_posix() == "res/runs/ppo-g999/Hopper-v5/seed0"
    # Layered: profile overrides, then the variant's, then algo_overrides of its name.
    assert v.overrides["gamma"] == 0.999 and v.overrides["gae_lambda"] == 0.9
    assert v.overrides["steps_per_epoch"] == 400
    plain = jobs["ppo/Hopper-v5/seed0"]
    assert "gamma" not in plain.overrides and plain.label == "ppo"
    cfg = make_config(v.algo, {**v.overrides, "env_id": v.env_id})
    assert cfg.gamma == 0.999 and cfg.algo == "ppo"


@pytest.mark.parametrize(
    "variants, algos, match",
    [
        ({"x": {"algo": "sac", "overrides": {}}}, ["x"], "variants.x.algo must be one of"),
        ({"x": {"algo": "ppo", "overrides": {"gama": 0.9}}}, ["x"], "unknown config key.*gama"),
        ({"x": {"algo": "ppo", "overrides": {"gamma": "high"}}}, ["x"], "gamma must be of type"),
        ({"x": {"algo": "ppo", "overrides": {"gamma": 1.5}}}, ["x"], r"gamma must be in \[0, 1\)"),
        ({"ppo": {"algo": "ppo", "overrides": {}}}, ["ppo"], "clashes with the algorithm"),
        ({"x": {"algo": "ppo", "overrides": {"seed": 3}}}, ["x"], "may not set 'seed'"),
        ({"x": {"algo": "ppo", "colour": "red"}}, ["x"], r"unknown key\(s\) 'colour'"),
        ({"x": {"algo": "ppo"}, "y": {"algo": "x"}}, ["x", "y"], "cannot build on another"),
        ({"x": {"algo": "ppo"}}, ["ppo"], "declared but not listed in algos"),
        ({}, ["ppo-g999"], "unknown algorithm 'ppo-g999'"),
    ],
)
def test_bad_variant_declarations_are_named(variants, algos, match):
    with pytest.raises(ValueError, match=match):
        parse_profile(tiny_profile(algos=algos, variants=variants))


def test_profiles_listing_only_algorithms_are_unchanged():
    prof = parse_profile(tiny_profile())
    assert [(j.key, j.label, j.name) for j in prof.jobs()] == [
        ("ppo/Hopper-v5/seed0", "ppo", ""),
        ("cppo/Hopper-v5/seed0", "cppo", ""),
    ]
    assert prof.reference_jobs() == []


@pytest.mark.parametrize(
    "reference, match",
    [
        ({"results": "base", "algos": ["ppo"]}, "also trained by this profile"),
        ({"results": "/abs/base", "algos": ["cppo"]}, "must name a results folder"),
        ({"results": "base", "algos": ["cppo"], "envs": ["Walker2d-v5"]}, "not in envs"),
        ({"results": "base", "algos": ["cppo"], "color": 1}, "unknown key"),
    ],
)
def test_bad_references_are_named(reference, match):
    with pytest.raises(ValueError, match=match):
        parse_profile(tiny_profile(algos=["ppo"], reference=[reference]))


def test_variants_and_referenced_runs_in_a_sweep_and_its_tables(tmp_path):
    # A first results folder with ppo (the "lite" of this test) ...
    base_prof = write_profile(tmp_path, tiny_profile(name="base", algos=["ppo"]), "base.toml")
    assert sweep(base_prof, results=tmp_path / "base", progress=False).ok
    base_run = tmp_path / "base" / "runs" / "ppo" / "Hopper-v5" / "seed0"
    before = {p.name: p.stat().st_mtime_ns for p in base_run.rglob("*") if p.is_file()}
    # ... and a second that trains a variant and reads ppo from the first.
    abl = tiny_profile(
        name="abl",
        algos=["ppo-g999"],
        variants=VARIANTS,
        reference=[{"results": "base", "algos": ["ppo"]}],
    )
    path = write_profile(tmp_path, abl, "abl.toml")
    out = sweep(path, results=tmp_path / "abl", progress=False)
    assert out.ok, out.manifest
    assert out.ran == {"ppo-g999/Hopper-v5/seed0": ["train", "eval"], "ppo/Hopper-v5/seed0": []}
    jobs = {j["id"]: j for j in manifest(tmp_path / "abl")["jobs"]}
    assert jobs["ppo-g999/Hopper-v5/seed0"]["variant"] == "ppo-g999"
    assert jobs["ppo-g999/Hopper-v5/seed0"]["algo"] == "ppo"
    assert jobs["ppo/Hopper-v5/seed0"]["reference"] is True
    assert jobs["ppo/Hopper-v5/seed0"]["run_dir"] == "../base/runs/ppo/Hopper-v5/seed0"
    assert {p.name: p.stat().st_mtime_ns for p in base_run.rglob("*") if p.is_file()} == before

    runs = R.list_runs(tmp_path / "abl").set_index("algo")
    assert runs.loc["ppo-g999", "gamma"] == 0.999 and runs.loc["ppo", "gamma"] == 0.99
    assert runs.loc["ppo-g999", "base_algo"] == "ppo" and runs["done"].all()
    noise = R.load_eval(tmp_path / "abl", "noise")
    assert sorted(noise["algo"]) == ["ppo", "ppo-g999"]
    assert_read_rows_are_the_sources(noise, "algo", "ppo", R.load_eval(tmp_path / "base", "noise"))
    best = R.load_best(tmp_path / "abl")
    assert set(best["algo"]) == {"ppo", "ppo-g999"} and best["final_ret"].notna().all()
    # The variant trained at its own discount: its config says so.
    cfg = pd.read_json(
        tmp_path / "abl" / "runs" / "ppo-g999" / "Hopper-v5" / "seed0" / "config.json", typ="series"
    )
    assert cfg["gamma"] == 0.999 and cfg["algo"] == "ppo"

    # Another evaluation grid here than there: the reference fails, saying why; nothing is
    # trained or evaluated in the other folder.
    abl["evaluate"]["noise"]["levels"] = [0.3]
    write_profile(tmp_path, abl, "abl.toml")
    out = sweep(path, results=tmp_path / "abl", progress=False)
    assert out.failed == ["ppo/Hopper-v5/seed0"]
    err = {j["id"]: j for j in manifest(tmp_path / "abl")["jobs"]}["ppo/Hopper-v5/seed0"]["error"]
    assert "not evaluated with this profile's evaluation settings" in err
    assert "ppo/Hopper-v5/seed0" not in stages_run(tmp_path / "abl")
    assert {p.name: p.stat().st_mtime_ns for p in base_run.rglob("*") if p.is_file()} == before


def test_a_profile_that_only_reads_takes_each_task_from_the_study_that_evaluated_it_alike(
    tmp_path,
):
    """A profile with no algorithms of its own reads Hopper from one folder and Swimmer from
    another. The second was swept by a profile that writes its grid another way (its
    fingerprint differs) and evaluates Swimmer as the reader does: its runs count as
    evaluated. Once the reader's Swimmer grid differs, they fail, saying why."""
    hop = tiny_profile(name="hop", algos=["ppo"])
    swim = tiny_profile(name="swim", algos=["ppo"], envs=["Swimmer-v5"])
    swim["evaluate"]["noise"] = {"levels": {"default": [0.3], "Swimmer-v5": [0.2]}}
    for prof in (hop, swim):
        path = write_profile(tmp_path, prof, f"{prof['name']}.toml")
        assert sweep(path, results=tmp_path / prof["name"], progress=False).ok
    reader = tiny_profile(
        name="reader",
        algos=[],
        envs=["Hopper-v5", "Swimmer-v5"],
        reference=[
            {"results": "hop", "algos": ["ppo"], "envs": ["Hopper-v5"]},
            {"results": "swim", "algos": ["ppo"], "envs": ["Swimmer-v5"]},
        ],
    )
    a, b = (parse_profile(p) for p in (reader, swim))
    assert a.eval_fingerprint() != b.eval_fingerprint()
    assert a.eval_settings("Swimmer-v5") == b.eval_settings("Swimmer-v5")
    assert a.jobs() == [] and len(a.reference_jobs()) == 2
    stamps = {p: p.stat().st_mtime_ns for p in tmp_path.glob("[hs]*/runs/**/*") if p.is_file()}
    path = write_profile(tmp_path, reader, "reader.toml")
    out = sweep(path, results=tmp_path / "reader", progress=False)
    assert out.ok, out.manifest
    assert out.ran == {"ppo/Hopper-v5/seed0": [], "ppo/Swimmer-v5/seed0": []}  # read only
    noise = R.load_eval(tmp_path / "reader", "noise")
    assert sorted(noise["env_id"]) == ["Hopper-v5", "Swimmer-v5"]
    swim_noise = R.load_eval(tmp_path / "swim", "noise")
    assert_read_rows_are_the_sources(noise, "env_id", "Swimmer-v5", swim_noise)
    assert R.results_path("reader", tmp_path / "reader") == tmp_path / "reader"
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps  # nothing written there

    reader["evaluate"]["noise"]["levels"] = {"default": [0.2], "Swimmer-v5": [0.3]}
    write_profile(tmp_path, reader, "reader.toml")
    out = sweep(path, results=tmp_path / "reader", progress=False)
    assert out.failed == ["ppo/Swimmer-v5/seed0"]
    err = {j["id"]: j for j in manifest(tmp_path / "reader")["jobs"]}["ppo/Swimmer-v5/seed0"]
    assert "or by a profile that evaluates Swimmer-v5 as this one does" in err["error"]


@pytest.mark.parametrize(
    "changes, match",
    [
        ({"algos": []}, "algos is empty: list the algorithms to train, or read runs"),
        ({"algos": [], "reference": [{"results": "b", "algos": ["ppo"]}], "variants": VARIANTS},
         "declared but algos is empty"),
    ],
)  # fmt: skip
def test_an_empty_algos_list_needs_references_and_no_variants(changes, match):
    with pytest.raises(ValueError, match=match):
        parse_profile(tiny_profile(**changes))
