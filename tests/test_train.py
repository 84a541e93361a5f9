"""Training runs: learning, determinism, exact resume, run folders and the error cases."""

import json

import numpy as np
import pytest
from safetensors.torch import load_file

import toy_envs  # noqa: F401  (registers the toy tasks)
from paper_repro.cli import main as cli_main
from paper_repro.config import make_config
from paper_repro.runfolder import (
    PROGRESS_COLUMNS,
    comparable_progress,
    load_policy,
    read_progress,
    write_progress,
)
from paper_repro.train import TrainingDiverged, train

ALGOS = ["vpg", "trpo", "ppo", "pg-cmdp", "cppo", "cppo-code", "pg-cmdp-code"]
POINT = "toy_envs:PointTarget-v0"
SMALL = {"steps_per_epoch": 2000, "num_envs": 4, "max_ep_len": 30, "checkpoint_every": 100}


def small(algo: str, **extra):
    ov = dict(SMALL)
    if algo in ("cppo", "pg-cmdp"):
        ov["eta_lr"] = 0.05  # returns of PointTarget are O(10)
    ov.update(extra)
    return ov


@pytest.mark.parametrize("algo", ALGOS)
def test_each_algorithm_improves_on_point_target(tmp_path, algo):
    res = train(
        algo,
        env_id=POINT,
        seed=0,
        total_steps=2000 * 12,
        out=tmp_path,
        overrides=small(algo),
        progress_bar=False,
    )
    rets = np.array([r["ret_mean"] for r in res.progress])
    first, last = rets[0], rets[-3:].mean()
    # A random policy scores about -27 here; the optimum is about -0.5.
    assert last > first + 0.4 * abs(first), f"{algo}: {first:.2f} -> {last:.2f}"


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["ppo", "cppo", "trpo"])
def test_learning_on_mujoco_inverted_pendulum(tmp_path, algo):
    res = train(
        algo,
        env_id="InvertedPendulum-v5",
        seed=0,
        total_steps=4000 * 15,
        out=tmp_path,
        progress_bar=False,
    )
    rets = np.array([r["ret_mean"] for r in res.progress])
    assert rets[-3:].mean() > 5 * rets[0], rets


def test_same_seed_same_progress_and_weights(tmp_path):
    runs = []
    for name in ("a", "b"):
        train(
            "cppo",
            env_id="Hopper-v5",
            seed=3,
            total_steps=800 * 3,
            out=tmp_path / name,
            overrides={"steps_per_epoch": 800, "num_envs": 2, "max_ep_len": 200, "hidden": "16"},
            progress_bar=False,
        )
        runs.append(tmp_path / name)
    a, b = (comparable_progress(read_progress(r / "progress.csv")) for r in runs)
    assert a == b and len(a) == 3
    wa, wb = (load_file(str(r / "policy_final.safetensors")) for r in runs)
    assert all((wa[k] == wb[k]).all() for k in wa)
    # A different seed gives a different run (the test can fail).
    train(
        "cppo",
        env_id="Hopper-v5",
        seed=4,
        total_steps=800 * 3,
        out=tmp_path / "c",
        overrides={"steps_per_epoch": 800, "num_envs": 2, "max_ep_len": 200, "hidden": "16"},
        progress_bar=False,
    )
    assert comparable_progress(read_progress(tmp_path / "c" / "progress.csv")) != a


@pytest.mark.parametrize("algo", ["cppo", "trpo", "cppo-code"])
def test_resume_after_kill_equals_uninterrupted(tmp_path, algo):
    ov = {
        "steps_per_epoch": 600,
        "num_envs": 2,
        "max_ep_len": 150,
        "hidden": "16",
        "checkpoint_every": 2,
    }
    steps = 600 * 6

    def run(out, **kw):
        return train(
            algo,
            env_id="Hopper-v5",
            seed=1,
            total_steps=steps,
            out=tmp_path / out,
            overrides=ov,
            progress_bar=False,
            **kw,
        )

    run("full")
    # "Kill" after 3 epochs: the last checkpoint is at epoch 2, so epoch 3 is redone on resume.
    run("cut", stop_after_epochs=3)
    assert not (tmp_path / "cut" / "done.json").exists()
    with pytest.raises(ValueError, match="--resume"):
        run("cut")
    run("cut", resume=True)
    full = comparable_progress(read_progress(tmp_path / "full" / "progress.csv"))
    cut = comparable_progress(read_progress(tmp_path / "cut" / "progress.csv"))
    assert cut == full
    for name in ("policy_final.safetensors", "policy_best.safetensors"):
        wa, wb = load_file(str(tmp_path / "full" / name)), load_file(str(tmp_path / "cut" / name))
        assert all((wa[k] == wb[k]).all() for k in wa), name


