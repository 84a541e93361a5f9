"""The disturbances of the robustness evaluation, one registry (:data:`DISTURBANCES`).

Every module that needs to know what a disturbance is asks an entry here: its kind (the
environment's dynamics or the policy's observation), its mass mode, the level at which it
changes nothing, its default and authors' grids, which levels are valid, how it acts on an
episode, and how a figure labels its axis. The physics of each lives in :mod:`paper_repro.perturb`
(masses, Gaussian noise) and :mod:`paper_repro.attacks` (the adversaries).

Adding a disturbance is one :func:`register` call (docs/method.md, "Adding a disturbance"): a
name, a kind and its levels; evaluation, profiles, tables and figures then accept it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from paper_repro.config import env_family

#: What a disturbance acts on.
KINDS = ("none", "environment", "observation")
#: The name of the evaluation without any disturbance.
UNDISTURBED = "none"

#: ``perturb(obs (B, obs_dim) float64, per-row generators) -> obs seen by the policy``.
ObservationPerturbation = Callable[[np.ndarray, list[np.random.Generator]], np.ndarray]


@dataclass(frozen=True)
class Disturbance:
    """One disturbance. Levels are mass scales k (environment kind) or budgets eps in raw
    observation units (observation kind); ``none`` has the single level 0.

    Attributes:
        name: its key in tables, profiles and the CLI.
        kind: one of :data:`KINDS`.
        mass_mode: for a mass disturbance, how k is applied (``perturb.MASS_MODES``); else None.
        undisturbed: the level at which it changes nothing.
        default_levels: ``env_id -> levels`` of routine use.
        authors_levels: ``env_id -> levels`` of the authors' evaluation commands.
        observation: ``(eps, actor, critic) -> ObservationPerturbation`` (observation kind).
        axis: the x-axis label of its figures (mass: see :func:`axis_of`).
        label: its name in prose ("FGSM").
        claim: the paper claim whose rows it gives (``mass-authors`` tests the mass claim).
    """

    name: str
    kind: str
    undisturbed: float
    default_levels: Callable[[str], np.ndarray]
    authors_levels: Callable[[str], np.ndarray]
    mass_mode: str | None = None
    observation: Callable[[float, Any, Any], ObservationPerturbation] | None = None
    axis: str = ""
    label: str = ""
    claim: str = ""

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"disturbance {self.name!r}: kind must be one of {KINDS}")
        if self.kind == "observation" and self.observation is None:
            raise ValueError(f"disturbance {self.name!r}: an observation kind needs observation=")
        for attr, value in (("label", self.name), ("claim", self.name)):
            if not getattr(self, attr):
                object.__setattr__(self, attr, value)
        if not self.axis:
            object.__setattr__(self, "axis", f"{self.name} ε (raw observation units)")

    @property
    def is_mass(self) -> bool:
        return self.mass_mode is not None

    def level_problem(self, x: float) -> str | None:
        """What is wrong with level ``x`` (a finite float), or None if it is valid."""
        if self.is_mass and x <= 0:
            return "mass scale k must be > 0"
        if self.kind == "observation" and x < 0:
            return f"{self.name} budget eps must be >= 0"
        return None

    def distance(self, levels: np.ndarray) -> np.ndarray:
        """How far each level is from the undisturbed one: |log k| for mass, |eps| else."""
        levels = np.asarray(levels, dtype=float)
        if self.is_mass:
            return np.abs(np.log(levels))
        return np.abs(levels - self.undisturbed)


DISTURBANCES: dict[str, Disturbance] = {}


def register(d: Disturbance) -> Disturbance:
    """Add ``d`` to :data:`DISTURBANCES` (a name may be registered once)."""
    if d.name in DISTURBANCES:
        raise ValueError(f"disturbance {d.name!r} is already registered")
    DISTURBANCES[d.name] = d
    return d


def unregister(name: str) -> None:
    """Remove a disturbance registered by :func:`register` (tests of a toy one)."""
    DISTURBANCES.pop(name)


def get(name: str) -> Disturbance:
    """The entry of ``name``; ValueError naming the allowed ones otherwise."""
    try:
        return DISTURBANCES[name]
    except (KeyError, TypeError):
        raise ValueError(
            f"unknown disturbance {name!r}; allowed: {', '.join(DISTURBANCES)}"
        ) from None


def names(kind: str | None = None) -> tuple[str, ...]:
    """Registered names in registration order (the order of tables and figures)."""
    return tuple(n for n, d in DISTURBANCES.items() if kind is None or d.kind == kind)


def mass_names() -> tuple[str, ...]:
    return tuple(n for n, d in DISTURBANCES.items() if d.is_mass)


def is_mass(name: str) -> bool:
    d = DISTURBANCES.get(name)
    return d is not None and d.is_mass


def undisturbed_level(name: str) -> float:
    """The level at which ``name`` changes nothing (k = 1 for mass, eps = 0 otherwise); 0 for a
    name this registry does not know (tables of an older version)."""
    d = DISTURBANCES.get(name)
    return 0.0 if d is None else d.undisturbed


def check_levels(name: str, levels: Any) -> list[float]:
    """``levels`` as floats; ValueError for a non-number, a non-finite or an invalid level."""
    d = get(name)
    out = []
    for v in levels:
        try:
            x = float(v)
        except (TypeError, ValueError) as err:
            raise ValueError(f"level {v!r} is not a number") from err
        if not math.isfinite(x):
            raise ValueError(f"level {v!r} must be finite")
        problem = d.level_problem(x)
        if problem:
            from paper_repro.perturb import format_level

            raise ValueError(f"{problem}; got {format_level(x)}")
        out.append(x)
    if not out:
        raise ValueError("levels is empty")
    return out


def default_levels(name: str, env_id: str) -> np.ndarray:
    """The routine grid of ``name`` for ``env_id``: 13 mass scales k for the mass disturbances
    (``perturb.default_mass_scales``), 9 budgets eps otherwise, ``none``: the single level 0."""
    return get(name).default_levels(env_id)


def authors_protocol(env_id: str, name: str) -> tuple[np.ndarray, int]:
    """The authors' evaluation preset: (levels, episodes per level).

    Mass (either mode): torso masses ``linspace(1.0, 7.5, 100)`` in the paper's units, as
    scales k (``perturb.authors_torso_scales``). Noise: eps ``linspace(0, 0.4, 100)``; FGSM and
    the other attacks: ``linspace(0, 0.2, 100)``. Always 5 episodes, stochastic policies.
    """
    from paper_repro.perturb import AUTHORS_EPISODES

    return get(name).authors_levels(env_id), AUTHORS_EPISODES


def axis_of(name: str, env_id: str) -> tuple[str, str]:
    """The table column and axis label of a disturbance figure's x-axis.

    Mass: the torso mass in the paper's units (k times the paper's default) where the paper
    gives one, else today's torso mass; observation disturbances: eps.
    """
    d = get(name)
    if d.is_mass:
        from paper_repro.perturb import TORSO_MASS_PAPER

        if env_family(env_id) in TORSO_MASS_PAPER:
            return "mass_paper", "torso mass, paper's units (k × paper default)"
        return "torso_mass", "torso mass, today's model (kg)"
    return "level", d.axis


def levels_text(name: str, env_id: str | None, levels: Any, sep: str = ", ") -> str:
    """``levels`` as people read them, joined by ``sep``: eps as they are; mass scales k on an
    env whose torso mass the paper gives as torso masses in the paper's units, where the grids
    are round (the default grid is torso 1.0, 1.5, ..., 7.0 there, as the paper's Fig. 2 axis,
    so k = 1, the training mass, is not on it: that is the ``none`` table), with k beside:
    ``"torso 1, 1.5 (k 0.283, 0.425)"``."""
    from paper_repro.perturb import TORSO_MASS_PAPER, format_level

    xs = [float(x) for x in np.atleast_1d(levels)]
    m = TORSO_MASS_PAPER.get(env_family(env_id)) if env_id and get(name).is_mass else None
    if m is None:
        return sep.join(format_level(x) for x in xs)
    masses = sep.join(format_level(round(k * m, 6)) for k in xs)
    return f"torso {masses} (k {sep.join(f'{k:.3g}' for k in xs)})"


# -- the package's disturbances ----------------------------------------------------------------
def _mass_levels(env_id: str) -> np.ndarray:
    from paper_repro.perturb import default_mass_scales

    return default_mass_scales(env_id)


def _authors_mass_levels(env_id: str) -> np.ndarray:
    from paper_repro.perturb import authors_torso_scales

    return authors_torso_scales(env_id)


def _constant(values: np.ndarray) -> Callable[[str], np.ndarray]:
    return lambda env_id: np.array(values, dtype=float, copy=True)


def _noise(eps: float, actor: Any, critic: Any) -> ObservationPerturbation:
    from paper_repro.perturb import gaussian_noise

    return lambda obs, rngs: gaussian_noise(obs, eps, rngs)


def _tensor_attack(
    attack: Callable[[Any, Any, Any, float, list[np.random.Generator]], Any],
) -> Callable[[float, Any, Any], ObservationPerturbation]:
    """An attack on torch tensors as an observation perturbation (float64 in and out)."""

    def factory(eps: float, actor: Any, critic: Any) -> ObservationPerturbation:
        import torch

        def perturb(obs: np.ndarray, rngs: list[np.random.Generator]) -> np.ndarray:
            o = torch.as_tensor(obs, dtype=torch.float64)
            return attack(actor, critic, o, eps, rngs).numpy()

        return perturb

    return factory


def _uniform_start(rngs: list[np.random.Generator], dim: int) -> Any:
    import torch

    return torch.as_tensor(np.stack([g.uniform(-1.0, 1.0, dim) for g in rngs]))


#: Projected-gradient steps of the critic and MAD attacks (SA-PPO's setting).
ATTACK_STEPS = 10


def _fgsm(actor: Any, critic: Any, o: Any, eps: float, rngs: Any) -> Any:
    from paper_repro.attacks import fgsm

    return fgsm(actor, o, eps)


def _critic(actor: Any, critic: Any, o: Any, eps: float, rngs: Any) -> Any:
    from paper_repro.attacks import critic_attack

    return critic_attack(critic, o, eps, steps=ATTACK_STEPS)


def _mad(actor: Any, critic: Any, o: Any, eps: float, rngs: Any) -> Any:
    from paper_repro.attacks import mad_attack

    return mad_attack(actor, o, eps, steps=ATTACK_STEPS, start=_uniform_start(rngs, o.shape[1]))


def _uniform(actor: Any, critic: Any, o: Any, eps: float, rngs: Any) -> Any:
    from paper_repro.attacks import uniform_noise

    return uniform_noise(o, eps, _uniform_start(rngs, o.shape[1]))


def _register_builtin() -> None:
    from paper_repro.perturb import (
        AUTHORS_FGSM_EPS,
        AUTHORS_NOISE_EPS,
        DEFAULT_ATTACK_EPS,
        DEFAULT_NOISE_EPS,
    )

    zero = np.array([0.0])
    register(Disturbance("none", "none", 0.0, _constant(zero), _constant(zero), axis="level"))
    for name, mode in (("mass", "uniform"), ("mass-authors", "authors")):
        register(
            Disturbance(
                name,
                "environment",
                1.0,
                _mass_levels,
                _authors_mass_levels,
                mass_mode=mode,
                axis="torso mass",
                claim="mass",
            )
        )
    register(
        Disturbance(
            "noise",
            "observation",
            0.0,
            _constant(DEFAULT_NOISE_EPS),
            _constant(AUTHORS_NOISE_EPS),
            observation=_noise,
        )
    )
    # The authors ran FGSM over linspace(0, 0.2, 100); the other attacks take the same grid.
    attacks = (("fgsm", _fgsm, "FGSM"), ("critic", _critic, "critic"), ("mad", _mad, "MAD"))
    for name, attack, label in (*attacks, ("uniform", _uniform, "uniform")):
        register(
            Disturbance(
                name,
                "observation",
                0.0,
                _constant(DEFAULT_ATTACK_EPS),
                _constant(AUTHORS_FGSM_EPS),
                observation=_tensor_attack(attack),
                label=label,
            )
        )


_register_builtin()
