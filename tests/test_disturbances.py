"""The disturbance registry: one home for what a disturbance is, asked by every module."""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest

import toy_envs  # noqa: F401  (registers the toy tasks)
from paper_repro import disturbances as dist
from paper_repro.analysis.results import undisturbed_level
from paper_repro.analysis.tables import paper_mass
from paper_repro.evaluate import evaluate_runs, observation_perturbation
from paper_repro.profiles import parse_profile
from paper_repro.train import train

PACKAGE = Path(__file__).resolve().parent.parent / "paper_repro"
POINT = "toy_envs:PointTarget-v0"


def test_every_registered_disturbance_has_valid_grids_and_an_undisturbed_level():
    assert dist.names()[0] == dist.UNDISTURBED
    for name, d in dist.DISTURBANCES.items():
        for grid in (d.default_levels("Hopper-v5"), d.authors_levels("Hopper-v5")):
            assert len(grid) >= 1
            assert dist.check_levels(name, grid) == [float(x) for x in grid]
        assert d.level_problem(d.undisturbed) is None
        assert undisturbed_level(name) == d.undisturbed
        assert float(d.distance(np.array([d.undisturbed]))[0]) == 0.0
        if d.is_mass:
            assert d.mass_mode in ("uniform", "authors") and d.undisturbed == 1.0
            assert d.level_problem(0.0) and d.level_problem(-1.0)
            assert paper_mass("Hopper-v5", name, 2.0) == pytest.approx(2 * 3.53)
        elif d.kind == "observation":
            assert d.level_problem(-0.1) and d.observation is not None
            assert np.isnan(paper_mass("Hopper-v5", name, 2.0))


def test_the_registry_refuses_unknown_and_duplicate_names():
    with pytest.raises(ValueError, match=r"unknown disturbance 'wind'; allowed: none, mass"):
        dist.get("wind")
    with pytest.raises(ValueError, match="already registered"):
        dist.register(dist.DISTURBANCES["noise"])
    with pytest.raises(ValueError, match="kind must be one of"):
        dist.Disturbance("x", "weather", 0.0, lambda e: np.zeros(1), lambda e: np.zeros(1))
    with pytest.raises(ValueError, match="needs observation="):
        dist.Disturbance("x", "observation", 0.0, lambda e: np.zeros(1), lambda e: np.zeros(1))


@pytest.fixture
def shift():
    """A toy disturbance registered by a test: the observation moved by +eps in every
    coordinate (docs/method.md, "Adding a disturbance", shows the same entry)."""

    def factory(eps, actor, critic):
        return lambda obs, rngs: obs + eps

    d = dist.register(
        dist.Disturbance(
            "shift",
            "observation",
            0.0,
            default_levels=lambda env_id: np.array([0.0, 0.5]),
            authors_levels=lambda env_id: np.array([0.0, 0.5]),
            observation=factory,
            label="shift",
        )
    )
    yield d
    dist.unregister("shift")


def test_a_toy_disturbance_registered_in_one_place_is_evaluated_and_profiled(shift, tmp_path):
    run = tmp_path / "run"
    train(
        "ppo",
        env_id=POINT,
        seed=0,
        total_steps=600,
        out=run,
        overrides={"steps_per_epoch": 300, "num_envs": 2, "max_ep_len": 30},
        progress_bar=False,
    )
    rows = evaluate_runs([run], "shift", episodes=3, out=tmp_path / "shift.csv", progress=False)
    assert rows["level"].tolist() == [0.0, 0.5]  # its default grid
    none = evaluate_runs([run], "none", episodes=3, out=tmp_path / "none.csv", progress=False)
    assert rows["ret_mean"].iloc[0] == pytest.approx(none["ret_mean"].iloc[0], rel=1e-12)
    assert rows["ret_mean"].iloc[1] != pytest.approx(rows["ret_mean"].iloc[0])
    with pytest.raises(ValueError, match="shift budget eps must be >= 0"):
        evaluate_runs([run], "shift", levels=[-1.0], episodes=3, progress=False)
    obs = np.zeros((2, 3))
    assert (observation_perturbation("shift", 0.25, None, None)(obs, []) == 0.25).all()
    prof = parse_profile({**prof_dict(), "evaluate": {"shift": {"levels": [0.0, 0.25]}}})
    assert [e.disturbance for e in prof.evaluations] == ["shift"]
    with pytest.raises(ValueError, match="shift budget eps must be >= 0"):
        parse_profile({**prof_dict(), "evaluate": {"shift": {"levels": [-0.5]}}})


def prof_dict() -> dict:
    return {
        "name": "toy",
        "algos": ["ppo"],
        "envs": [POINT],
        "seeds": [0],
        "total_steps": 600,
        "overrides": {"steps_per_epoch": 300},
    }


# A registered disturbance's name, compared or listed as a dispatch ("none" and "uniform" are
# also the names of other things, a config value and a mass mode: caught when the compared
# value is a disturbance).
_NAMES = {"none", "mass", "mass-authors", "noise", "fgsm", "critic", "mad", "uniform"}
_AMBIGUOUS = {"none", "uniform"}
# Lists of which disturbances a claim or a study covers: definitions, not dispatch.
_DEFINITIONS = {"analysis/claims.py", "analysis/dose.py", "disturbances.py"}


def _compared_names(node: ast.Compare) -> set[str]:
    """The string constants a comparison tests against, directly or in a literal collection."""
    found = set()
    for c in node.comparators:
        items = c.elts if isinstance(c, ast.Tuple | ast.List | ast.Set) else [c]
        found |= {
            i.value for i in items if isinstance(i, ast.Constant) and isinstance(i.value, str)
        }
    return found & _NAMES


def test_no_module_dispatches_on_a_disturbance_name_outside_the_registry():
    offenders = []
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE).as_posix()
        if rel in _DEFINITIONS:
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Compare) and (names := _compared_names(node)):
                left = ast.unparse(node.left)
                if names - _AMBIGUOUS or "dist" in left:
                    offenders.append(f"{rel}:{node.lineno}: {ast.unparse(node)}")
    assert not offenders, "\n".join(offenders)


def test_mass_levels_read_as_torso_masses_in_the_papers_units_where_the_grid_is_round():
    from paper_repro.disturbances import default_levels, levels_text
    from paper_repro.perturb import TORSO_MASS_PAPER

    ks = default_levels("mass", "Hopper-v5")
    text = levels_text("mass", "Hopper-v5", ks)
    masses = text.removeprefix("torso ").split(" (k ")[0].split(", ")
    assert [float(m) for m in masses] == [1.0 + 0.5 * i for i in range(13)]  # round there
    assert text.endswith("(k " + ", ".join(f"{k:.3g}" for k in ks) + ")")
    assert float(masses[0]) == pytest.approx(ks[0] * TORSO_MASS_PAPER["Hopper"])
    assert levels_text("mass-authors", "Walker2d-v5", [1.0]).startswith("torso 3.53 (k 1)")
    assert levels_text("noise", "Hopper-v5", [0.05, 0.1]) == "0.05, 0.1"  # eps as they are
    assert levels_text("mass", None, [0.5]) == "0.5"  # runs of several envs: k as it is
    ends = levels_text("mass", "Hopper-v5", [ks[0], ks[-1]], sep=" to ")  # a span, as the CLI says
    assert ends == f"torso 1 to 7 (k {ks[0]:.3g} to {ks[-1]:.3g})"
