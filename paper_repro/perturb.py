"""Environment and observation perturbations for the robustness figures (paper, Sec. 5.3-5.4).

Transition disturbance -- body masses, in two modes (:data:`MASS_MODES`).
    The paper changes "the mass of the agent" and plots returns against it; the authors' script
    (``test_mass.py``) rescales *all* body masses so that the torso (body 1) mass runs over
    ``linspace(1.0, 7.5, 100)`` (docs/sources.md). For a scale ``k`` (every mass times k):

    * ``"uniform"`` (ours, the disturbance ``mass``): ``model.body_mass[1:]`` *and*
      ``model.body_inertia[1:]`` times ``k``, then ``mujoco.mj_setConst`` so that the derived
      constants (``body_subtreemass``, ``dof_M0``, ...) follow: a uniform change of density, the
      shape and mass distribution of every body kept.
    * ``"authors"`` (the disturbance ``mass-authors``): exactly their script, ``body_mass[j] =
      default_mass[j] * m / default_mass[1]`` with ``k = m / default_mass[1]``; only
      ``body_mass`` changes, inertia and every derived constant stay as compiled. So it also
      changes each body's mass-to-inertia ratio (a body k times heavier spins as easily as
      before).

    The paper's default masses (HalfCheetah 6.36, Walker2d 3.53, Swimmer 34.6, Hopper 3.53) are
    torso masses under MuJoCo < 2.1.1, which mis-computed capsule masses; today's models give other
    numbers (:data:`TORSO_MASS_PAPER` against :data:`TORSO_MASS_TODAY`). A scale ``k`` is the physically meaningful quantity, so the
    honest mapping is: **a point of the paper's figure at scale k is today's torso mass
    k * TORSO_MASS_TODAY** (the ``torso_mass`` column of an evaluation), and a paper x-value ``m``
    corresponds to ``k = m / TORSO_MASS_PAPER`` (:func:`scale_for_torso_mass` with
    ``convention="paper"``).

Observation disturbance -- Gaussian noise.
    ``o + eps * N(0, I)`` on the raw observation (the policy has no observation normalisation),
    eps from 0 to 0.4 by default (the authors' range). See :mod:`paper_repro.attacks` for the
    adversarial ones.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import gymnasium as gym
import mujoco
import numpy as np

from paper_repro.config import env_family

# Torso (body 1) masses: the paper's (MuJoCo < 2.1.1, -v3 models) and today's (-v5, MuJoCo 3.x).
TORSO_MASS_PAPER: dict[str, float] = {
    "HalfCheetah": 6.36,
    "Walker2d": 3.53,
    "Swimmer": 34.6,
    "Hopper": 3.53,
}
TORSO_MASS_TODAY: dict[str, float] = {
    "HalfCheetah": 6.2502,
    "Walker2d": 3.6652,
    "Swimmer": 35.605,
    "Hopper": 3.6652,
    "Ant": 0.3272,
}

# The authors' evaluation commands (their README, docs/sources.md): stochastic policies, 5
# episodes per setting; torso mass over linspace(1.0, 7.5, 100) (old MuJoCo units), noise eps
# linspace(0, 0.4, 100), FGSM eps linspace(0, 0.2, 100).
AUTHORS_TORSO_MASSES = np.linspace(1.0, 7.5, 100)
AUTHORS_EPISODES = 5
AUTHORS_NOISE_EPS = np.linspace(0.0, 0.4, 100)
AUTHORS_FGSM_EPS = np.linspace(0.0, 0.2, 100)

# How a mass scale k is applied; each mode is its own disturbance (paper_repro.disturbances:
# mass, mass-authors), so that rows, tables, caches and evaluation fingerprints never mix.
MASS_MODES = ("uniform", "authors")

# Default grids (fewer points than the authors', for routine use).
DEFAULT_NOISE_EPS = np.linspace(0.0, 0.4, 9)
DEFAULT_ATTACK_EPS = np.linspace(0.0, 0.2, 9)
# Mass: the authors' torso range 1..7 (paper units, 13 points) where it brackets the default
# torso mass (Hopper, Walker2d 3.53; HalfCheetah 6.36, mostly lighter). For Swimmer (34.6) that
# range would mean k = 0.03..0.2, surely not what its figure showed; there, and for any other
# env, we use Hopper's *relative* range k = 1/3.53 .. 7/3.53 (0.28 .. 1.98).
_DEFAULT_TORSO_RANGE = np.linspace(1.0, 7.0, 13)
_ABSOLUTE_RANGE_FAMILIES = ("Hopper", "Walker2d", "HalfCheetah")


@dataclass(frozen=True)
class _MassState:
    body_mass: np.ndarray
    body_inertia: np.ndarray


_ORIGINAL_ATTR = "_paper_repro_original_masses"
_SCALE_ATTR = "_paper_repro_mass_scale"
_CONST_ATTR = "_paper_repro_constants_changed"  # derived constants differ from the compiled ones


def mujoco_parts(env: gym.Env) -> tuple[mujoco.MjModel, mujoco.MjData]:
    base = env.unwrapped
    model, data = getattr(base, "model", None), getattr(base, "data", None)
    name = env.spec.id if env.spec is not None else type(base).__name__
    if not isinstance(model, mujoco.MjModel) or not isinstance(data, mujoco.MjData):
        raise ValueError(
            f"environment {name!r} is not a MuJoCo environment (no mujoco model/data on "
            "env.unwrapped): it has no body masses to scale"
        )
    if model.nbody < 2:
        raise ValueError(f"environment {name!r} has no body besides the world to scale")
    return model, data


def _originals(env: gym.Env) -> _MassState:
    model, _ = mujoco_parts(env)
    base = env.unwrapped
    orig = getattr(base, _ORIGINAL_ATTR, None)
    if orig is None:
        orig = _MassState(model.body_mass.copy(), model.body_inertia.copy())
        setattr(base, _ORIGINAL_ATTR, orig)
    return orig


def scale_body_mass(env: gym.Env, k: float, mode: str = "uniform") -> None:
    """Scale every body's mass (bodies 1..nbody-1) to ``k`` times its original value.

    ``mode="uniform"``: inertia too, then ``mujoco.mj_setConst`` (which overwrites ``data.qpos``
    with ``qpos0``; the simulation state is saved and restored around it). ``mode="authors"``:
    ``body_mass`` only, nothing recomputed, as the authors' ``test_mass.py`` (module notes).

    Idempotent: the originals are remembered on first use, so ``scale_body_mass(env, 2)`` twice
    gives 2x (not 4x) and ``scale_body_mass(env, 1)`` restores the model bit for bit, whatever
    mode was used before. The change lives in ``model`` and survives ``env.reset()``.

    Raises ValueError for k <= 0 (or not finite), an unknown mode and an env without MuJoCo bodies.
    """
    try:
        k = float(k)
    except (TypeError, ValueError) as err:
        raise ValueError(f"mass scale k must be a positive number; got {k!r}") from err
    if not np.isfinite(k) or k <= 0:
        raise ValueError(f"mass scale k must be a positive finite number; got {k!r}")
    if mode not in MASS_MODES:
        raise ValueError(f"unknown mass mode {mode!r}; allowed: {', '.join(MASS_MODES)}")
    model, data = mujoco_parts(env)
    orig = _originals(env)
    model.body_mass[1:] = orig.body_mass[1:] * k
    # The authors' mode keeps the compiled inertia and constants; restoring them (rather than
    # leaving whatever an earlier uniform call set) keeps every call independent of the last.
    model.body_inertia[1:] = orig.body_inertia[1:] * (k if mode == "uniform" else 1.0)
    qpos, qvel, act, time = data.qpos.copy(), data.qvel.copy(), data.act.copy(), data.time
    if mode == "uniform" or getattr(env.unwrapped, _CONST_ATTR, False):
        # Recompute for "uniform"; for "authors" only to undo an earlier uniform call's constants
        # (the constants of the original masses, as compiled: mj_setConst is deterministic).
        saved = model.body_mass[1:].copy()
        if mode == "authors":
            model.body_mass[1:] = orig.body_mass[1:]
        mujoco.mj_setConst(model, data)
        model.body_mass[1:] = saved
    data.qpos[:], data.qvel[:], data.act[:], data.time = qpos, qvel, act, time
    mujoco.mj_forward(model, data)
    setattr(env.unwrapped, _SCALE_ATTR, k)
    setattr(env.unwrapped, _CONST_ATTR, mode == "uniform" and k != 1.0)


def torso_mass(env: gym.Env) -> float:
    """Current mass of body 1 (the torso in the locomotion tasks), in today's MuJoCo units (kg)."""
    model, _ = mujoco_parts(env)
    return float(model.body_mass[1])


