"""`paper-repro play`: the evaluation's episodes, their returns, and an off-screen video."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image
from tiny_runs import tiny_hopper_run

from paper_repro.cli import main as cli_main
from paper_repro.evaluate import evaluate_runs
from paper_repro.play import VIDEO_FPS, play, tile_panels, write_video


@pytest.fixture(scope="module")
def hopper_run(tmp_path_factory):
    return tiny_hopper_run(tmp_path_factory, "ppo")


def _renders() -> bool:
    import os

    import gymnasium as gym

    os.environ.setdefault("MUJOCO_GL", "egl")
    try:
        env = gym.make("Hopper-v5", render_mode="rgb_array", width=32, height=32)
        env.reset(seed=0)
        ok = env.render() is not None
        env.close()
        return ok
    except Exception:  # noqa: BLE001
        return False


def test_play_returns_are_the_evaluation_rows(hopper_run, tmp_path):
    levels = [1.0, 2.5]
    df = play(hopper_run, disturbance="mass", levels=levels, episodes=3, seed=4)
    assert list(df.columns) == ["level", "episode", "return", "length", "terminated"]
    assert len(df) == 6
    ev = evaluate_runs(
        [hopper_run],
        "mass",
        levels=levels,
        episodes=3,
        seed=4,
        out=tmp_path / "e.csv",
        progress=False,
    )
    for level in levels:
        mine = df[df["level"] == level]
        row = ev[np.isclose(ev["level"], level)].iloc[0]
        assert mine["return"].mean() == pytest.approx(row["ret_mean"], rel=1e-12)
        assert mine["length"].mean() == pytest.approx(row["len_mean"], rel=1e-12)
    # A heavier body changes the episodes (the level reaches the simulator).
    assert not np.allclose(df[df.level == 1.0]["return"], df[df.level == 2.5]["return"])


@pytest.mark.skipif(not _renders(), reason="no off-screen OpenGL (MUJOCO_GL=egl) here")
def test_play_video_has_one_panel_per_level_and_real_time_frames(hopper_run, tmp_path):
    gif = tmp_path / "v.gif"
    df = play(hopper_run, disturbance="mass", levels=[1.0, 3.0], episodes=1, video=gif, size=48)
    im = Image.open(gif)
    assert im.size == (2 * 48, 48)
    # Hopper runs at 125 frames per simulated second: every 5th is kept, 40 ms each.
    longest = int(df["length"].max())
    assert im.n_frames <= longest // 5 + 1
    assert im.info["duration"] == 1000 // VIDEO_FPS
    frames = []
    for i in range(min(im.n_frames, 4)):
        im.seek(i)
        frames.append(np.asarray(im.convert("RGB"), dtype=np.int16))
    # The body moves: frames differ, and the two panels differ from each other.
    assert np.abs(frames[-1] - frames[0]).mean() > 0.5
    left, right = frames[-1][:, :48], frames[-1][:, 48:]
    assert np.abs(left - right).mean() > 0.5
    cut = tmp_path / "cut.gif"
    play(hopper_run, episodes=1, video=cut, size=32, video_seconds=0.08)
    assert Image.open(cut).n_frames <= 2  # 0.08 s of 0.04 s frames


def test_tile_panels_holds_and_darkens_the_shorter_episode():
    bright = [np.full((8, 8, 3), 200, np.uint8) for _ in range(3)]
    short = [np.full((8, 8, 3), 100, np.uint8)]
    tiled = tile_panels([bright, short], ["", ""])
    assert len(tiled) == 3 and tiled[0].shape == (8, 16, 3)
    assert tiled[0][4, 12, 0] == 100  # its own frame while it runs
    assert tiled[2][4, 12, 0] == 55  # held, darkened, after it ended
    with pytest.raises(ValueError, match="at least one frame"):
        tile_panels([bright, []], ["", ""])


def test_write_video_keeps_real_time(tmp_path):
    frames = [np.full((8, 8, 3), 10 * i, np.uint8) for i in range(20)]
    write_video(tmp_path / "a.gif", frames, sim_fps=100)  # every 4th frame, 40 ms
    im = Image.open(tmp_path / "a.gif")
    assert im.n_frames == 5 and im.info["duration"] == 40


def test_play_refuses_bad_input(hopper_run, tmp_path):
    with pytest.raises(ValueError, match=r"must end in \.gif or \.mp4"):
        play(hopper_run, video=tmp_path / "v.avi")
    with pytest.raises(ValueError, match="needs --levels"):
        play(hopper_run, disturbance="mass")
    with pytest.raises(ValueError, match="mass scale k must be > 0"):
        play(hopper_run, disturbance="mass", levels=[0.0])
    with pytest.raises(ValueError, match=r"size must be .* \[16, 1024\]"):
        play(hopper_run, video=tmp_path / "v.gif", size=4)
    with pytest.raises(ValueError, match="video_seconds must be a positive number"):
        play(hopper_run, video=tmp_path / "v.gif", video_seconds=0)
    with pytest.raises(ValueError, match="unknown disturbance"):
        play(hopper_run, disturbance="wind", levels=[1.0])
    assert not list(tmp_path.iterdir())  # nothing written


def test_play_cli_prints_the_returns(hopper_run, capsys):
    assert cli_main(["play", hopper_run, "--episodes", "2", "--seed", "1"]) == 0
    out = capsys.readouterr().out
    df = play(hopper_run, episodes=2, seed=1)
    assert f"mean {df['return'].mean():.1f}" in out
