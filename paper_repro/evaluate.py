"""Robustness evaluation of trained policies (paper, Sec. 5.3, 5.4 and Appendix C).

:func:`evaluate_runs` plays E episodes per (run, disturbance, level) and writes one tidy CSV row
per combination (:data:`COLUMNS`); :func:`policy_risk_stats` measures the return, its CVaR and the
value function range (VFR, paper Definition 1) of each run's policy.

Disturbances (``level`` is k for ``mass``, eps otherwise):

=========  ====================================================================================
none       the undisturbed task (single level 0)
mass       every body mass and inertia times k, constants recomputed (``mass_mode="uniform"``,
           :func:`paper_repro.perturb.scale_body_mass`)
mass-authors  every body mass times k, nothing else (``mass_mode="authors"``: the authors'
           ``test_mass.py``)
noise      ``o + eps * N(0, I)`` (the paper's Fig. 3)
fgsm       ``o - eps * g / ||g||_2``, ``g = grad_o ||mu(o)||`` (the paper's Appendix C)
critic     L-inf PGD minimising the critic's V(o'), 10 steps of eps/10 (SA-PPO)
mad        L-inf PGD maximising KL(pi(.|o) || pi(.|o')), random start, 10 steps (SA-PPO)
uniform    a uniform point of the L-inf eps ball (SA-PPO's "random" baseline; not in the paper)
=========  ====================================================================================

Observation disturbances change only what the policy sees; the simulator keeps the true state.
All eps are in raw observation units (see :mod:`paper_repro.attacks`).

Batching and seeds. The E episodes of a row run in E env copies stepped together, with one
batched actor forward (and one batched attack) per step over all E copies (finished copies are
carried along, so every forward has the same shape and the float arithmetic does not depend on
when other episodes end). Episode j uses three independent random streams spawned from
``SeedSequence([eval_seed, j])``: the env's reset seed, the action noise and the observation
noise / attack starts. They do **not** depend on the level or its index (common random numbers):
every level of a sweep starts from the same initial states and draws the same noise, so
differences between levels are not confounded with different draws, a row's result does not
depend on which other levels were requested (safe to resume with a different grid), and k = 1 or
eps = 0 reproduce the ``none`` returns bit for bit. Policies act stochastically (as the authors'
scripts) unless ``deterministic=True`` (the mean action).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pandas as pd
import torch

from paper_repro import runfolder
from paper_repro.algos import PENALTY_ALGOS
from paper_repro.algos.configs import BaseConfig
from paper_repro.disturbances import check_levels, default_levels, levels_text
from paper_repro.disturbances import get as get_disturbance
from paper_repro.envs import make_env
from paper_repro.io import (
    CorruptFile,
    exclusive_lock,
    portable_path,
    read_table,
    remove_stale_tmp,
    write_table_atomic,
)
from paper_repro.nets import Critic, GaussianActor
from paper_repro.perturb import (
    mujoco_parts,
    original_torso_mass,
    scale_body_mass,
)
from paper_repro.risk import check_alpha, lower_tail_mean, return_summary

POLICIES = runfolder.POLICIES
COLUMNS = [
    "run_dir",
    "algo",
    "env_id",
    "seed",
    "policy",
    "disturbance",
    "level",
    "torso_mass",
    "episodes",
    "deterministic",
    "eval_seed",
    "alpha",
    "ret_mean",
    "ret_std",
    "ret_min",
    "ret_max",
    "ret_cvar",
    "len_mean",
    "config_sha256",
    "policy_sha256",
    "policy_steps",
]
RISK_COLUMNS = [
    "run_dir",
    "algo",
    "env_id",
    "seed",
    "policy",
    "episodes",
    "ret_mean",
    "ret_cvar",
    "vfr_critic",
    "vfr_mc",
    "vfr_mc_099",
    "config_sha256",
    "policy_sha256",
    "policy_steps",
]
# What a row was computed from (:func:`run_identity`): a row whose run folder no longer holds
# that config and that policy file (retrained, trained on, or another algorithm) is recomputed,
# never kept.
IDENTITY_COLUMNS = ("config_sha256", "policy_sha256", "policy_steps")
# The discount of the vfr_mc_099 column, the same for every run whatever gamma it trained with:
# returns-to-go are a property of the episodes, so VFRs of runs trained at different discounts
# are only comparable at one gamma (vfr_mc uses each run's own).
COMMON_GAMMA = 0.99
# Columns identifying a row for resume (a finished row with the same values is not redone).
# alpha is part of the key because ret_cvar depends on it (another alpha is another row).
KEY_COLUMNS = (
    "run_dir",
    "policy",
    "disturbance",
    "level",
    "episodes",
    "deterministic",
    "eval_seed",
    "alpha",
)


# -- loading ----------------------------------------------------------------------------------
def run_identity(run_dir: str | Path, policy: str = "final") -> dict[str, Any]:
    """What an evaluation of ``run_dir``'s ``policy`` is computed from (:data:`IDENTITY_COLUMNS`):
    the first 16 hex digits of the sha256 of its ``config.json`` and of its policy file, and the
    environment steps the policy had trained for (from the policy file's epoch)."""
    run = Path(run_dir)
    path = run / runfolder.POLICY_FILES[policy]
    _, cfg, info = runfolder.load_policy(path)
    # The policy that collected epoch e has been updated e times (the final one: every epoch).
    steps = int(info.get("epoch", cfg.epochs)) * cfg.steps_per_epoch
    return {
        "config_sha256": hashlib.sha256((run / runfolder.CONFIG).read_bytes()).hexdigest()[:16],
        "policy_sha256": hashlib.sha256(path.read_bytes()).hexdigest()[:16],
        "policy_steps": int(steps),
    }


def _same_identity(row: dict, ident: dict[str, Any]) -> bool:
    return all(str(row.get(k)) == str(v) for k, v in ident.items())


def load_agent(
    run_dir: str | Path, policy: str = "final"
) -> tuple[GaussianActor, Critic, BaseConfig]:
    """Actor, critic and config of a run folder's ``policy_{final,best}.safetensors``.

    The networks are in eval mode with parameters frozen (attacks differentiate w.r.t. inputs
    only). Raises ValueError if ``run_dir`` is not a run folder or lacks that policy file.
    """
    algo, cfg = _load_algorithm(run_dir, policy)
    actor, critic = algo.actor, algo.critic
    for net in (actor, critic):
        net.eval()
        net.requires_grad_(False)
    return actor, critic, cfg


def _load_algorithm(run_dir: str | Path, policy: str) -> tuple[Any, BaseConfig]:
    """The run's algorithm object (its config's) with that policy file's actor and critic."""
    from paper_repro.train import build_algorithm

    if policy not in POLICIES:
        raise ValueError(f"policy must be one of {', '.join(POLICIES)}; got {policy!r}")
    run = Path(run_dir)
    if not run.is_dir():
        raise ValueError(f"{run_dir}: not a run folder (no such directory)")
    if not (run / runfolder.CONFIG).is_file():
        if (run / runfolder.MANIFEST).is_file() and (run / runfolder.RUNS).is_dir():
            example = next(iter(sorted(run.glob("runs/*/*/seed*"))), None)
            raise ValueError(
                f"{run_dir} is a results folder (made by `paper-repro sweep`), not a run folder: "
                "pass runs/<algo>/<env>/seed<k> inside it"
                + (f", for example {example}" if example is not None else "")
            )
        raise ValueError(
            f"{run_dir}: not a run folder (no config.json; make one with `paper-repro train`)"
        )
    path = run / runfolder.POLICY_FILES[policy]
    if not path.is_file():
        hint = " (the run is unfinished: no done.json)" if not runfolder.is_finished(run) else ""
        raise ValueError(f"{run_dir}: no {path.name}{hint}")
    tensors, cfg, _ = runfolder.load_policy(path)
    env = make_env(cfg.env_id, max_episode_steps=cfg.max_ep_len)
    try:
        from paper_repro.envs import env_spec

        spec = env_spec(env)
    finally:
        env.close()
    with torch.random.fork_rng(devices=[]):  # build_algorithm seeds torch's global generator
        algo = build_algorithm(cfg, spec)
    runfolder.load_actor_critic(tensors, algo)
    return algo, cfg


# -- episodes ---------------------------------------------------------------------------------
@dataclass
class EpisodeBatch:
    """Results of E episodes. ``obs[j]`` (T_j, obs_dim) true states s_0..s_{T_j-1}; ``rew[j]`` (T_j,)."""

    returns: np.ndarray  # (E,) undiscounted
    lengths: np.ndarray  # (E,)
    terminated: np.ndarray  # (E,) bool: ended in a terminal state (not by the time limit)
    obs: list[np.ndarray] = field(default_factory=list)
    rew: list[np.ndarray] = field(default_factory=list)


def episode_streams(
    eval_seed: int, episode: int
) -> tuple[int, np.random.Generator, np.random.Generator]:
    """(env reset seed, action-noise generator, observation-noise generator) of one episode."""
    env_ss, act_ss, obs_ss = np.random.SeedSequence([int(eval_seed), int(episode)]).spawn(3)
    return (
        int(env_ss.generate_state(1)[0]),
        np.random.default_rng(act_ss),
        np.random.default_rng(obs_ss),
    )


def observation_perturbation(
    disturbance: str,
    eps: float,
    actor: GaussianActor,
    critic: Critic,
) -> Callable[[np.ndarray, list[np.random.Generator]], np.ndarray]:
    """``f(obs (B, obs_dim) float64, per-row generators) -> perturbed obs`` for a disturbance
    (its registry entry's; the identity for one that does not act on observations)."""
    d = get_disturbance(disturbance)
    if d.observation is None:
        return lambda obs, rngs: obs
    return d.observation(eps, actor, critic)


def run_episodes(
    actor: GaussianActor,
    critic: Critic,
    envs: Sequence[gym.Env],
    disturbance: str = "none",
    level: float = 0.0,
    eval_seed: int = 0,
    deterministic: bool = False,
    record: bool = False,
    on_step: Callable[[int, gym.Env], None] | None = None,
) -> EpisodeBatch:
    """Play one episode in each of the E = len(envs) copies, batched (see the module notes).

    ``mass`` and ``mass-authors`` scale the copies' bodies to ``level`` first, in their mode
    (idempotent); every other disturbance leaves the masses as they are. ``record`` keeps the
    true states and rewards of every step. ``on_step(i, env)`` is called after copy i's reset
    and after each of its steps (``paper-repro play`` renders frames there); it must not touch
    the environment's state, so the returns equal those of an evaluation without it.
    """
    mass_mode = get_disturbance(disturbance).mass_mode
    if mass_mode is not None:
        for env in envs:
            scale_body_mass(env, level, mass_mode)
    E = len(envs)
    streams = [episode_streams(eval_seed, j) for j in range(E)]
    act_rngs = [s[1] for s in streams]
    obs_rngs = [s[2] for s in streams]
    perturb = observation_perturbation(disturbance, level, actor, critic)
    obs = np.stack(
        [
            np.asarray(env.reset(seed=s[0])[0], dtype=np.float64).reshape(-1)
            for env, s in zip(envs, streams, strict=True)
        ]
    )
    if on_step is not None:
        for i, env in enumerate(envs):
            on_step(i, env)
    std = torch.exp(actor.log_std).detach().numpy().astype(np.float64)
    space = envs[0].action_space
    low, high = np.asarray(space.low, np.float64), np.asarray(space.high, np.float64)
    active = np.ones(E, dtype=bool)
    returns, lengths = np.zeros(E), np.zeros(E, dtype=np.int64)
    terminated = np.zeros(E, dtype=bool)
    obs_log: list[list[np.ndarray]] = [[] for _ in range(E)]
    rew_log: list[list[float]] = [[] for _ in range(E)]
    while active.any():
        seen = perturb(obs, obs_rngs)
        with torch.no_grad():
            mu = actor.mu_net(torch.as_tensor(seen, dtype=torch.float32)).numpy().astype(np.float64)
        if deterministic:
            act = mu
        else:
            act = mu + std * np.stack([g.standard_normal(mu.shape[1]) for g in act_rngs])
        for i in np.flatnonzero(active):
            env = envs[i]
            a = np.clip(act[i], low, high).astype(env.action_space.dtype)
            o, r, te, tr, _ = env.step(a)
            if record:
                obs_log[i].append(obs[i].copy())
                rew_log[i].append(float(r))
            returns[i] += float(r)
            lengths[i] += 1
            obs[i] = np.asarray(o, dtype=np.float64).reshape(-1)
            if on_step is not None:
                on_step(i, env)
            if te or tr:
                active[i] = False
                terminated[i] = bool(te)
    batch = EpisodeBatch(returns, lengths, terminated)
    if record:
        batch.obs = [np.array(o).reshape(len(o), -1) for o in obs_log]
        batch.rew = [np.array(r) for r in rew_log]
    return batch


# -- validation -------------------------------------------------------------------------------
def check_evaluation_settings(
    disturbance: str, episodes: int, policy: str, alpha: float, seed: int
) -> None:
    """A ValueError naming the first setting of an evaluation that is not allowed, and what is."""
    get_disturbance(disturbance)  # ValueError naming the registered ones
    if int(episodes) != episodes or episodes < 1:
        raise ValueError(f"episodes must be a positive integer; got {episodes!r}")
    if policy not in POLICIES:
        raise ValueError(f"policy must be one of {', '.join(POLICIES)}; got {policy!r}")
    check_alpha(alpha)
    if int(seed) != seed or seed < 0:
        raise ValueError(f"seed must be a non-negative integer; got {seed!r}")


def make_eval_envs(cfg: BaseConfig, n: int) -> list[gym.Env]:
    """``n`` copies of the run's env, one per evaluation episode (each keeps its own stream)."""
    return [make_env(cfg.env_id, max_episode_steps=cfg.max_ep_len) for _ in range(n)]


def _level_key(x: float) -> float:
    return round(float(x), 12)


def _resolve_run(run_dir: str, root: Path) -> str:
    """A stored ``run_dir`` (relative to ``root``, or absolute in tables of older versions) as
    the folder it is: symbolic links resolved, so two paths to one run are one key."""
    return os.path.realpath(os.path.join(os.path.realpath(root), str(run_dir)))


def _row_key(row: dict, root: Path) -> tuple:
    return (
        _resolve_run(row["run_dir"], root),
        str(row["policy"]),
        str(row["disturbance"]),
        _level_key(row["level"]),
        int(row["episodes"]),
        str(row["deterministic"]).lower() in ("true", "1"),
        int(row["eval_seed"]),
        _level_key(row["alpha"]),
    )


# Columns a row may leave empty (NaN where they do not apply: torso_mass off the mass
# disturbances, the spread of a single episode, VFRs with no usable step); every other column
# of a table must be filled in every row.
_OPTIONAL = {"torso_mass", "ret_std", "ret_min", "ret_max", "ret_cvar", "vfr_critic", "vfr_mc",
             "vfr_mc_099"}  # fmt: skip
_REQUIRED = {
    kind: tuple(c for c in cols if c not in _OPTIONAL)
    for kind, cols in (("eval", COLUMNS), ("risk", RISK_COLUMNS))
}
_INTEGER = ("seed", "episodes", "eval_seed", "policy_steps")
_REDO = "delete it and run again (its rows are recomputed exactly)"


def read_eval_table(path: str | Path, kind: str = "eval") -> pd.DataFrame:
    """An evaluation (``kind="eval"``, :data:`COLUMNS`) or risk (``"risk"``,
    :data:`RISK_COLUMNS`) table, validated: the columns, every required field of every row, and
    the last line complete. Raises :class:`~paper_repro.io.CorruptFile` naming the file, so a
    cut or damaged table never enters a merged table as blank or float-cast rows."""
    path = Path(path)
    columns = COLUMNS if kind == "eval" else RISK_COLUMNS
    try:
        raw = path.read_bytes()
        df = read_table(path)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as err:
        raise CorruptFile(path, f"not a readable CSV ({type(err).__name__})", _REDO) from None
    if list(df.columns) != columns:
        if set(df.columns) < set(columns):  # an earlier version's table, before a new column
            lacking = ", ".join(c for c in columns if c not in df.columns)
            problem = f"written by an earlier version of this package (no {lacking} column)"
            raise CorruptFile(path, problem, _REDO)
        raise CorruptFile(
            path,
            f"other columns than a {kind} table's ({', '.join(map(str, df.columns))[:120]})",
            "it is not a table of this package: use another file",
        )
    if raw and not raw.endswith(b"\n"):
        raise CorruptFile(path, "its last line is cut off", _REDO)
    missing = df[list(_REQUIRED[kind])].isna().any(axis=1)
    if missing.any():
        row = int(np.flatnonzero(missing.to_numpy())[0]) + 1
        raise CorruptFile(path, f"row {row} lacks required fields", _REDO)
    for c in (x for x in _INTEGER if x in df.columns):
        if not pd.api.types.is_integer_dtype(df[c]):
            raise CorruptFile(path, f"column {c} holds non-integers", _REDO)
    return df


def _read_existing(out: Path) -> list[dict]:
    if not out.exists():
        return []
    return read_eval_table(out).to_dict("records")


def _write(out: Path, rows: list[dict], columns: list[str]) -> None:
    write_table_atomic(out, pd.DataFrame(rows, columns=columns))


# -- the sweep --------------------------------------------------------------------------------
def evaluate_runs(
    run_dirs: Sequence[str | Path],
    disturbance: str,
    levels: Sequence[float] | None = None,
    episodes: int = 10,
    deterministic: bool = False,
    policy: str = "final",
    alpha: float = 0.9,
    seed: int = 0,
    out: str | Path | None = None,
    progress: bool = True,
    root: str | Path | None = None,
) -> pd.DataFrame:
    """Evaluate each run's policy under ``disturbance`` at each level: one row per (run, level).

    Args:
        run_dirs: run folders made by ``paper-repro train``.
        disturbance: a name of :data:`paper_repro.disturbances.DISTURBANCES`.
        levels: mass scales k (``mass``, ``mass-authors``) or budgets eps (raw observation
            units); default :func:`paper_repro.disturbances.default_levels` for each run's env.
        episodes: episodes per row, played in parallel env copies.
        deterministic: act with the mean action instead of sampling (the authors sample).
        policy: ``final`` or ``best`` (``policy_best.safetensors``).
        alpha: CVaR level of ``ret_cvar`` (mean of the worst 1 - alpha of the returns).
        seed: evaluation seed (``eval_seed`` column); see the module notes.
        out: CSV path; if it exists, finished rows (same :data:`KEY_COLUMNS`) are kept byte for
            byte and not redone, and the file is rewritten atomically after every new row.
            One writer at a time: a second process writing the same ``out`` fails at once,
            saying so (its lock is ``.<name>.lock`` beside it). A malformed ``out`` raises
            :class:`~paper_repro.io.CorruptFile` naming it.
        progress: show a tqdm bar over rows.
        root: the folder the ``run_dir`` column is relative to (a sweep passes its results
            folder; default: the folder of ``out``, else the current directory). Tables hold no
            absolute paths, so a table and its runs can be moved together, and a re-run from
            any directory finds its finished rows.

    Returns:
        DataFrame with :data:`COLUMNS`, the requested rows in order (run, then level).
    """
    check_evaluation_settings(disturbance, episodes, policy, alpha, seed)
    episodes, seed = int(episodes), int(seed)
    if levels is not None:
        levels = check_levels(disturbance, levels)
    run_dirs = [str(r) for r in run_dirs]
    if not run_dirs:
        raise ValueError("no run folders given")
    agents, plans = _load_plans(run_dirs, disturbance, levels, policy)
    out_path = Path(out) if out is not None else None
    with _table_lock(out_path):
        return _evaluate_locked(
            plans,
            agents,
            disturbance,
            episodes,
            deterministic,
            policy,
            alpha,
            seed,
            out_path,
            progress,
            _default_root(root, out_path),
        )


def _load_plans(
    run_dirs: list[str], disturbance: str, levels: list[float] | None, policy: str
) -> tuple[dict, list[tuple[str, list[float]]]]:
    """Each run's agent and identity, and its levels (``levels``, or its env's default grid).
    Everything is validated before the first episode: a bad run folder should not surface
    hours in."""
    agents = {}
    plans: list[tuple[str, list[float]]] = []
    for r in run_dirs:
        actor, critic, cfg = load_agent(r, policy)
        agents[r] = (actor, critic, cfg, run_identity(r, policy))
        if get_disturbance(disturbance).is_mass:
            probe = make_env(cfg.env_id)
            try:
                mujoco_parts(probe)
            except ValueError as err:
                raise ValueError(f"{r}: cannot apply a mass disturbance: {err}") from err
            finally:
                probe.close()
        lv = (
            levels
            if levels is not None
            else [float(x) for x in default_levels(disturbance, cfg.env_id)]
        )
        plans.append((r, lv))
    return agents, plans


def _default_root(root: str | Path | None, out: Path | None) -> Path:
    if root is not None:
        return Path(root)
    return out.parent if out is not None else Path(".")


@contextlib.contextmanager
def _table_lock(out: Path | None) -> Iterator[None]:
    """Hold ``out``'s lock while its rows are read, computed and rewritten; clean up the
    temporary files of a killed earlier writer."""
    if out is None:
        yield
        return
    with exclusive_lock(out.parent / f".{out.name}.lock", "another evaluate or risk run", out):
        remove_stale_tmp(out.parent, target=out.name)
        yield


def _reusable_rows(
    out_path: Path | None,
    plans: list[tuple[str, list[float]]],
    agents: dict,
    policy: str,
    root: Path,
) -> tuple[list[dict], dict[tuple, dict]]:
    """The rows of ``out_path`` this call keeps (all of them, to be written back) and those it
    may reuse by row key. Rows of this call's runs computed from other files than the folders
    hold now are dropped; a row stored twice (by an older version) counts once."""
    all_rows = _read_existing(out_path) if out_path is not None else []
    current = {(_resolve_run(r, root), policy): agents[r][3] for r, _ in plans}
    all_rows = [
        row
        for row in all_rows
        if (ident := current.get((_resolve_run(row["run_dir"], root), str(row["policy"])))) is None
        or _same_identity(row, ident)
    ]
    done: dict[tuple, dict] = {}
    for row in all_rows:
        done.setdefault(_row_key(row, root), row)
    if len(done) < len(all_rows):
        all_rows = list(done.values())
    return all_rows, done


def _level_row(base: dict, ident: dict, batch: EpisodeBatch, env: gym.Env) -> dict:
    """One table row (:data:`COLUMNS`): what was asked (``base``), the torso mass of a mass
    level, the returns' summary and the run's identity."""
    row = dict(base)
    row["torso_mass"] = (
        float(base["level"]) * original_torso_mass(env)
        if get_disturbance(base["disturbance"]).is_mass
        else math.nan
    )
    row.update(return_summary(batch.returns, batch.lengths, base["alpha"]))
    row.update(ident)
    return {c: row.get(c) for c in COLUMNS}


def _evaluate_locked(
    plans: list[tuple[str, list[float]]],
    agents: dict,
    disturbance: str,
    episodes: int,
    deterministic: bool,
    policy: str,
    alpha: float,
    seed: int,
    out_path: Path | None,
    progress: bool,
    root: Path,
) -> pd.DataFrame:
    all_rows, done = _reusable_rows(out_path, plans, agents, policy, root)
    total = sum(len(lv) for _, lv in plans)
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=total, unit="row", desc=f"evaluate {disturbance}")
    result: list[dict] = []
    try:
        for r, lv in plans:
            actor, critic, cfg, ident = agents[r]
            envs: list[gym.Env] | None = None
            try:
                for level in lv:
                    base = {
                        "run_dir": portable_path(r, root),
                        "algo": cfg.algo,
                        "env_id": cfg.env_id,
                        "seed": cfg.seed,
                        "policy": policy,
                        "disturbance": disturbance,
                        "level": float(level),
                        "episodes": episodes,
                        "deterministic": bool(deterministic),
                        "eval_seed": seed,
                        "alpha": float(alpha),
                    }
                    key = _row_key(base, root)
                    if key in done:
                        # The finished row, naming the run and level as asked (a table made by
                        # an older version may hold an absolute path or a level 1 ulp off).
                        result.append({**done[key], "run_dir": base["run_dir"], "level": level})
                        if bar is not None:
                            bar.update(1)
                        continue
                    if envs is None:
                        envs = make_eval_envs(cfg, episodes)
                    torch.set_num_threads(1)
                    batch = run_episodes(
                        actor, critic, envs, disturbance, float(level), seed, deterministic
                    )
                    row = _level_row(base, ident, batch, envs[0])
                    result.append(row)
                    all_rows.append(row)
                    done[key] = row
                    if out_path is not None:
                        _write(out_path, all_rows, COLUMNS)
                    if bar is not None:
                        bar.update(1)
                        bar.set_postfix(
                            level=levels_text(disturbance, cfg.env_id, level),
                            ret=f"{row['ret_mean']:.1f}",
                        )
            finally:
                for env in envs or []:
                    env.close()
    finally:
        if bar is not None:
            bar.close()
    return pd.DataFrame(result, columns=COLUMNS)