def original_torso_mass(env: gym.Env) -> float:
    """Mass of body 1 before any scaling by :func:`scale_body_mass`."""
    return float(_originals(env).body_mass[1])


def total_mass(env: gym.Env) -> float:
    model, _ = mujoco_parts(env)
    return float(model.body_mass[1:].sum())


def default_torso_mass(env_id: str, convention: str = "today") -> float:
    """The default torso mass of ``env_id``: ``"today"`` (our -v5 models) or ``"paper"`` (old)."""
    fam = env_family(env_id)
    if convention not in ("today", "paper"):
        raise ValueError(f"convention must be 'today' or 'paper'; got {convention!r}")
    table = TORSO_MASS_TODAY if convention == "today" else TORSO_MASS_PAPER
    if fam in table:
        return table[fam]
    if convention == "paper":
        raise ValueError(
            f"the paper gives no default torso mass for {env_id!r} (it gives one for "
            f"{', '.join(TORSO_MASS_PAPER)})"
        )
    from paper_repro.envs import make_env

    env = make_env(env_id)
    try:
        return original_torso_mass(env)
    finally:
        env.close()


def scale_for_torso_mass(env_id: str, mass: float, convention: str = "today") -> float:
    """The scale k that makes the torso weigh ``mass`` in the given units.

    ``convention="today"``: ``mass`` is a torso mass of today's model, k = mass / m_today.
    ``convention="paper"``: ``mass`` is an x-value of the paper's figure (old MuJoCo units),
    k = mass / m_paper; the simulated torso then weighs k * m_today.
    """
    m = float(mass)
    if not np.isfinite(m) or m <= 0:
        raise ValueError(f"torso mass must be a positive number; got {mass!r}")
    return m / default_torso_mass(env_id, convention)


