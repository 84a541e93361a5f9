"""Watch a trained policy: a few episodes, their returns, and optionally a video.

``paper-repro play RUN_DIR`` is the package's `enjoy` (rl-baselines3-zoo's name). It plays the
episodes of the evaluation protocol (:func:`paper_repro.evaluate.run_episodes`, the same seeds,
so the returns equal an evaluation row's), one batch per disturbance level, and with
``video=`` renders the first episode of each level off-screen, side by side in one file.

Off-screen rendering needs an OpenGL that works without a display: MuJoCo's ``MUJOCO_GL=egl``
(Debian: ``libegl1`` and ``libgl1-mesa-dri``) or ``MUJOCO_GL=osmesa`` (``libosmesa6``). The
default here is ``egl``; a failed first frame raises an error that names both.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from paper_repro.disturbances import UNDISTURBED, get, is_mass, undisturbed_level

VIDEO_SUFFIXES = (".gif", ".mp4")
#: Frames per second of a video; a GIF frame shorter than 20 ms plays at 100 ms in browsers.
VIDEO_FPS = 25


def _render_env(env_id: str, max_ep_len: int, size: int) -> Any:
    """An env copy that renders RGB frames, through the model's ``track`` camera if it has
    one (every MuJoCo locomotion task does: the default free camera loses the body)."""
    from paper_repro.envs import make_env

    try:
        env = make_env(
            env_id, max_episode_steps=max_ep_len, render_mode="rgb_array", width=size, height=size
        )
    except TypeError:  # an own env without width/height arguments
        env = make_env(env_id, max_episode_steps=max_ep_len, render_mode="rgb_array")
    renderer = getattr(env.unwrapped, "mujoco_renderer", None)
    model = getattr(env.unwrapped, "model", None)
    if renderer is not None and model is not None:
        import mujoco

        cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "track")
        if cam >= 0:
            renderer.camera_id = cam
    return env


def _first_frame(env: Any) -> np.ndarray:
    try:
        frame = env.render()
    except Exception as err:  # noqa: BLE001 - every backend fails differently
        backend = os.environ.get("MUJOCO_GL", "(unset)")
        raise RuntimeError(
            f"off-screen rendering failed with MUJOCO_GL={backend} ({type(err).__name__}: {err}). "
            "It needs MUJOCO_GL=egl with libEGL and Mesa's drivers (Debian: libegl1 "
            "libgl1-mesa-dri) or MUJOCO_GL=osmesa with libosmesa6; set MUJOCO_GL to the one "
            "this machine has"
        ) from err
    if frame is None or np.asarray(frame).ndim != 3:
        raise RuntimeError("the environment rendered no RGB frame (render_mode='rgb_array')")
    return np.asarray(frame, dtype=np.uint8)


def _check_video(video: str | Path | None) -> Path | None:
    if video is None:
        return None
    path = Path(video)
    if path.suffix.lower() not in VIDEO_SUFFIXES:
        raise ValueError(
            f"video {str(video)!r}: the file must end in {' or '.join(VIDEO_SUFFIXES)}"
        )
    if path.suffix.lower() == ".mp4":
        try:
            import imageio_ffmpeg  # noqa: F401
        except ImportError as err:
            raise ValueError(
                "an MP4 needs ffmpeg through imageio-ffmpeg (pip install imageio-ffmpeg); "
                "a .gif needs nothing more"
            ) from err
    return path


def play(
    run_dir: str | Path,
    policy: str = "final",
    disturbance: str = "none",
    levels: Sequence[float] | None = None,
    episodes: int = 3,
    seed: int = 0,
    deterministic: bool = False,
    video: str | Path | None = None,
    size: int = 240,
    video_seconds: float | None = None,
) -> pd.DataFrame:
    """Play ``episodes`` episodes of a run's policy at each level; write ``video`` if given.

    Returns one row per (level, episode): ``level``, ``episode``, ``return`` (undiscounted),
    ``length`` (steps) and ``terminated``. ``levels`` are mass scales k or observation budgets
    eps, as in ``paper-repro evaluate`` (default: the undisturbed level). The video (GIF, or MP4
    with imageio-ffmpeg) shows episode 0 of every level, side by side, ``size`` pixels square
    each, in real time at about :data:`VIDEO_FPS` frames per second, cut after
    ``video_seconds`` of simulated time if given (the returns are of whole episodes).
    """
    from paper_repro.disturbances import check_levels
    from paper_repro.evaluate import check_evaluation_settings, load_agent

    check_evaluation_settings(disturbance, episodes, policy, 0.9, seed)
    if levels is None:
        if disturbance != UNDISTURBED:
            raise ValueError(f"--disturbance {disturbance} needs --levels")
        levels = [undisturbed_level(disturbance)]
    levels = check_levels(disturbance, levels)
    if int(size) != size or not 16 <= size <= 1024:
        raise ValueError(f"size must be an integer number of pixels in [16, 1024]; got {size!r}")
    out = _check_video(video)
    if video_seconds is not None and not (math.isfinite(video_seconds) and video_seconds > 0):
        raise ValueError(f"video_seconds must be a positive number; got {video_seconds!r}")
    actor, critic, cfg = load_agent(run_dir, policy)
    if out is not None:
        os.environ.setdefault("MUJOCO_GL", "egl")
    # Render only the frames the video keeps (software rendering is the slow part).
    sim_fps = _render_fps(cfg.env_id) if out is not None else float(VIDEO_FPS)  # video only
    every = max(1, math.ceil(sim_fps / VIDEO_FPS))
    rows: list[dict[str, Any]] = []
    panels: list[list[np.ndarray]] = []
    for level in levels:
        batch, frames = _play_level(
            (actor, critic, cfg), disturbance, level, episodes, seed, deterministic,
            size if out is not None else None, every,
        )  # fmt: skip
        rows += [
            {
                "level": level,
                "episode": j,
                "return": float(batch.returns[j]),
                "length": int(batch.lengths[j]),
                "terminated": bool(batch.terminated[j]),
            }
            for j in range(episodes)
        ]
        panels.append(frames)
    if out is not None:
        if video_seconds is not None:
            keep = max(1, round(video_seconds * sim_fps / every))
            panels = [p[:keep] for p in panels]
        labels = [_panel_label(disturbance, level) for level in levels]
        write_video(out, tile_panels(panels, labels), sim_fps / every, every=1)
    return pd.DataFrame(rows)


def _play_level(
    agent: tuple[Any, Any, Any],
    disturbance: str,
    level: float,
    episodes: int,
    seed: int,
    deterministic: bool,
    size: int | None,
    every: int,
) -> tuple[Any, list[np.ndarray]]:
    """One level's batch of episodes; with ``size``, every ``every``-th frame of episode 0."""
    from paper_repro.evaluate import make_eval_envs, run_episodes

    actor, critic, cfg = agent
    envs = make_eval_envs(cfg, episodes)
    frames: list[np.ndarray] = []
    seen = [0]

    def grab(i: int, env: Any) -> None:
        if i == 0:
            if seen[0] % every == 0:
                frames.append(_first_frame(env))
            seen[0] += 1

    if size is not None:
        envs[0].close()
        envs[0] = _render_env(cfg.env_id, cfg.max_ep_len, size)
    try:
        batch = run_episodes(
            actor, critic, envs, disturbance, level, eval_seed=seed,
            deterministic=deterministic, on_step=grab if size is not None else None,
        )  # fmt: skip
    finally:
        for env in envs:
            env.close()
    return batch, frames


