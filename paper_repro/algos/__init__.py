"""The algorithm registry: one entry per algorithm, the only list of them (OmniSafe's registry).

An entry pairs an algorithm's name with its config class (:mod:`paper_repro.algos.configs`,
which also holds its per-environment defaults) and its implementation, and says what it is to
the rest of the package: its label in figures, its role in the paper's comparisons, and whether
its advantages carry the authors' per-step CVaR penalty. Everything else asks this module:
:data:`CONFIGS` and :data:`ALGORITHMS` are views of the registry, :data:`CVAR_ALGOS` and
:data:`PENALTY_ALGOS` are derived from it.

The implementation is named as ``"module:Class"`` and imported on first use, so importing the
registry loads no torch (the CLI, the profiles and the analysis never need it). Adding an
algorithm is one :func:`register` call with its config class and its class (docs/method.md,
"Adding an algorithm"); a sweep's spawned workers see only the entries registered here.
"""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from typing import Any

from paper_repro.algos.configs import (
    BaseConfig,
    CPPOCodeConfig,
    CPPOConfig,
    PGCMDPCodeConfig,
    PGCMDPConfig,
    PPOConfig,
    TRPOConfig,
    VPGConfig,
)

ROLES = ("method", "baseline")  # the paper's method (CPPO) or one of its baselines


@dataclass(frozen=True)
class AlgorithmEntry:
    """One algorithm. ``implementation`` is ``"module:Class"`` (a subclass of
    :class:`paper_repro.algos.base.Algorithm`), imported by :meth:`load`."""

    name: str
    config: type[BaseConfig]
    implementation: str
    label: str  # its name in figures and tables
    role: str  # one of ROLES
    color: str = ""  # its colour in every figure ("": one picked by a stable hash of the name)
    # The advantages carry the authors' per-step CVaR penalty (evaluate.penalty_activity
    # measures how often it acts; `paper-repro dose` tabulates it).
    per_step_penalty: bool = False
    # Its threshold is the authors' nu (a share of the mean estimated return, not the quantile
    # variable eta of problem (4)), logged in progress.csv's `nu` column; files written before
    # that column existed (2026-12-18) logged it as `eta` (runfolder.nu_from_eta reads both).
    logs_nu: bool = False

    @property
    def constrains_cvar(self) -> bool:
        """Its config has a CVaR constraint (``alpha``): the CVaR settings are its own."""
        return "alpha" in {f.name for f in dataclasses.fields(self.config)}

    @property
    def env_defaults(self) -> Mapping[str, Mapping[str, Any]]:
        """Per-environment-family settings that replace the config's defaults."""
        return self.config.ENV_DEFAULTS

    def load(self) -> type:
        """The algorithm's class (imports its module, and torch with it)."""
        module, _, cls = self.implementation.partition(":")
        return getattr(importlib.import_module(module), cls)


REGISTRY: dict[str, AlgorithmEntry] = {}


def register(entry: AlgorithmEntry) -> AlgorithmEntry:
    """Add ``entry``; its name must be new and equal its config's ``algo`` default."""
    if entry.name in REGISTRY:
        raise ValueError(f"algorithm {entry.name!r} is already registered")
    if entry.config.algo != entry.name:
        raise ValueError(
            f"algorithm {entry.name!r}: its config {entry.config.__name__} names "
            f"{entry.config.algo!r} (set the config's algo default to {entry.name!r})"
        )
    if entry.role not in ROLES:
        raise ValueError(
            f"algorithm {entry.name!r}: role must be one of {ROLES}; got {entry.role!r}"
        )
    if ":" not in entry.implementation:
        raise ValueError(
            f"algorithm {entry.name!r}: implementation must be 'module:Class'; "
            f"got {entry.implementation!r}"
        )
    REGISTRY[entry.name] = entry
    return entry


def unregister(name: str) -> None:
    """Remove an entry (for tests that register a toy algorithm)."""
    REGISTRY.pop(name, None)