def test_run_killed_while_saving_its_final_files_finishes_on_resume(tmp_path, capsys):
    """The final-save window: the last checkpoint is on disk, policy_final and done.json are
    not. A resume must write them from the checkpoint, byte for byte as an uninterrupted run."""
    ov = {"steps_per_epoch": 600, "num_envs": 2, "max_ep_len": 150, "hidden": "16"}
    kw = dict(env_id="Hopper-v5", seed=2, total_steps=600 * 3, overrides=ov, progress_bar=False)
    train("cppo-code", out=tmp_path / "full", **kw)
    train("cppo-code", out=tmp_path / "cut", **kw)
    cut = tmp_path / "cut"
    final = (cut / "policy_final.safetensors").read_bytes()
    done = (cut / "done.json").read_bytes()
    assert done == (tmp_path / "full" / "done.json").read_bytes()  # no clock time in it
    (cut / "policy_final.safetensors").unlink()
    (cut / "done.json").unlink()
    assert (cut / "checkpoint.safetensors").exists()
    res = train("cppo-code", out=cut, resume=True, **kw)
    assert res.finished_from_checkpoint and res.complete and not res.already_complete
    assert (cut / "policy_final.safetensors").read_bytes() == final
    assert (tmp_path / "full" / "policy_final.safetensors").read_bytes() == final
    assert (cut / "done.json").read_bytes() == done
    assert len(read_progress(cut / "progress.csv")) == 3
    # The CLI says what it did, and reports success only for a finished folder.
    (cut / "done.json").unlink()
    args = ["train", "--algo", "cppo-code", "--env", "Hopper-v5", "--seed", "2"]
    args += ["--total-steps", "1800", "--out", str(cut), "--resume", "--no-progress"]
    for k, v in ov.items():
        args += ["--set", f"{k}={v}"]
    assert cli_main(args) == 0
    assert "final files were missing" in capsys.readouterr().out
    assert (cut / "done.json").exists()


def test_policy_files_are_byte_stable_and_world_readable(tmp_path):
    ov = {"steps_per_epoch": 400, "num_envs": 2, "max_ep_len": 100, "hidden": "8"}
    for name in ("a", "b"):
        train(
            "ppo",
            env_id="Hopper-v5",
            seed=5,
            total_steps=800,
            out=tmp_path / name,
            overrides=ov,
            progress_bar=False,
        )
    for f in ("policy_final.safetensors", "policy_best.safetensors"):
        a, b = tmp_path / "a" / f, tmp_path / "b" / f
        assert a.read_bytes() == b.read_bytes(), f
    for f in ("policy_final.safetensors", "checkpoint.safetensors", "progress.csv"):
        mode = (tmp_path / "a" / f).stat().st_mode
        assert mode & 0o044 == 0o044, (
            f,
            oct(mode),
        )  # the checkpoint holds a wall time: not byte-stable


def test_complete_run_is_not_trained_again(tmp_path):
    kw = dict(
        env_id=POINT,
        seed=0,
        total_steps=2000,
        out=tmp_path,
        overrides=small("ppo"),
        progress_bar=False,
    )
    first = train("ppo", **kw)
    mtime = (tmp_path / "progress.csv").stat().st_mtime_ns
    again = train("ppo", **kw)
    assert not first.already_complete and again.already_complete
    assert (tmp_path / "progress.csv").stat().st_mtime_ns == mtime