def _render_fps(env_id: str) -> float:
    from paper_repro.envs import registered_spec

    try:
        import gymnasium as gym

        env = gym.make(registered_spec(env_id).id)
        fps = env.metadata.get("render_fps")
        env.close()
    except Exception:  # noqa: BLE001 - a missing rate falls back to the video rate
        fps = None
    return float(fps) if fps else float(VIDEO_FPS)


def _panel_label(disturbance: str, level: float) -> str:
    from paper_repro.perturb import format_level

    if disturbance == UNDISTURBED:
        return "undisturbed"
    if is_mass(disturbance):
        return f"mass x {format_level(level)}"
    return f"{get(disturbance).label} eps {format_level(level)}"


def tile_panels(panels: list[list[np.ndarray]], labels: Sequence[str]) -> list[np.ndarray]:
    """Frames of several episodes side by side: frame t of panel p in column p.

    ``panels[p]`` is a list of (H, W, 3) uint8 frames; a panel whose episode ended first holds
    its last frame (darkened, so a fall reads as the end). Each panel carries its label.
    """
    from PIL import Image, ImageDraw

    if not panels or any(len(p) == 0 for p in panels):
        raise ValueError("every panel needs at least one frame")
    n = max(len(p) for p in panels)
    out = []
    for t in range(n):
        row = []
        for p, label in zip(panels, labels, strict=True):
            frame = p[min(t, len(p) - 1)]
            if t >= len(p):
                frame = (frame * 0.55).astype(np.uint8)
            img = Image.fromarray(frame)
            ImageDraw.Draw(img).text((6, 4), label, fill=(255, 255, 255))
            row.append(np.asarray(img))
        out.append(np.concatenate(row, axis=1))
    return out


def write_video(
    path: str | Path, frames: list[np.ndarray], sim_fps: float, every: int | None = None
) -> Path:
    """Write ``frames`` (rendered at ``sim_fps`` per simulated second) in real time at about
    :data:`VIDEO_FPS`: every k-th frame kept, k = ``every`` or ceil(sim_fps / VIDEO_FPS)."""
    from PIL import Image

    from paper_repro.io import atomic_write

    path = Path(path)
    every = max(1, math.ceil(sim_fps / VIDEO_FPS)) if every is None else int(every)
    kept = frames[::every]
    duration_ms = round(1000 * every / sim_fps)
    if path.suffix.lower() == ".gif":
        images = [Image.fromarray(f) for f in kept]
        return atomic_write(
            path,
            lambda tmp: images[0].save(
                tmp,
                format="GIF",
                save_all=True,
                append_images=images[1:],
                duration=duration_ms,
                loop=0,
            ),
        )
    import imageio.v2 as imageio

    return atomic_write(
        path, lambda tmp: imageio.mimwrite(tmp, kept, format="FFMPEG", fps=1000 / duration_ms)
    )
