"""Training throughput, side by side in one invocation (``paper-repro bench``).

Measures, for each env named (default Hopper-v5), each in a fresh subprocess so peak memory is
its own:

* the limit: physics-only stepping (``mj_step`` x frame_skip, random actions) on 1 core and on
  all cores (one process per core), and Gymnasium's own single-env step rate;
* this project's training steps/s (environment steps per wall second, updates included) for PPO
  and CPPO at the paper's hyperparameters, on 1 core (Gymnasium backend, no pipelining,
  1 physics thread) and on all cores (threaded backend, pipelined critic fit);
* seed groups (``--group K``): K seeds of one algorithm in one process
  (:func:`paper_repro.train.train_seeds`), with the exact and the batched critic fit, against
  today's best way to use the machine, two single-seed jobs in parallel;
* Stable-Baselines3 PPO at its defaults and at SpinningUp-like settings, when it is installed;
* peak resident memory of each.

Ratios are computed between numbers measured in the same run; absolute rates drift on a shared
machine.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import resource
import time
from pathlib import Path
from typing import Any

import numpy as np


def _peak_rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


# -- the limit ------------------------------------------------------------------------------
def physics_only(env_id: str, steps: int, seed: int = 0, barrier=None) -> float:
    """Env steps/s of raw mj_step x frame_skip with random controls (resets when unhealthy-ish)."""
    import gymnasium as gym
    import mujoco

    env = gym.make(env_id).unwrapped
    m, d = env.model, mujoco.MjData(env.model)
    rng = np.random.default_rng(seed)
    ctrl = rng.uniform(-1, 1, (1000, m.nu))
    fs = env.frame_skip
    mujoco.mj_resetData(m, d)
    if barrier is not None:
        barrier.wait()  # all cores start stepping together, after their imports
    t = time.perf_counter()
    for i in range(steps):
        d.ctrl[:] = ctrl[i % 1000]
        mujoco.mj_step(m, d, fs)
        if i % 1000 == 999:
            mujoco.mj_resetData(m, d)
    return steps / (time.perf_counter() - t)


def _physics_worker(env_id: str, steps: int, seed: int, barrier, queue) -> None:
    queue.put(physics_only(env_id, steps, seed, barrier))


def _one_per_core(target, *args) -> list:
    """Run ``target(*args, seed, barrier, queue)`` in one spawned process per core, started
    together at a barrier; each puts one result on the queue."""
    n = os.cpu_count() or 1
    ctx = mp.get_context("spawn")
    barrier, queue = ctx.Barrier(n), ctx.Queue()
    procs = [ctx.Process(target=target, args=(*args, s, barrier, queue)) for s in range(n)]
    for p in procs:
        p.start()
    out = [queue.get() for _ in procs]
    for p in procs:
        p.join()
    return out


def physics_all_cores(env_id: str, steps: int) -> float:
    """Sum of the per-process rates of one raw-physics process per core, started together."""
    return float(sum(_one_per_core(_physics_worker, env_id, steps)))


def gymnasium_single_env(env_id: str, steps: int) -> float:
    import gymnasium as gym

    env = gym.make(env_id)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    acts = rng.uniform(-1, 1, (1000, *env.action_space.shape)).astype(np.float32)
    t = time.perf_counter()
    for i in range(steps):
        _, _, te, tr, _ = env.step(acts[i % 1000])
        if te or tr:
            env.reset()
    return steps / (time.perf_counter() - t)


# -- this project ---------------------------------------------------------------------------
def project_training(env_id: str, algo: str, steps: int, all_cores: bool) -> float:
    import tempfile

    from paper_repro.runfolder import read_progress
    from paper_repro.train import train

    overrides = (
        {"env_backend": "auto", "physics_threads": os.cpu_count() or 1, "pipeline_value_fit": True}
        if all_cores
        else {"env_backend": "gymnasium", "physics_threads": 1, "pipeline_value_fit": False}
    )
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        train(
            algo,
            env_id=env_id,
            seed=0,
            total_steps=steps,
            out=tmp,
            overrides=overrides,
            progress_bar=False,
        )
        wall = time.perf_counter() - t
        rows = read_progress(Path(tmp) / "progress.csv")
    # Exclude the first epoch (env construction, first-call overheads) from the rate.
    if len(rows) > 2:
        return (rows[-1]["total_steps"] - rows[0]["total_steps"]) / (
            rows[-1]["time"] - rows[0]["time"]
        )
    return steps / wall


def _rate(rows: list[dict]) -> float:
    """Steps per second of a run from its progress rows, the first epoch left out."""
    if len(rows) < 3:
        raise ValueError(
            f"a rate needs at least 3 epochs of progress; got {len(rows)} (raise --steps)"
        )
    return (rows[-1]["total_steps"] - rows[0]["total_steps"]) / (rows[-1]["time"] - rows[0]["time"])


def seed_group(env_id: str, algo: str, steps: int, seeds: int, batched_critic: bool) -> float:
    """Environment steps per wall second of ``seeds`` seeds trained in one process (all of them
    counted), the first epoch left out."""
    import tempfile

    from paper_repro.runfolder import read_progress
    from paper_repro.train import train_seeds

    with tempfile.TemporaryDirectory() as tmp:
        outs = [Path(tmp) / f"seed{s}" for s in range(seeds)]
        train_seeds(
            algo,
            env_id,
            list(range(seeds)),
            total_steps=steps,
            outs=outs,
            overrides={"physics_threads": os.cpu_count() or 1},
            progress_bar=False,
            batched_critic=batched_critic,
        )
        # Every run of the group shares the same wall clock, so one run's rate times K.
        return seeds * _rate(read_progress(outs[0] / "progress.csv"))


def _single_job(env_id: str, algo: str, steps: int, seed: int, barrier, queue) -> None:
    import tempfile

    from paper_repro.runfolder import read_progress
    from paper_repro.train import train

    barrier.wait()
    with tempfile.TemporaryDirectory() as tmp:
        train(algo, env_id=env_id, seed=seed, total_steps=steps, out=tmp, progress_bar=False)
        queue.put((_rate(read_progress(Path(tmp) / "progress.csv")), _peak_rss_mib()))


def parallel_single_jobs(env_id: str, algo: str, steps: int) -> dict[str, float]:
    """Today's best use of the machine: one single-seed job per core, side by side (as
    ``paper-repro sweep --jobs <cores>`` runs them); their rates summed."""
    out = _one_per_core(_single_job, env_id, algo, steps)
    return {
        "steps_per_s": float(sum(r for r, _ in out)),
        "peak_rss_mib_per_job": max(m for _, m in out),
    }


def cpu_work_per_epoch(env_id: str, algo: str, epochs: int = 8) -> dict[str, Any]:
    """CPU seconds per epoch of each part of training, run one after another (not pipelined).

    ``time.process_time`` counts every thread of the process, so the physics threads are in.
    However well the parts overlap, ``cores`` cores cannot train faster than
    ``steps_per_epoch * cores / total`` steps/s: that bound is reported as ``steps_per_s``.
    """
    import torch

    from paper_repro.config import make_config
    from paper_repro.fastenv import make_env_batch
    from paper_repro.rollout import collect_rollout
    from paper_repro.train import build_algorithm

    torch.set_num_threads(1)
    cores = os.cpu_count() or 1
    cfg = make_config(algo, {"env_id": env_id, "seed": 0, "physics_threads": cores})
    envs = make_env_batch(
        cfg.env_id, cfg.num_envs, cfg.seed, cfg.max_ep_len, cfg.env_backend, cfg.physics_threads
    )
    algorithm = build_algorithm(cfg, envs.spec)
    gen = np.random.Generator(np.random.PCG64(0))
    parts = {"rollout": 0.0, "advantages": 0.0, "policy_update": 0.0, "critic_fit": 0.0}
    for epoch in range(epochs + 1):  # epoch 0 warms up and is not counted
        t0 = time.process_time()
        rollout = collect_rollout(algorithm.actor, envs, cfg.steps_per_env, gen)
        t1 = time.process_time()
        batch = algorithm.prepare(rollout)
        t2 = time.process_time()
        algorithm.update_policy(rollout, batch)
        t3 = time.process_time()
        algorithm.fit_value(batch)
        t4 = time.process_time()
        if epoch:
            for k, dt in zip(parts, (t1 - t0, t2 - t1, t3 - t2, t4 - t3), strict=True):
                parts[k] += dt / epochs
    envs.close()
    total = sum(parts.values())
    return {
        "steps_per_s": cfg.steps_per_epoch * cores / total,
        "cpu_s_per_epoch": {**parts, "total": total},
    }


# -- Stable-Baselines3 ----------------------------------------------------------------------
def sb3_ppo(env_id: str, steps: int, spinningup_like: bool) -> float:
    import gymnasium as gym
    import torch
    from stable_baselines3 import PPO

    torch.set_num_threads(1)
    env = gym.make(env_id)
    if spinningup_like:
        kwargs = dict(
            n_steps=4000,
            batch_size=4000,
            n_epochs=80,
            gamma=0.99,
            gae_lambda=0.97,
            learning_rate=3e-4,
            clip_range=0.2,
            target_kl=0.01,
            ent_coef=0.0,
            policy_kwargs=dict(
                net_arch=dict(pi=[64, 32], vf=[64, 32]),
                activation_fn=torch.nn.Tanh,
                log_std_init=-0.5,
            ),
        )
    else:
        kwargs = {}
    model = PPO("MlpPolicy", env, seed=0, device="cpu", verbose=0, **kwargs)
    t = time.perf_counter()
    model.learn(total_timesteps=steps)
    return model.num_timesteps / (time.perf_counter() - t)


def _measure(job: tuple[str, dict]) -> dict[str, Any]:
    name, kw = job
    fn = {
        "physics_1core": physics_only,
        "physics_all_cores": physics_all_cores,
        "gymnasium_1env": gymnasium_single_env,
        "project": project_training,
        "sb3_ppo": sb3_ppo,
        "cpu_work": cpu_work_per_epoch,
        "seed_group": seed_group,
        "parallel_jobs": parallel_single_jobs,
    }[name]
    t = time.perf_counter()
    out = fn(**kw)
    extra = out if isinstance(out, dict) else {"steps_per_s": out}
    return {**extra, "peak_rss_mib": _peak_rss_mib(), "wall_s": time.perf_counter() - t}


def _child(job: tuple[str, dict], queue) -> None:
    try:
        queue.put(_measure(job))
    except BaseException as err:  # report, do not hang the parent
        queue.put({"error": f"{type(err).__name__}: {err}"})


def _run_isolated(job: tuple[str, dict]) -> dict[str, Any]:
    """One measurement in a fresh (non-daemonic: it may start its own workers) process."""
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    proc = ctx.Process(target=_child, args=(job, queue))
    proc.start()
    result = queue.get()
    proc.join()
    if "error" in result:
        raise RuntimeError(f"benchmark {job[0]} failed: {result['error']}")
    return result


def sb3_available() -> bool:
    try:
        import stable_baselines3  # noqa: F401
    except ImportError:
        return False
    return True


def run(
    envs: list[str],
    steps: int = 40_000,
    physics_steps: int = 20_000,
    out: str | None = None,
    include_sb3: bool = True,
    group: int = 0,
    group_algos: tuple[str, ...] = ("cppo", "ppo", "trpo", "vpg"),
) -> dict[str, Any]:
    """Run every measurement for every env, print a table and write JSON; returns the results."""
    import platform

    from paper_repro.runfolder import git_commit, package_versions

    results: dict[str, Any] = {
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform()},
        "versions": package_versions(),
        "git": git_commit(),
        "steps": steps,
        "envs": {},
    }
    for env_id in envs:
        jobs: list[tuple[str, str, dict]] = [
            ("physics, 1 core", "physics_1core", {"env_id": env_id, "steps": physics_steps}),
            ("physics, all cores", "physics_all_cores", {"env_id": env_id, "steps": physics_steps}),
            ("gymnasium, 1 env", "gymnasium_1env", {"env_id": env_id, "steps": physics_steps}),
        ]
        for algo in ("ppo", "cppo"):
            for all_cores in (False, True):
                label = f"project {algo}, {'all cores' if all_cores else '1 core'}"
                jobs.append(
                    (
                        label,
                        "project",
                        {"env_id": env_id, "algo": algo, "steps": steps, "all_cores": all_cores},
                    )
                )
            jobs.append(
                (
                    f"bound from {algo}'s CPU work, all cores",
                    "cpu_work",
                    {"env_id": env_id, "algo": algo},
                )
            )
        for algo in group_algos if group else ():
            jobs.append(
                (
                    f"{algo}, 2 single-seed jobs in parallel",
                    "parallel_jobs",
                    {"env_id": env_id, "algo": algo, "steps": steps},
                )
            )
            for batched in (False, True):
                jobs.append(
                    (
                        f"{algo}, {group} seeds in 1 process{', batched critic' if batched else ''}",
                        "seed_group",
                        {
                            "env_id": env_id,
                            "algo": algo,
                            "steps": steps,
                            "seeds": group,
                            "batched_critic": batched,
                        },
                    )
                )
        if include_sb3 and sb3_available():
            jobs.append(
                (
                    "SB3 PPO, defaults",
                    "sb3_ppo",
                    {"env_id": env_id, "steps": steps, "spinningup_like": False},
                )
            )
            jobs.append(
                (
                    "SB3 PPO, SpinningUp-like",
                    "sb3_ppo",
                    {"env_id": env_id, "steps": steps, "spinningup_like": True},
                )
            )
        rows = {}
        for label, name, kw in jobs:
            print(f"  {env_id}: {label} ...", flush=True)
            rows[label] = _run_isolated((name, kw))
        ratios = {}
        limit = rows["physics, all cores"]["steps_per_s"]
        for algo in ("ppo", "cppo"):
            mine = rows[f"project {algo}, all cores"]["steps_per_s"]
            ratios[f"{algo} all cores / physics all cores"] = mine / limit
            if "SB3 PPO, SpinningUp-like" in rows:
                ratios[f"{algo} all cores / SB3 SpinningUp-like"] = (
                    mine / rows["SB3 PPO, SpinningUp-like"]["steps_per_s"]
                )
                ratios[f"{algo} all cores / SB3 defaults"] = (
                    mine / rows["SB3 PPO, defaults"]["steps_per_s"]
                )
            ratios[f"{algo} all cores / {algo} 1 core"] = (
                mine / rows[f"project {algo}, 1 core"]["steps_per_s"]
            )
            bound = rows[f"bound from {algo}'s CPU work, all cores"]["steps_per_s"]
            ratios[f"{algo} CPU-work bound / physics all cores"] = bound / limit
            ratios[f"{algo} all cores / its CPU-work bound"] = mine / bound
        for algo in group_algos if group else ():
            pair = rows[f"{algo}, 2 single-seed jobs in parallel"]["steps_per_s"]
            for batched in (False, True):
                g = rows[
                    f"{algo}, {group} seeds in 1 process{', batched critic' if batched else ''}"
                ]
                tag = f"{algo} {group} seeds{' batched' if batched else ''}"
                ratios[f"{tag} / physics all cores"] = g["steps_per_s"] / limit
                ratios[f"{tag} / 2 single-seed jobs"] = g["steps_per_s"] / pair
        results["envs"][env_id] = {"rows": rows, "ratios": ratios}
        print_table(env_id, rows, ratios)
    if out:
        from paper_repro.io import write_json_atomic

        write_json_atomic(out, results)
        print(f"wrote {out}")
    return results


def print_table(env_id: str, rows: dict[str, dict], ratios: dict[str, float]) -> None:
    print(f"\n{env_id}")
    print(f"  {'measurement':34s} {'steps/s':>10s} {'peak MiB':>9s}")
    for label, r in rows.items():
        print(f"  {label:34s} {r['steps_per_s']:10.0f} {r['peak_rss_mib']:9.0f}")
    for label, r in rows.items():
        if "cpu_s_per_epoch" in r:
            parts = ", ".join(f"{k} {v:.3f}" for k, v in r["cpu_s_per_epoch"].items())
            print(f"  CPU s/epoch behind '{label}': {parts}")
    for k, v in ratios.items():
        print(f"  ratio {k:44s} {v:6.2f}")