def test_run_folder_contents(tmp_path):
    train(
        "cppo",
        env_id=POINT,
        seed=0,
        total_steps=4000,
        out=tmp_path,
        overrides=small("cppo"),
        progress_bar=False,
    )
    cfg = json.loads((tmp_path / "config.json").read_text())
    assert cfg["algo"] == "cppo" and cfg["alpha"] == 0.9 and cfg["hidden"] == [64, 32]
    meta = json.loads((tmp_path / "meta.json").read_text())
    assert {"torch", "gymnasium", "mujoco"} <= set(meta["versions"]) and "commit" in meta["git"]
    # The CPU: its float kernels decide whether two machines give the same numbers.
    assert meta["cpu"]["model"] and set(meta["cpu"]) == {"model", "avx512f", "avx2", "fma"}
    assert all(isinstance(meta["cpu"][f], bool) for f in ("avx512f", "avx2", "fma"))
    rows = read_progress(tmp_path / "progress.csv")
    assert [r["epoch"] for r in rows] == [0, 1] and rows[-1]["total_steps"] == 4000
    assert all(
        r["eta"] is not None and r["lam"] is not None and r["beta"] is not None for r in rows
    )
    tensors, pcfg, info = load_policy(tmp_path / "policy_best.safetensors")
    assert pcfg.algo == "cppo" and "epoch" in info and any(k.startswith("v.") for k in tensors)
    assert not list(tmp_path.glob("*.pkl")) and not list(tmp_path.glob("*.pt"))


def test_nan_stops_with_clear_message_and_keeps_last_checkpoint(tmp_path):
    toy_envs.NaNReward.counter = 0
    toy_envs.NaNReward.steps_before_nan = 2000 * 3 + 5
    with pytest.raises(TrainingDiverged, match="NaN"):
        train(
            "ppo",
            env_id="toy_envs:NaNReward-v0",
            seed=0,
            total_steps=2000 * 8,
            out=tmp_path,
            overrides=small("ppo", checkpoint_every=1),
            progress_bar=False,
        )
    from safetensors import safe_open

    with safe_open(str(tmp_path / "checkpoint.safetensors"), framework="pt") as f:
        assert json.loads(f.metadata()["state"])["epoch"] == 3  # the three good epochs


@pytest.mark.parametrize(
    "algo, overrides, message",
    [
        ("sac", {}, "unknown algorithm 'sac'; allowed: vpg, trpo, ppo"),
        ("cppo", {"alpha": 1.0}, "alpha must be in the open interval"),
        ("cppo", {"alpha": 0.0}, "alpha must be in the open interval"),
        ("ppo", {"total_steps": 0}, "total_steps must be a positive"),
        ("ppo", {"steps_per_epoch": -5}, "steps_per_epoch must be a positive"),
        ("ppo", {"no_such_key": 1}, "unknown config key.*no_such_key.*allowed"),
        ("ppo", {"alpha": 0.5}, "unknown config key"),
        ("ppo", {"steps_per_epoch": 1001, "num_envs": 4}, "divisible"),
        ("cppo", {"beta_fraction": 0.05}, "beta_fraction"),
        ("ppo", {"gamma": "abc"}, "gamma must be of type float"),
    ],
)
def test_bad_config_is_rejected_with_allowed_values(algo, overrides, message):
    with pytest.raises(ValueError, match=message):
        make_config(algo, overrides)


def test_bad_envs_are_rejected(tmp_path):
    with pytest.raises(ValueError, match="unknown or unavailable environment 'NoSuchEnv-v9'"):
        train("ppo", env_id="NoSuchEnv-v9", total_steps=100, out=tmp_path / "a", progress_bar=False)
    with pytest.raises(ValueError, match="Discrete action space.*Box"):
        train("ppo", env_id="CartPole-v1", total_steps=100, out=tmp_path / "b", progress_bar=False)


def test_out_with_another_runs_config_is_refused(tmp_path):
    train(
        "ppo",
        env_id=POINT,
        seed=0,
        total_steps=2000,
        out=tmp_path,
        overrides=small("ppo"),
        progress_bar=False,
    )
    with pytest.raises(ValueError, match="incompatible config.*seed"):
        train(
            "ppo",
            env_id=POINT,
            seed=1,
            total_steps=2000,
            out=tmp_path,
            overrides=small("ppo"),
            progress_bar=False,
        )


def test_cli_train_and_error_exit(tmp_path, capsys):
    code = cli_main(
        [
            "train",
            "--algo",
            "ppo",
            "--env",
            POINT,
            "--total-steps",
            "2000",
            "--out",
            str(tmp_path),
            "--no-progress",
            "--set",
            "steps_per_epoch=2000",
            "--set",
            "max_ep_len=30",
        ]
    )
    assert code == 0 and (tmp_path / "done.json").exists()
    code = cli_main(
        ["train", "--algo", "ppo", "--env", POINT, "--out", str(tmp_path / "x"), "--set", "bogus=1"]
    )
    assert code == 2 and "unknown config key" in capsys.readouterr().err