# -- value function range ---------------------------------------------------------------------
def mc_horizon(gamma: float, max_ep_len: int) -> int:
    """Steps dropped at the end of a time-limit-truncated episode for the Monte Carlo VFR.

    ``G_t`` there misses ``gamma^(T - t)`` of the future; we keep only t <= T - 1 - H with
    ``H = min(ceil(1 / (1 - gamma)), max_ep_len // 2)``, the discount's effective horizon, capped
    so that half of every full-length episode still counts (gamma 0.999 would drop all 1000).
    ``1 / (1 - gamma)`` is shrunk by a relative 1e-9 before the ceiling, so that float error does
    not add a step where it is an integer in exact arithmetic (gamma 0.9: 10.000000000000002).
    """
    h = math.ceil((1.0 - 1e-9) / (1.0 - gamma)) if gamma < 1 else max_ep_len
    return int(min(h, max_ep_len // 2))


def returns_to_go(rew: np.ndarray, gamma: float) -> np.ndarray:
    """``G_t = sum_{k >= t} gamma^(k - t) r_k`` within the episode. (T,) -> (T,)."""
    g = np.zeros(len(rew))
    acc = 0.0
    for t in range(len(rew) - 1, -1, -1):
        acc = rew[t] + gamma * acc
        g[t] = acc
    return g


def value_function_ranges(
    batch: EpisodeBatch, critic: Critic, gamma: float, max_ep_len: int
) -> tuple[float, float]:
    """(VFR by the critic, VFR by Monte Carlo) over the states visited in ``batch`` (recorded).

    * critic: ``max V(s_t) - min V(s_t)`` over every visited s_t (terminal states excluded).
    * Monte Carlo: ``max G_t - min G_t`` over the visited s_t with a trustworthy G_t: every step of
      a terminated episode (G_t is exact), and steps t <= T - 1 - H of a time-limit-truncated one
      (:func:`mc_horizon`). NaN if no step qualifies. G_t is the return-to-go under the
      evaluation's stochastic draws, a one-sample estimate of V, so its range also reflects the
      return's randomness and is typically wider than the critic's.
    """
    states = np.concatenate(batch.obs)
    v = critic.values(states)
    vfr_critic = float(v.max() - v.min())
    return vfr_critic, monte_carlo_vfr(batch, gamma, max_ep_len)


def monte_carlo_vfr(batch: EpisodeBatch, gamma: float, max_ep_len: int) -> float:
    """The Monte Carlo VFR of :func:`value_function_ranges` at discount ``gamma``."""
    h = mc_horizon(gamma, max_ep_len)
    kept = []
    for rew, term in zip(batch.rew, batch.terminated, strict=True):
        g = returns_to_go(rew, gamma)
        kept.append(g if term else g[: max(len(g) - h, 0)])
    kept_all = np.concatenate(kept) if kept else np.array([])
    return float(kept_all.max() - kept_all.min()) if kept_all.size else float("nan")


def policy_risk_stats(
    run_dirs: Sequence[str | Path],
    episodes: int = 10,
    policy: str = "final",
    alpha: float = 0.9,
    seed: int = 0,
    out: str | Path | None = None,
    deterministic: bool = False,
    progress: bool = True,
    root: str | Path | None = None,
) -> pd.DataFrame:
    """Return mean, CVaR and VFR (two estimates) of each run's policy on the undisturbed task.

    One row per run with :data:`RISK_COLUMNS`. The episodes are those of ``evaluate_runs`` with
    disturbance ``none`` and the same seed (so ``ret_mean`` matches that row). VFR: see
    :func:`value_function_ranges`; the discount is the run's own ``gamma`` (``vfr_mc``), and
    :data:`COMMON_GAMMA` for every run (``vfr_mc_099``). ``run_dir`` is
    written relative to ``root`` (default: the folder of ``out``), as in :func:`evaluate_runs`.
    ``out`` is merged, as :func:`evaluate_runs` does: rows of other runs (or policies, or
    episode counts) already in it are kept, and this call's runs replace their own rows; one
    writer at a time.
    """
    check_evaluation_settings("none", episodes, policy, alpha, seed)
    run_dirs = [str(r) for r in run_dirs]
    if not run_dirs:
        raise ValueError("no run folders given")
    agents = {r: (*load_agent(r, policy), run_identity(r, policy)) for r in run_dirs}
    out_path = Path(out) if out is not None else None
    root = _default_root(root, out_path)
    with _table_lock(out_path):
        rows = _risk_rows(
            run_dirs, agents, episodes, policy, alpha, seed, deterministic, progress, root
        )
        if out_path is not None:
            _write(out_path, _merge_risk(out_path, rows, root), RISK_COLUMNS)
    return pd.DataFrame(rows, columns=RISK_COLUMNS)


def _merge_risk(out: Path, rows: list[dict], root: Path) -> list[dict]:
    """``out``'s rows with this call's: one row per (run, policy, episodes), new ones win."""

    def key(row: dict) -> tuple:
        return (_resolve_run(row["run_dir"], root), str(row["policy"]), int(row["episodes"]))

    old = read_eval_table(out, "risk").to_dict("records") if out.exists() else []
    new = {key(r): r for r in rows}
    kept = [r for r in old if key(r) not in new]
    return kept + rows


def _risk_rows(
    run_dirs: list[str],
    agents: dict,
    episodes: int,
    policy: str,
    alpha: float,
    seed: int,
    deterministic: bool,
    progress: bool,
    root: Path,
) -> list[dict]:
    rows = []
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(run_dirs), unit="run", desc="risk stats")
    try:
        for r in run_dirs:
            actor, critic, cfg, ident = agents[r]
            envs = make_eval_envs(cfg, int(episodes))
            try:
                torch.set_num_threads(1)
                batch = run_episodes(
                    actor, critic, envs, "none", 0.0, int(seed), deterministic, record=True
                )
            finally:
                for env in envs:
                    env.close()
            vfr_critic, vfr_mc = value_function_ranges(batch, critic, cfg.gamma, cfg.max_ep_len)
            rows.append(
                {
                    "run_dir": portable_path(r, root),
                    "algo": cfg.algo,
                    "env_id": cfg.env_id,
                    "seed": cfg.seed,
                    "policy": policy,
                    "episodes": int(episodes),
                    "ret_mean": float(batch.returns.mean()),
                    "ret_cvar": lower_tail_mean(batch.returns, alpha),
                    "vfr_critic": vfr_critic,
                    "vfr_mc": vfr_mc,
                    "vfr_mc_099": monte_carlo_vfr(batch, COMMON_GAMMA, cfg.max_ep_len),
                    **ident,
                }
            )
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    return rows


# -- how the authors' CVaR penalty acts -------------------------------------------------------


def penalty_activity(
    run_dir: str | Path,
    epochs: int = 1,
    seed: int = 0,
    multipliers: tuple[float, float] | None = None,
) -> dict[str, Any]:
    """How the authors' CVaR penalty (``cppo-code``, docs/method.md) acts on a finished run:
    ``epochs`` fresh training epochs (the run's ``steps_per_epoch`` over its ``num_envs``
    copies, actions sampled as in training) of its final actor and critic, penalised with the
    nu and lambda of its last epoch (``progress.csv``'s ``nu`` and ``lam``), or with
    ``multipliers = (nu, lam)``.

    Returns the run's identity, ``nu``, ``lam`` and
    :func:`paper_repro.algos.cppo_code.penalty_statistics` (what the penalty does, in reward
    units).
    """
    from paper_repro.algos.cppo_code import penalty_statistics
    from paper_repro.fastenv import make_env_batch

    if int(epochs) < 1:
        raise ValueError(f"epochs must be a positive integer; got {epochs!r}")
    algo, cfg = _load_algorithm(run_dir, "final")
    if cfg.algo not in PENALTY_ALGOS:
        raise ValueError(
            f"{run_dir}: a {cfg.algo} run has no per-step CVaR penalty; "
            f"penalty_activity takes runs of {', '.join(PENALTY_ALGOS)}"
        )
    if multipliers is None:
        rows = runfolder.read_progress(Path(run_dir) / runfolder.PROGRESS)
        last = runfolder.nu_from_eta(rows, cfg.algo)[-1]
        nu, lam = float(last["nu"]), float(last["lam"])
    else:
        nu, lam = (float(x) for x in multipliers)
    envs = make_env_batch(cfg.env_id, cfg.num_envs, int(seed), cfg.max_ep_len, cfg.env_backend, 1)
    rng = np.random.Generator(np.random.PCG64(int(seed)))
    try:
        stats = penalty_statistics(algo, envs, rng, int(epochs), nu, lam)
    finally:
        envs.close()
    return {
        "run_dir": str(run_dir),
        "algo": cfg.algo,
        "seed": cfg.seed,
        "gamma": cfg.gamma,
        "whole_buffer_bug": bool(cfg.whole_buffer_bug),
        "nu": nu,
        "lam": lam,
        **stats,
    }


# -- what a sweep asks for: one per-run table ---------------------------------------------------
@dataclass(frozen=True)
class EvalSpec:
    """One table of a run's sweep evaluation (in its ``eval/`` folder): what it holds and the
    settings it is made with, and whether the table on disk already is it.

    ``kind`` is ``"eval"`` (one disturbance over a grid of levels, :data:`COLUMNS`, one row per
    level) or ``"risk"`` (the risk statistics, :data:`RISK_COLUMNS`, one row). ``settings``
    holds ``policy, episodes, deterministic, alpha, seed`` and, for ``"eval"``, ``disturbance``
    and ``levels`` (None: the disturbance's default grid for the run's env).
    """

    kind: str
    settings: dict[str, Any]

    @property
    def file(self) -> str:
        """Its file name in the run's ``eval/`` folder."""
        s = self.settings
        stem = s["disturbance"] if self.kind == "eval" else "risk"
        return f"{stem}.{s['policy']}.csv"

    def as_record(self) -> dict[str, Any]:
        """The JSON form a sweep task carries (and the spec hash is of)."""
        return {"kind": self.kind, "file": self.file, "spec": dict(self.settings)}

    @classmethod
    def from_record(cls, record: dict[str, Any]) -> EvalSpec:
        return cls(record["kind"], dict(record["spec"]))

    def spec_hash(self) -> str:
        """The table's identity (``eval/done.json`` records it): its kind, file name and
        settings, and the columns its kind holds (a new column is another table)."""
        ident = {**self.as_record(), "columns": COLUMNS if self.kind == "eval" else RISK_COLUMNS}
        return hashlib.sha256(json.dumps(ident, sort_keys=True).encode()).hexdigest()[:16]

    def levels_for(self, env_id: str) -> list[float]:
        levels = self.settings["levels"]
        return (
            list(levels)
            if levels is not None
            else default_levels(self.settings["disturbance"], env_id)
        )

    def expected_rows(self, env_id: str) -> int:
        """How many rows the table holds for a run on ``env_id``."""
        return len(self.levels_for(env_id)) if self.kind == "eval" else 1

    def is_current(self, run_dir: Path, env_id: str, made: dict[str, str]) -> bool:
        """Whether the table on disk in ``run_dir/eval`` is already this one, computed from the
        config and policy the folder holds now, so a changed evaluation redoes only the tables
        that changed. ``made``: the spec hashes of the run's ``eval/done.json``. Tables of older
        versions (no hash recorded) are recognised by their rows, which name every setting."""
        path = Path(run_dir) / runfolder.EVAL_DIR / self.file
        try:
            table = read_eval_table(path, self.kind) if path.is_file() else None
        except CorruptFile:
            return False
        if table is None or len(table) != self.expected_rows(env_id):
            return False
        if not _computed_from(table, Path(run_dir), self.settings["policy"]):
            return False
        if self.file in made:
            return made[self.file] == self.spec_hash()
        return self._rows_say_so(table, env_id)

    def _rows_say_so(self, table: pd.DataFrame, env_id: str) -> bool:
        s = self.settings
        same = (table["policy"] == s["policy"]).all() and (table["episodes"] == s["episodes"]).all()
        if self.kind != "eval":
            return bool(same)
        same = (
            same
            and (table["disturbance"] == s["disturbance"]).all()
            and (table["deterministic"].astype(bool) == bool(s["deterministic"])).all()
            and (table["eval_seed"] == s["seed"]).all()
            and np.allclose(table["alpha"].to_numpy(float), s["alpha"], rtol=0, atol=1e-12)
        )
        want = sorted(map(_level_key, self.levels_for(env_id)))
        return bool(same) and sorted(map(_level_key, table["level"])) == want

    def make(self, run_dir: Path, root: Path) -> tuple[list[dict], list[str]]:
        """Compute the table's rows for ``run_dir`` (``root``: the results folder its
        ``run_dir`` column is relative to); returns them and the damaged caches it started
        again. An ``"eval"`` table keeps every finished row in a resumable cache
        (``eval/cache/``, reused when the grid changes); the table holds exactly its levels."""
        s = self.settings
        if self.kind != "eval":
            rows = policy_risk_stats(
                [run_dir], episodes=s["episodes"], policy=s["policy"],
                deterministic=s["deterministic"], alpha=s["alpha"], seed=s["seed"],
                progress=False, root=root,
            )  # fmt: skip
            return rows, []
        cache = (
            Path(run_dir) / runfolder.EVAL_DIR / "cache" / f"{s['disturbance']}.{s['policy']}.csv"
        )

        def evaluate() -> list[dict]:
            return evaluate_runs(
                [run_dir], s["disturbance"], levels=s["levels"], episodes=s["episodes"],
                deterministic=s["deterministic"], policy=s["policy"], alpha=s["alpha"],
                seed=s["seed"], out=cache, progress=False, root=root,
            )  # fmt: skip

        try:
            return evaluate(), []
        except CorruptFile as err:
            if err.path != cache:
                raise
            # Only a cache (every row recomputes exactly): start it again.
            cache.unlink()
            return evaluate(), [f"{err.problem} in {cache.name}"]


def _computed_from(table: pd.DataFrame, run_dir: Path, policy: str) -> bool:
    """Whether every row of a run's table was computed from the config and policy file its
    folder holds now (:func:`run_identity`)."""
    if any(c not in table for c in IDENTITY_COLUMNS):
        return False
    try:
        ident = run_identity(run_dir, policy)
    except (OSError, ValueError):
        return False
    return all((table[c].astype(str) == str(v)).all() for c, v in ident.items())