class _View(Mapping[str, Any]):
    """A read-only view of the registry: name -> ``pick(entry)``, live (later entries show)."""

    def __init__(self, pick: Callable[[AlgorithmEntry], Any]):
        self._pick = pick

    def __getitem__(self, name: str) -> Any:
        return self._pick(REGISTRY[name])

    def __iter__(self) -> Iterator[str]:
        return iter(REGISTRY)

    def __len__(self) -> int:
        return len(REGISTRY)

    def __repr__(self) -> str:
        return f"{{{', '.join(repr(n) for n in REGISTRY)}}}"


CONFIGS: Mapping[str, type[BaseConfig]] = _View(lambda e: e.config)
ALGORITHMS: Mapping[str, type] = _View(AlgorithmEntry.load)  # loads the class on access
LABELS: Mapping[str, str] = _View(lambda e: e.label)
COLORS: Mapping[str, str] = _View(lambda e: e.color)


def cvar_algos() -> tuple[str, ...]:
    """The algorithms with a CVaR constraint in their config."""
    return tuple(n for n, e in REGISTRY.items() if e.constrains_cvar)


def penalty_algos() -> tuple[str, ...]:
    """The algorithms whose advantages carry the authors' per-step penalty (cppo-code)."""
    return tuple(n for n, e in REGISTRY.items() if e.per_step_penalty)


def nu_loggers() -> tuple[str, ...]:
    """The algorithms whose threshold is the authors' nu, logged as ``nu``."""
    return tuple(n for n, e in REGISTRY.items() if e.logs_nu)


def with_role(role: str) -> tuple[str, ...]:
    """The algorithms of one role (:data:`ROLES`), in registry order."""
    return tuple(n for n, e in REGISTRY.items() if e.role == role)


for _entry in (  # the paper's order (its Table 1), each code version after its algorithm
    AlgorithmEntry("vpg", VPGConfig, "paper_repro.algos.vpg:VPG", "VPG", "baseline", "#7f7f7f"),
    AlgorithmEntry(
        "trpo", TRPOConfig, "paper_repro.algos.trpo:TRPO", "TRPO", "baseline", "#1f77b4"
    ),
    AlgorithmEntry("ppo", PPOConfig, "paper_repro.algos.ppo:PPO", "PPO", "baseline", "#2ca02c"),
    AlgorithmEntry(
        "pg-cmdp",
        PGCMDPConfig,
        "paper_repro.algos.pg_cmdp:PGCMDP",
        "PG-CMDP",
        "baseline",
        "#9467bd",
    ),
    AlgorithmEntry(
        "pg-cmdp-code",
        PGCMDPCodeConfig,
        "paper_repro.algos.pg_cmdp_code:PGCMDPCode",
        "PG-CMDP (authors' code)",
        "baseline",
        "#c5b0d5",
        logs_nu=True,
    ),
    AlgorithmEntry("cppo", CPPOConfig, "paper_repro.algos.cppo:CPPO", "CPPO", "method", "#d62728"),
    AlgorithmEntry(
        "cppo-code",
        CPPOCodeConfig,
        "paper_repro.algos.cppo_code:CPPOCode",
        "CPPO (authors' code)",
        "method",
        "#ff7f0e",
        per_step_penalty=True,
        logs_nu=True,
    ),
):
    register(_entry)

# Frozen at import, for the many readers of the package's own algorithms.
CVAR_ALGOS = cvar_algos()
PENALTY_ALGOS = penalty_algos()

__all__ = [
    "ALGORITHMS",
    "CONFIGS",
    "COLORS",
    "CVAR_ALGOS",
    "LABELS",
    "PENALTY_ALGOS",
    "REGISTRY",
    "ROLES",
    "AlgorithmEntry",
    "cvar_algos",
    "nu_loggers",
    "penalty_algos",
    "register",
    "unregister",
    "with_role",
]