def test_progress_rows_round_trip_byte_for_byte(tmp_path):
    """``--resume`` reads progress.csv back and writes it again: finished rows must not change,
    whatever floats they hold (here ones whose shortest repr needs 17 digits)."""
    rng = np.random.default_rng(3)
    rows = []
    for epoch in range(20):
        row = {k: None for k in PROGRESS_COLUMNS}
        row.update(epoch=epoch, total_steps=4000 * (epoch + 1), n_episodes=4, pi_iters=80)
        for k in ("ret_mean", "ret_std", "eta", "lam", "kl", "loss_v", "time", "sps"):
            row[k] = float(rng.normal() * 10 ** rng.uniform(-6, 4)) + 1e-17 * epoch
        rows.append(row)
    path = tmp_path / "progress.csv"
    write_progress(path, rows)
    first = path.read_bytes()
    write_progress(path, read_progress(path))
    assert path.read_bytes() == first
    assert read_progress(path)[5]["ret_mean"] == rows[5]["ret_mean"]
    assert read_progress(path)[5]["eta"] == rows[5]["eta"]


def test_cppo_code_with_its_penalty_off_is_ppo_bit_for_bit(tmp_path):
    """u_t = 0 (delay 0) turns cppo-code into PPO at the same gamma: the same progress file,
    but for the timing columns and the multipliers cppo-code logs (nu as eta, lambda, beta,
    the penalised share of steps, here 0), which PPO does not have and which no longer touch the update."""
    common = {"steps_per_epoch": 800, "num_envs": 2, "max_ep_len": 200, "hidden": "16"}
    runs = {}
    for algo, extra in (("ppo", {"gamma": 0.999}), ("cppo-code", {"delay": 0.0})):
        res = train(
            algo,
            env_id="Hopper-v5",
            seed=4,
            total_steps=800 * 4,
            out=tmp_path / algo,
            overrides={**common, **extra},
            progress_bar=False,
        )
        assert res.config.gamma == 0.999  # cppo-code's own Hopper setting; PPO's by override
        runs[algo] = comparable_progress(read_progress(tmp_path / algo / "progress.csv"))
    multipliers = ("eta", "nu", "lam", "beta", "penalised_frac")
    ppo, code = runs["ppo"], runs["cppo-code"]
    assert [{k: v for k, v in r.items() if k not in multipliers} for r in ppo] == [
        {k: v for k, v in r.items() if k not in multipliers} for r in code
    ]
    assert all(r[k] is None for r in ppo for k in multipliers)
    assert all(r["lam"] is not None and r["nu"] is not None and r["eta"] is None for r in code)
    assert all(r["penalised_frac"] == 0.0 for r in code)  # delay 0: no step is penalised
    a = load_file(str(tmp_path / "ppo" / "policy_final.safetensors"))
    b = load_file(str(tmp_path / "cppo-code" / "policy_final.safetensors"))
    assert a.keys() == b.keys() and all(bool((a[k] == b[k]).all()) for k in a)
    # With the penalty on, the runs part (the test can fail).
    train(
        "cppo-code",
        env_id="Hopper-v5",
        seed=4,
        total_steps=800 * 4,
        out=tmp_path / "on",
        overrides={**common, "delay": 1.0, "nu_start": 1e4, "lambda_init": 5.0},
        progress_bar=False,
    )
    on = comparable_progress(read_progress(tmp_path / "on" / "progress.csv"))
    assert [r["loss_pi"] for r in on] != [r["loss_pi"] for r in code]
    # nu_start far above every return estimate: the first epoch penalises every step with V != 0.
    assert on[0]["penalised_frac"] > 0.9 and all(0.0 <= r["penalised_frac"] <= 1.0 for r in on)


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["cppo", "pg-cmdp"])
def test_gradient_eta_rule_reproduces_the_committed_lite_runs(tmp_path, algo):
    """The lite runs were made before eta_rule existed: their first epochs, retrained from their
    own config.json with today's code (eta_rule "gradient", the default), match bit for bit.
    Bit identity holds on the machine kind the runs were made on (float kernels may differ
    elsewhere), hence slow, not in CI's default set."""
    from pathlib import Path

    run = Path(__file__).parent.parent / "results" / "lite" / "runs" / algo / "Hopper-v5" / "seed0"
    cfg = json.loads((run / "config.json").read_text())
    assert "eta_rule" not in cfg
    keep = {k: v for k, v in cfg.items() if k not in ("algo", "env_id", "seed", "total_steps")}
    train(
        algo,
        env_id=cfg["env_id"],
        seed=cfg["seed"],
        total_steps=cfg["total_steps"],
        out=tmp_path,
        overrides=keep,
        progress_bar=False,
        stop_after_epochs=3,
    )
    theirs = comparable_progress(read_progress(run / "progress.csv"))[:3]
    # Columns added since (penalised_frac) are not in the committed file.
    ours = [
        {k: r[k] for k in theirs[0]}
        for r in comparable_progress(read_progress(tmp_path / "progress.csv"))
    ]
    assert ours == theirs


