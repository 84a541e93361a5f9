"""Run folders small enough for a test to train: shared by the tests that evaluate or watch one."""

from __future__ import annotations

from paper_repro.train import train


def tiny_hopper_run(tmp_path_factory, algo: str = "ppo") -> str:
    """A tiny Hopper policy of ``algo`` (2 epochs of 1000 steps): it falls within a few dozen
    steps, so its episodes are short and cheap to evaluate or render."""
    out = tmp_path_factory.mktemp(algo)
    train(
        algo,
        env_id="Hopper-v5",
        seed=0,
        total_steps=2000,
        out=out,
        overrides={"steps_per_epoch": 1000, "num_envs": 2, "max_ep_len": 200, "hidden": "16"},
        progress_bar=False,
    )
    return str(out)
