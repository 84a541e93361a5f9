"""What every theory check shares: the bound tolerance, ratio and JSON helpers."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pandas as pd

from paper_repro import tabular as tab

# Identities are exact up to floating point; bounds are checked with this absolute slack.
BOUND_TOL = 1e-10


def bound_ratio(actual: float, bound: float, tol: float = 1e-13) -> float:
    """``actual / bound`` with 0/0 := 0 and x/0 := inf for x > tol."""
    if bound > 0:
        return actual / bound
    return 0.0 if actual <= tol else math.inf


def finite_max(x: pd.Series) -> float | None:
    x = pd.to_numeric(x, errors="coerce").replace([np.inf, -np.inf], np.nan).dropna()
    return None if x.empty else float(x.max())


def as_python(obj: Any) -> Any:
    """Turn numpy scalars into Python scalars (for JSON)."""
    if isinstance(obj, dict):
        return {k: as_python(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [as_python(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None if math.isnan(obj) else str(obj)
    return obj


def finite_horizon_instance(
    rng: np.random.Generator,
    i: int,
    n_states: tuple[int, int],
    n_actions: tuple[int, int],
    horizons: tuple[int, ...],
    gammas: tuple[float, ...],
    atom_concentration: float,
) -> tuple[tab.TabularMDP, int, int, int, float, bool]:
    """The i-th random instance of Theorems 3 and 4: (mdp, S, A, H, gamma, atoms).

    Odd instances have "atoms": rewards on the grid {-1, 0, 1} and rows of support 2, so the
    return distribution has large atoms (where the definition of CVaR matters).
    """
    S = int(rng.integers(n_states[0], n_states[1] + 1))
    A = int(rng.integers(n_actions[0], n_actions[1] + 1))
    H = int(rng.choice(horizons))
    gamma = float(rng.choice(gammas))
    atoms = i % 2 == 1
    mdp = tab.random_mdp(
        S,
        A,
        gamma,
        rng,
        support=2 if atoms and S > 2 else None,
        concentration=atom_concentration if atoms else 1.0,
        reward_levels=3 if atoms else None,
    )
    return mdp, S, A, H, gamma, atoms