@pytest.mark.parametrize("algo", ["ppo", "cppo-code"])
def test_a_longer_budget_only_moves_the_stop(tmp_path, algo):
    """Nothing in training depends on total_steps but when to stop: the first epochs of a long
    run are the short run of the same seed and config, bit for bit (on one machine), and so is
    the short run's final policy the long run's policy at that epoch (its checkpoint)."""
    ov = {"steps_per_epoch": 600, "num_envs": 2, "max_ep_len": 150, "hidden": "16",
          "checkpoint_every": 2}  # fmt: skip
    kw = dict(env_id="Hopper-v5", seed=4, overrides=ov, progress_bar=False)
    train(algo, total_steps=600 * 2, out=tmp_path / "short", **kw)
    train(algo, total_steps=600 * 6, out=tmp_path / "long", stop_after_epochs=2, **kw)
    short = comparable_progress(read_progress(tmp_path / "short" / "progress.csv"))
    long_ = comparable_progress(read_progress(tmp_path / "long" / "progress.csv"))
    assert short == long_[:2]
    final = load_file(str(tmp_path / "short" / "policy_final.safetensors"))
    at2 = load_file(str(tmp_path / "long" / "checkpoint.safetensors"))
    assert all((final[k] == at2[k]).all() for k in final)
    train(algo, total_steps=600 * 6, out=tmp_path / "long", resume=True, **kw)
    assert comparable_progress(read_progress(tmp_path / "long" / "progress.csv"))[:2] == short


def test_max_ep_len_defaults_to_the_environments_registered_time_limit():
    # Gymnasium registers Pendulum-v1 with a 200-step limit and the MuJoCo tasks with 1000.
    pendulum = make_config("ppo", {"env_id": "Pendulum-v1"})
    assert pendulum.max_ep_len == 200 and pendulum.registered_max_ep_len is None
    hopper = make_config("ppo", {"env_id": "Hopper-v5"})
    assert hopper.max_ep_len == 1000 and hopper.registered_max_ep_len is None
    # PointTarget is registered without a limit (it ends its episodes itself): SpinningUp's 1000.
    assert make_config("ppo", {"env_id": POINT}).max_ep_len == 1000


def test_an_explicit_max_ep_len_is_recorded_beside_the_registered_limit():
    cfg = make_config("ppo", {"env_id": "Pendulum-v1", "max_ep_len": 50})
    assert (cfg.max_ep_len, cfg.registered_max_ep_len) == (50, 200)
    same = make_config("ppo", {"env_id": "Pendulum-v1", "max_ep_len": 200})
    assert (same.max_ep_len, same.registered_max_ep_len) == (200, None)
    with pytest.raises(ValueError, match="registered_max_ep_len is recorded, not set.*200"):
        make_config("ppo", {"env_id": "Pendulum-v1", "registered_max_ep_len": 7})


def test_training_on_pendulum_keeps_its_200_step_episodes(tmp_path):
    """Each of 2 copies runs 400 steps per epoch: two complete 200-step Pendulum episodes each
    (a 1000-step limit would leave none complete)."""
    res = train(
        "ppo",
        env_id="Pendulum-v1",
        seed=0,
        total_steps=800,
        out=tmp_path,
        overrides={"steps_per_epoch": 800, "num_envs": 2, "hidden": "8", "train_pi_iters": 2},
        progress_bar=False,
    )
    (row,) = read_progress(tmp_path / "progress.csv")
    assert row["len_mean"] == 200 and row["n_episodes"] == 4
    assert json.loads((tmp_path / "config.json").read_text())["max_ep_len"] == 200
    assert res.config.max_ep_len == 200


