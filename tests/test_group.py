"""Seed groups (several seeds in one process): each seed's run folder is what it would be
alone, every algorithm; a NaN stops one run only; a killed group resumes to the same result;
the batched critic agrees with the exact one to float rounding."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from safetensors.torch import load_file

import toy_envs  # noqa: F401  (registers the toy tasks)
from paper_repro.runfolder import comparable_progress, read_progress
from paper_repro.train import train, train_seeds

ALGOS = ["vpg", "trpo", "ppo", "pg-cmdp", "cppo", "cppo-code", "pg-cmdp-code"]
SMALL = {"steps_per_epoch": 800, "num_envs": 2, "max_ep_len": 200, "hidden": "16"}


def progress(folder):
    return comparable_progress(read_progress(folder / "progress.csv"))


def weights(folder, which="final"):
    return load_file(str(folder / f"policy_{which}.safetensors"))


def same_weights(a, b) -> bool:
    return a.keys() == b.keys() and all(bool((a[k] == b[k]).all()) for k in a)


@pytest.mark.parametrize("algo", ALGOS)
def test_each_seed_of_a_group_is_its_run_alone_bit_for_bit(tmp_path, algo):
    seeds = [3, 5]
    group = train_seeds(
        algo,
        "Hopper-v5",
        seeds,
        total_steps=800 * 3,
        outs=[tmp_path / "group" / f"seed{s}" for s in seeds],
        overrides=SMALL,
        progress_bar=False,
    )
    assert all(r.failed is None for r in group)
    for s in seeds:
        alone = tmp_path / "alone" / f"seed{s}"
        train(algo, "Hopper-v5", s, 800 * 3, alone, overrides=SMALL, progress_bar=False)
        assert progress(tmp_path / "group" / f"seed{s}") == progress(alone)
        for which in ("final", "best"):
            assert same_weights(
                weights(tmp_path / "group" / f"seed{s}", which), weights(alone, which)
            )
    # The two seeds are different runs (the comparison can fail).
    assert progress(tmp_path / "group" / "seed3") != progress(tmp_path / "group" / "seed5")
    meta = json.loads((tmp_path / "group" / "seed3" / "meta.json").read_text())
    assert meta["trainer"] == {"kind": "seed-group", "seeds_in_process": 2, "batched_critic": False}
    assert json.loads((alone / "meta.json").read_text())["trainer"]["kind"] == "single"


@pytest.mark.parametrize("env_id", ["toy_envs:PointTarget-v0", "Ant-v5"])
def test_gymnasium_and_lean_backends_in_a_group(tmp_path, env_id):
    """Envs stepped copy by copy (Gymnasium's, and the lean Ant backend) work in groups too."""
    ov = {"steps_per_epoch": 400, "num_envs": 2, "max_ep_len": 50, "hidden": "8"}
    train_seeds(
        "ppo",
        env_id,
        [0, 1],
        800,
        [tmp_path / "g0", tmp_path / "g1"],
        overrides=ov,
        progress_bar=False,
    )
    train("ppo", env_id, 1, 800, tmp_path / "a1", overrides=ov, progress_bar=False)
    assert progress(tmp_path / "g1") == progress(tmp_path / "a1")


def test_a_nan_in_one_seed_stops_that_seed_only(tmp_path):
    ov = {"steps_per_epoch": 120, "num_envs": 2, "checkpoint_every": 1, "hidden": "8"}
    seeds = [6, 7, 8]
    outs = [tmp_path / f"seed{s}" for s in seeds]
    res = train_seeds(
        "ppo", "toy_envs:NaNForSeed-v0", seeds, 120 * 4, outs, overrides=ov, progress_bar=False
    )
    bad = res[1]
    assert "NaN/inf" in bad.failed and not (outs[1] / "done.json").exists()
    assert res[0].failed is None and res[2].failed is None
    assert (outs[0] / "done.json").exists() and (outs[2] / "done.json").exists()
    # Seed 7's copies turn NaN in the first epoch (their 40th step): nothing was checkpointed.
    assert (
        len(read_progress(outs[1] / "progress.csv")) == 0
        if (outs[1] / "progress.csv").exists()
        else True
    )
    # The survivors are the runs they would be alone.
    alone = tmp_path / "alone8"
    train("ppo", "toy_envs:NaNForSeed-v0", 8, 120 * 4, alone, overrides=ov, progress_bar=False)
    assert progress(outs[2]) == progress(alone)
    with pytest.raises(Exception, match="NaN/inf"):
        train(
            "ppo",
            "toy_envs:NaNForSeed-v0",
            7,
            120 * 4,
            tmp_path / "alone7",
            overrides=ov,
            progress_bar=False,
        )


def test_a_group_with_one_run_behind_is_brought_level(tmp_path):
    """One run's checkpoint older than the others' (say, its folder restored from a backup):
    the laggard trains alone up to the others, then all go on together; the exact trainer
    gives the uninterrupted result whatever the grouping."""
    ov = {**SMALL, "checkpoint_every": 1}
    seeds = [0, 1, 2]
    kw = dict(overrides=ov, progress_bar=False)
    full = [tmp_path / "full" / f"s{s}" for s in seeds]
    train_seeds("cppo", "Hopper-v5", seeds, 800 * 4, full, **kw)
    cut = [tmp_path / "cut" / f"s{s}" for s in seeds]
    train_seeds("cppo", "Hopper-v5", seeds, 800 * 4, cut, stop_after_epochs=1, **kw)
    shutil.copytree(cut[2], tmp_path / "older")  # seed 2 as it was after epoch 1
    train_seeds("cppo", "Hopper-v5", seeds, 800 * 4, cut, resume=True, stop_after_epochs=1, **kw)
    shutil.rmtree(cut[2])
    shutil.copytree(tmp_path / "older", cut[2])  # seed 2 lags one epoch behind
    train_seeds("cppo", "Hopper-v5", seeds, 800 * 4, cut, resume=True, **kw)
    for a, b in zip(full, cut, strict=True):
        assert progress(a) == progress(b) and len(progress(a)) == 4
        assert same_weights(weights(a), weights(b))


@pytest.mark.parametrize("batched", [False, True])
@pytest.mark.parametrize("phase", ["one", "two"])
def test_a_group_killed_while_checkpointing_resumes_to_the_uninterrupted_result(
    tmp_path, batched, phase
):
    """Killed during the two-phase checkpoint: in phase one (only seed 0 had written its next
    checkpoint) the group resumes from the epoch before; in phase two (seed 0's renamed, the
    others' still pending) it resumes from the new one. Either way every run ends as an
    uninterrupted group's, the batched critic included (the group stays whole)."""
    from paper_repro.runfolder import CHECKPOINT, NEXT_CHECKPOINT

    ov = {**SMALL, "checkpoint_every": 1}
    seeds = [0, 1, 2]
    kw = dict(overrides=ov, progress_bar=False, batched_critic=batched)
    full = [tmp_path / "full" / f"s{s}" for s in seeds]
    train_seeds("cppo", "Hopper-v5", seeds, 800 * 4, full, **kw)
    cut = [tmp_path / "cut" / f"s{s}" for s in seeds]
    train_seeds("cppo", "Hopper-v5", seeds, 800 * 4, cut, stop_after_epochs=1, **kw)
    older = [(c / CHECKPOINT).read_bytes() for c in cut]  # every run after epoch 1
    train_seeds("cppo", "Hopper-v5", seeds, 800 * 4, cut, resume=True, stop_after_epochs=1, **kw)
    if phase == "one":  # seed 0 wrote its epoch-2 checkpoint as 'next'; the others had not
        (cut[0] / CHECKPOINT).rename(cut[0] / NEXT_CHECKPOINT)
        for c, data in zip(cut, older, strict=True):
            (c / CHECKPOINT).write_bytes(data)
    else:  # all wrote theirs; seed 0's was renamed, the others' are still 'next'
        for c, data in zip(cut[1:], older[1:], strict=True):
            (c / CHECKPOINT).rename(c / NEXT_CHECKPOINT)
            (c / CHECKPOINT).write_bytes(data)
    train_seeds("cppo", "Hopper-v5", seeds, 800 * 4, cut, resume=True, **kw)
    for a, b in zip(full, cut, strict=True):
        assert not (b / NEXT_CHECKPOINT).exists()
        assert progress(a) == progress(b) and len(progress(a)) == 4
        assert same_weights(weights(a), weights(b))


def test_the_batched_critic_agrees_to_float_rounding(tmp_path):
    """The first epoch's rollout is the same; the critic fit differs only by rounding (the
    batched kernels sum in another order), so the fitted weights agree to ~1e-6 relative and
    the runs then drift apart slowly, as two float orders of one computation do."""
    seeds = [0, 1, 2]
    kw = dict(overrides={**SMALL, "checkpoint_every": 1}, progress_bar=False, stop_after_epochs=1)
    exact = [tmp_path / "exact" / f"s{s}" for s in seeds]
    batched = [tmp_path / "batched" / f"s{s}" for s in seeds]
    train_seeds("ppo", "Hopper-v5", seeds, 800 * 3, exact, **kw)
    train_seeds("ppo", "Hopper-v5", seeds, 800 * 3, batched, batched_critic=True, **kw)
    for a, b in zip(exact, batched, strict=True):
        pa, pb = progress(a)[0], progress(b)[0]
        for k in ("ret_mean", "ret_std", "kl", "loss_pi", "entropy"):
            assert pa[k] == pb[k], k  # the rollout and the policy step do not touch the critic
        assert pa["loss_v"] == pytest.approx(pb["loss_v"], rel=1e-5)
        ca = load_file(str(a / "checkpoint.safetensors"))
        cb = load_file(str(b / "checkpoint.safetensors"))
        for key in ca:
            if key.startswith("v."):
                np.testing.assert_allclose(ca[key].numpy(), cb[key].numpy(), rtol=1e-4, atol=1e-6)
        assert any(not bool((ca[k] == cb[k]).all()) for k in ca if k.startswith("v."))


def test_a_sweep_trains_seed_groups_with_the_same_results(tmp_path):
    """seeds_per_process groups a profile's jobs by (label, env, config): the same run folders
    as one run per task, and each run's meta.json says which trainer made it."""
    from test_sweep import tiny_profile, write_profile

    from paper_repro.analysis.results import check_one_trainer, list_runs
    from paper_repro.sweep import sweep, sweep_log

    prof = tiny_profile(algos=["ppo"], seeds=[0, 1, 2], evaluate={"none": {}})
    path = write_profile(tmp_path, prof)
    alone = sweep(path, results=tmp_path / "alone", progress=False)
    grouped = sweep(path, results=tmp_path / "grouped", progress=False, seeds_per_process=2)
    assert alone.ok and grouped.ok
    trains = [e for e in sweep_log(tmp_path / "grouped") if e["event"] == "train"]
    assert len(trains) == 3
    for s in (0, 1, 2):
        rel = f"runs/ppo/Hopper-v5/seed{s}"
        assert progress(tmp_path / "alone" / rel) == progress(tmp_path / "grouped" / rel)
    runs = list_runs(tmp_path / "grouped")
    assert set(runs["trainer"]) == {"reference"}
    metas = [
        json.loads((tmp_path / "grouped" / r / "meta.json").read_text()) for r in runs["run_dir"]
    ]
    assert sorted(m["trainer"]["seeds_in_process"] for m in metas) == [1, 2, 2]
    # A group's runs share one clock: the manifest gives each its share, so the times add up.
    jobs = json.loads((tmp_path / "grouped" / "manifest.json").read_text())["jobs"]
    for j in jobs:
        run = tmp_path / "grouped" / j["run_dir"]
        clock = read_progress(run / "progress.csv")[-1]["time"]
        size = json.loads((run / "meta.json").read_text())["trainer"]["seeds_in_process"]
        assert j["train_seconds"] == round(clock / size, 2)
    check_one_trainer(runs)
    mixed = runs.assign(trainer=["reference", "batched-critic", "reference"])
    with pytest.raises(ValueError, match="mix runs of two trainers"):
        check_one_trainer(mixed)


def test_cli_trains_a_seed_group(tmp_path, capsys):
    from paper_repro.cli import main, parse_seeds

    assert parse_seeds("0-2,5") == [0, 1, 2, 5]
    with pytest.raises(ValueError, match="--seeds"):
        parse_seeds("3-1")
    args = ["train", "--algo", "vpg", "--env", "toy_envs:PointTarget-v0", "--seeds", "0-1"]
    args += ["--total-steps", "400", "--out", str(tmp_path / "g"), "--no-progress"]
    args += ["--set", "steps_per_epoch=200", "--set", "num_envs=2", "--set", "hidden=8"]
    assert main(args) == 0
    assert (tmp_path / "g" / "seed0" / "done.json").exists()
    assert (tmp_path / "g" / "seed1" / "done.json").exists()
    assert main(args) == 0 and "already complete" in capsys.readouterr().out


def test_runs_of_two_cpu_kinds_are_not_compared():
    import pandas as pd

    from paper_repro.analysis.results import UNKNOWN_CPU, check_one_trainer, cpu_of
    from paper_repro.runfolder import cpu_info

    here = cpu_of({"cpu": cpu_info()})
    assert here != UNKNOWN_CPU and cpu_info()["model"] in here
    assert cpu_of({}) == UNKNOWN_CPU  # a run older than the record
    xeon = cpu_of({"cpu": {"model": "Intel Xeon", "avx512f": True, "avx2": True, "fma": True}})
    assert xeon == "Intel Xeon (avx2 avx512f fma)"
    runs = pd.DataFrame(
        {"algo": ["ppo", "cppo-code", "ppo"], "trainer": ["reference"] * 3, "cpu": [here] * 3}
    )
    check_one_trainer(runs)
    check_one_trainer(runs.assign(cpu=[here, UNKNOWN_CPU, here]))  # unknown: not counted
    with pytest.raises(ValueError, match="2 kinds of CPU"):
        check_one_trainer(runs.assign(cpu=[here, xeon, here]))


def test_cpu_kinds_shown_to_give_the_same_numbers_count_as_one_on_their_tasks_only():
    import pandas as pd

    from paper_repro.analysis.results import SAME_NUMBERS, check_one_trainer, numeric_kind

    xeon = "Intel Xeon (avx2 avx512f fma)"
    for entry in SAME_NUMBERS:
        a, b = entry["kinds"][:2]
        for env in entry["envs"]:
            assert numeric_kind(a, env) == numeric_kind(b, env)
        env = entry["envs"][0]
        assert numeric_kind(b, "NoSuchTask-v0") == b  # shown on its tasks, not on others
        runs = pd.DataFrame(
            {"algo": ["ppo", "ppo"], "trainer": ["reference"] * 2, "cpu": [a, b], "env_id": env}
        )
        check_one_trainer(runs)
        with pytest.raises(ValueError, match="2 kinds of CPU.*SAME_NUMBERS"):
            check_one_trainer(runs.assign(env_id="NoSuchTask-v0"))
        with pytest.raises(ValueError, match="2 kinds of CPU"):
            check_one_trainer(runs.assign(cpu=[a, xeon]))
        assert entry["shown"]  # every entry says how it was shown
