"""`train --tensorboard`: the progress rows as TensorBoard scalars, off by default."""

from __future__ import annotations

import builtins
import math

import pytest
from safetensors.torch import load_file

from paper_repro.cli import main as cli_main
from paper_repro.runfolder import comparable_progress, read_progress
from paper_repro.train import train

pytest.importorskip("tensorboard")
from tensorboard.backend.event_processing.event_accumulator import (  # noqa: E402
    EventAccumulator,
)

OVERRIDES = {
    "steps_per_epoch": 400,
    "num_envs": 2,
    "max_ep_len": 100,
    "hidden": "16",
    "checkpoint_every": 2,
}


def _run(out, **kw):
    return train(
        "ppo",
        env_id="Hopper-v5",
        seed=2,
        total_steps=400 * 5,
        out=out,
        overrides=OVERRIDES,
        progress_bar=False,
        **kw,
    )


def _scalars(run_dir) -> dict[str, list[tuple[int, float]]]:
    acc = EventAccumulator(str(run_dir / "tensorboard"))
    acc.Reload()
    return {tag: [(e.step, e.value) for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


def test_tensorboard_holds_every_progress_column_and_changes_no_number(tmp_path):
    _run(tmp_path / "plain")
    _run(tmp_path / "tb", tensorboard=True)
    assert not (tmp_path / "plain" / "tensorboard").exists()  # off by default
    rows = read_progress(tmp_path / "tb" / "progress.csv")
    scalars = _scalars(tmp_path / "tb")
    assert "progress/ret_mean" in scalars and "progress/loss_pi" in scalars
    for row in rows:
        for name, value in row.items():
            if name in ("epoch", "total_steps") or value is None or not math.isfinite(value):
                continue
            logged = dict(scalars[f"progress/{name}"])
            assert logged[row["total_steps"]] == pytest.approx(value, rel=1e-6), name
    # Logging changes no number of the run.
    assert comparable_progress(rows) == comparable_progress(
        read_progress(tmp_path / "plain" / "progress.csv")
    )
    a = load_file(str(tmp_path / "plain" / "policy_final.safetensors"))
    b = load_file(str(tmp_path / "tb" / "policy_final.safetensors"))
    assert all((a[k] == b[k]).all() for k in a)


def test_a_resumed_run_logs_each_epoch_once(tmp_path):
    # Killed after 3 epochs; the checkpoint is at epoch 2, so epoch 3 is trained again.
    _run(tmp_path / "r", tensorboard=True, stop_after_epochs=3)
    _run(tmp_path / "r", tensorboard=True, resume=True)
    steps = [s for s, _ in _scalars(tmp_path / "r")["progress/ret_mean"]]
    assert steps == [400 * (e + 1) for e in range(5)]
    rows = read_progress(tmp_path / "r" / "progress.csv")
    logged = dict(_scalars(tmp_path / "r")["progress/ret_mean"])
    assert [logged[r["total_steps"]] for r in rows] == pytest.approx([r["ret_mean"] for r in rows])


def test_missing_tensorboard_is_a_clear_error_and_writes_nothing(tmp_path, monkeypatch, capsys):
    real_import = builtins.__import__

    def no_tensorboard(name, *args, **kwargs):
        if name.startswith("torch.utils.tensorboard"):
            raise ImportError("TensorBoard logging requires TensorBoard")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_tensorboard)
    code = cli_main(
        [
            "train",
            "--algo",
            "ppo",
            "--total-steps",
            "400",
            "--out",
            str(tmp_path / "x"),
            "--tensorboard",
            "--no-progress",
        ]
    )
    assert code != 0
    assert "pip install tensorboard" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_sweep_tensorboard_logs_every_run_it_trains(tmp_path):
    from paper_repro.profiles import load_profile
    from paper_repro.sweep import sweep

    profile = tmp_path / "tb.toml"
    profile.write_text(
        'name = "tb"\nalgos = ["ppo"]\nenvs = ["toy_envs:PointTarget-v0"]\nseeds = [0, 1]\n'
        "total_steps = 600\n[overrides]\nsteps_per_epoch = 300\nnum_envs = 2\nmax_ep_len = 30\n"
    )
    out = sweep(profile, jobs=1, results=tmp_path / "res", progress=False, tensorboard=True)
    assert out.ok
    jobs = load_profile(profile).jobs()
    assert len(jobs) == 2
    for job in jobs:
        steps = [s for s, _ in _scalars(job.run_dir(tmp_path / "res"))["progress/ret_mean"]]
        assert steps == [300, 600]