def test_the_committed_run_folders_are_compatible_with_todays_configs():
    """A run folder written before a config field existed (eta_rule, registered_max_ep_len, ...)
    is the same run as today's config built from its config.json: resuming it is allowed."""
    from pathlib import Path

    from paper_repro.train import _prepare_out

    runs = sorted((Path(__file__).parent.parent / "results").glob("*/runs/*/*/seed*"))
    assert len(runs) > 200
    for run in runs:
        stored = json.loads((run / "config.json").read_text())
        cfg = make_config(stored["algo"], {k: v for k, v in stored.items() if k != "algo"})
        assert _prepare_out(run, cfg, resume=False) == "complete", run


def test_another_time_limit_is_an_incompatible_config(tmp_path):
    kw = dict(env_id=POINT, seed=0, total_steps=2000, progress_bar=False)
    train("ppo", out=tmp_path, overrides=small("ppo"), **kw)
    with pytest.raises(ValueError, match="incompatible config.*max_ep_len: 30 there, 20 now"):
        train("ppo", out=tmp_path, overrides=small("ppo", max_ep_len=20), **kw)


def test_train_refuses_an_environment_object_and_says_to_pass_an_id(tmp_path):
    import gymnasium as gym

    env = gym.make("Pendulum-v1")
    try:
        with pytest.raises(TypeError, match="registered environment id.*gymnasium.register"):
            train("ppo", env_id=env, total_steps=800, out=tmp_path, progress_bar=False)
    finally:
        env.close()
    assert not any(tmp_path.iterdir())


def test_a_stored_config_keeps_the_time_limit_it_recorded():
    from paper_repro.config import config_from_dict, config_to_dict

    cfg = make_config("ppo", {"env_id": "Pendulum-v1", "max_ep_len": 50})
    assert config_from_dict(config_to_dict(cfg)) == cfg
    stored = {**config_to_dict(cfg), "registered_max_ep_len": 300}  # registered otherwise then
    assert config_from_dict(stored).registered_max_ep_len == 300


def test_a_finished_run_extended_to_more_steps_is_the_run_trained_that_long(tmp_path):
    """`train --resume --total-steps N` with N above a finished run's steps goes on from its
    last checkpoint: the numbers equal a run trained to N from the start, only total_steps may
    differ, and meta.json records the extension."""
    import filecmp

    from paper_repro.cli import main as cli_main

    base = ["train", "--algo", "cppo-code", "--env", "Hopper-v5", "--seed", "3", "--no-progress",
            "--set", "steps_per_epoch=400", "--set", "num_envs=2", "--set", "max_ep_len=50",
            "--set", "hidden=8"]  # fmt: skip
    a, b = tmp_path / "a", tmp_path / "b"
    assert cli_main([*base, "--total-steps", "800", "--out", str(a)]) == 0
    assert cli_main([*base, "--total-steps", "2000", "--out", str(a), "--resume"]) == 0
    assert cli_main([*base, "--total-steps", "2000", "--out", str(b)]) == 0
    rows = [comparable_progress(read_progress(d / "progress.csv")) for d in (a, b)]
    assert rows[0] == rows[1] and len(rows[0]) == 5
    for name in ("policy_final.safetensors", "policy_best.safetensors", "done.json", "config.json"):
        assert filecmp.cmp(a / name, b / name, shallow=False), name
    (ext,) = json.loads((a / "meta.json").read_text())["extended"]
    assert (ext["from_total_steps"], ext["to_total_steps"]) == (800, 2000)
    # Fewer steps, another setting, or no --resume: refused, and the run stays as it is.
    with pytest.raises(ValueError, match="would not extend it"):
        train("cppo-code", env_id="Hopper-v5", seed=3, total_steps=1200, out=a, resume=True,
              progress_bar=False, overrides={"steps_per_epoch": 400, "num_envs": 2,
                                              "max_ep_len": 50, "hidden": "8"})  # fmt: skip
    assert cli_main([*base, "--total-steps", "2400", "--out", str(a), "--set", "gamma=0.9",
                     "--resume"]) == 2  # fmt: skip
    assert (a / "done.json").is_file() and json.loads((a / "done.json").read_text())["epochs"] == 5