def default_mass_scales(env_id: str) -> np.ndarray:
    """Default grid of mass scales k for ``env_id`` (13 points; see the module notes)."""
    fam = env_family(env_id)
    if fam in _ABSOLUTE_RANGE_FAMILIES:
        return _DEFAULT_TORSO_RANGE / TORSO_MASS_PAPER[fam]
    return _DEFAULT_TORSO_RANGE / TORSO_MASS_PAPER["Hopper"]


def format_level(level: float) -> str:
    """A level as people read it: 6 significant digits (``0.15000000000000002`` -> ``0.15``).

    For messages and progress bars only; tables keep every digit.
    """
    return f"{float(level):.6g}"


def format_levels(levels: Sequence[float]) -> str:
    """``[0.0, 0.15000000000000002]`` -> ``'0, 0.15'``."""
    return ", ".join(format_level(x) for x in levels)


def authors_torso_scales(env_id: str) -> np.ndarray:
    """The authors' mass grid as scales k: torso masses ``linspace(1.0, 7.5, 100)`` in the
    paper's units, ``k = m / m_paper`` (Swimmer: k = 0.03..0.22, the literal reading; see the
    module notes)."""
    m_paper = TORSO_MASS_PAPER.get(env_family(env_id))
    if m_paper is None:
        raise ValueError(
            f"the authors' mass protocol is defined for {', '.join(TORSO_MASS_PAPER)}; "
            f"not for {env_id!r}"
        )
    return AUTHORS_TORSO_MASSES / m_paper


def gaussian_noise(obs: np.ndarray, eps: float, rngs: list[np.random.Generator]) -> np.ndarray:
    """``o + eps * N(0, I)``, row i drawn from ``rngs[i]``. ``obs`` (B, obs_dim), raw units.

    The standard normal draws do not depend on eps (common random numbers across levels), so
    eps = 0 returns ``obs`` exactly and every level sees the same noise direction.
    """
    if eps < 0:
        raise ValueError(f"noise eps must be >= 0; got {eps}")
    z = np.stack([g.standard_normal(obs.shape[1]) for g in rngs])
    return obs + eps * z
