"""The algorithm registry: one entry per algorithm, asked by every module; a new algorithm is one
``register`` call (here a toy one, registered in this file alone)."""

from __future__ import annotations

import ast
import dataclasses
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

import toy_envs  # noqa: F401  (registers the toy tasks)
from paper_repro import algos, runfolder
from paper_repro.algos.configs import PPOConfig
from paper_repro.config import config_from_dict, make_config
from paper_repro.io import read_json
from paper_repro.profiles import parse_profile
from paper_repro.train import train

PACKAGE = Path(__file__).resolve().parent.parent / "paper_repro"
POINT = "toy_envs:PointTarget-v0"
TOY = "toy-sharp-ppo"


@dataclass
class SharpPPOConfig(PPOConfig):
    algo: str = TOY
    # advantages -> sign(A) |A|^power (a nonlinear map: a shift or a scale would not do, the
    # advantages are normalised; power 1 is PPO)
    power: float = 1.0


def _sharp_ppo() -> type:
    from paper_repro.algos.ppo import PPO

    class SharpPPO(PPO):
        def advantages(self, rollout):
            adv, ret = super().advantages(rollout)
            return np.sign(adv) * np.abs(adv) ** self.cfg.power, ret

    return SharpPPO


def __getattr__(name: str):  # the registry imports "module:SharpPPO" lazily, as its own
    if name == "SharpPPO":
        return _sharp_ppo()
    raise AttributeError(name)


@pytest.fixture
def toy_algorithm():
    entry = algos.register(
        algos.AlgorithmEntry(TOY, SharpPPOConfig, f"{__name__}:SharpPPO", "sharp PPO", "baseline")
    )
    try:
        yield entry
    finally:
        algos.unregister(TOY)
    assert TOY not in algos.CONFIGS


def test_the_views_and_derived_lists_follow_the_registry():
    assert list(algos.CONFIGS) == list(algos.REGISTRY) == list(algos.ALGORITHMS)
    for name, entry in algos.REGISTRY.items():
        assert algos.CONFIGS[name] is entry.config and entry.config.algo == name
        assert algos.LABELS[name] == entry.label
        has_alpha = "alpha" in {f.name for f in dataclasses.fields(entry.config)}
        assert (name in algos.CVAR_ALGOS) == has_alpha
    assert set(algos.with_role("method")) | set(algos.with_role("baseline")) == set(algos.REGISTRY)
    assert "cppo-code" in algos.PENALTY_ALGOS and "ppo" not in algos.PENALTY_ALGOS
    # cppo-code's per-env settings are its config's, and make_config applies them
    hopper = make_config("cppo-code", {"env_id": "Hopper-v5"})
    assert hopper.gamma == algos.REGISTRY["cppo-code"].env_defaults["Hopper"]["gamma"] != 0.99


def test_importing_the_registry_loads_no_torch_until_a_class_is_asked_for():
    import subprocess

    code = (
        "import sys; import paper_repro.algos as a, paper_repro.config, paper_repro.profiles; "
        "assert 'torch' not in sys.modules, 'torch at import'; "
        "cls = a.ALGORITHMS['ppo']; assert 'torch' in sys.modules; print(cls.__name__)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "PPO"


def test_register_refuses_a_taken_name_a_mismatched_config_and_a_bad_role():
    with pytest.raises(ValueError, match="'ppo' is already registered"):
        algos.register(algos.AlgorithmEntry("ppo", PPOConfig, "m:C", "PPO", "baseline"))
    with pytest.raises(ValueError, match="names 'ppo'"):
        algos.register(algos.AlgorithmEntry("other", PPOConfig, "m:C", "x", "baseline"))
    with pytest.raises(ValueError, match="role must be one of"):
        algos.register(algos.AlgorithmEntry(TOY, SharpPPOConfig, "m:C", "x", "judge"))
    with pytest.raises(ValueError, match="'module:Class'"):
        algos.register(algos.AlgorithmEntry(TOY, SharpPPOConfig, "m.C", "x", "baseline"))
    assert TOY not in algos.REGISTRY


def test_a_registered_toy_algorithm_trains_resolves_and_is_accepted_by_a_profile(
    toy_algorithm, tmp_path
):
    settings = {"steps_per_epoch": 300, "num_envs": 2, "hidden": "8"}
    # config: the toy's own field is known, a typo of it gets a hint, the JSON form round-trips
    cfg = make_config(TOY, {"env_id": POINT, "power": "0.5"})
    assert cfg.power == 0.5 and config_from_dict(dataclasses.asdict(cfg)).power == 0.5
    with pytest.raises(ValueError, match="did you mean 'power'"):
        make_config(TOY, {"powr": 1})
    # a profile takes it like any algorithm
    prof = parse_profile(
        {
            "name": "toy",
            "algos": [TOY, "ppo"],
            "envs": [POINT],
            "seeds": [0],
            "total_steps": 600,
            "overrides": {"steps_per_epoch": 300},
        }
    )
    assert [j.algo for j in prof.jobs()][:1] == [TOY]
    # it trains through the shared core: at power 1 it is PPO bit for bit, else it differs
    runs = {}
    for name, algo, extra in (
        ("toy0", TOY, {"power": 1.0}),
        ("ppo", "ppo", {}),
        ("toy1", TOY, {"power": 2.0}),
    ):
        train(algo, POINT, seed=3, total_steps=600, out=tmp_path / name,
              overrides={**settings, **extra}, progress_bar=False)  # fmt: skip
        runs[name] = runfolder.read_progress(tmp_path / name / runfolder.PROGRESS)
        assert read_json(tmp_path / name / runfolder.CONFIG)["algo"] == algo

    def column(rows, key):
        return np.array([r[key] for r in rows], dtype=float)

    for key in ("ret_mean", "loss_pi", "kl"):
        assert np.array_equal(column(runs["toy0"], key), column(runs["ppo"], key)), key
    # (loss_pi is the loss before the step, -mean of normalised advantages: 0 either way)
    assert not np.array_equal(column(runs["toy1"], "kl"), column(runs["ppo"], "kl"))


# The registered algorithms' names, compared as a dispatch (`algo == "cppo-code"`).
_NAMES = set(algos.REGISTRY)
# Where a name is a definition, not a dispatch: the registry and its configs; the claims (which
# rows a claim compares); the front door, which quotes named rows of the studies' claims.
_DEFINITIONS = {"algos/__init__.py", "algos/configs.py", "analysis/claims.py", "frontdoor.py"}


def _dispatches(tree: ast.AST) -> list[ast.Compare]:
    """The comparisons of ``tree`` against an algorithm name, directly or in a literal collection."""
    hits = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Compare):
            for c in node.comparators:
                items = c.elts if isinstance(c, ast.Tuple | ast.List | ast.Set) else [c]
                if any(isinstance(i, ast.Constant) and i.value in _NAMES for i in items):
                    hits.append(node)
                    break
    return hits


def test_no_module_dispatches_on_an_algorithm_name_outside_the_registry():
    offenders = []
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE).as_posix()
        if rel not in _DEFINITIONS:
            tree = ast.parse(path.read_text())
            offenders += [f"{rel}:{n.lineno}: {ast.unparse(n)}" for n in _dispatches(tree)]
    assert not offenders, "\n".join(offenders)


def test_the_dispatch_check_catches_a_comparison():
    tree = ast.parse(
        'if cfg.algo == "cppo-code":\n    pass\nok = algo in ("ppo", "x")\nno = a == "b"'
    )
    assert len(_dispatches(tree)) == 2


# -- config field names: one name per concept, older names still read ---------------------------
def test_older_field_names_are_read_as_todays_and_both_at_once_is_an_error():
    from paper_repro.config import RENAMED_FIELDS, config_differences

    cfg = make_config(
        "pg-cmdp-code", {"lam": 0.9, "lam_lr": 0.01, "lam_start": 0.2, "lam_max": 0.5}
    )
    assert (cfg.gae_lambda, cfg.lambda_lr, cfg.lambda_init, cfg.lambda_max) == (0.9, 0.01, 0.2, 0.5)
    with pytest.raises(ValueError, match="lam is the older name of gae_lambda"):
        make_config("ppo", {"lam": 0.9, "gae_lambda": 0.9})
    with pytest.raises(ValueError, match="lam_start is the older name of lambda_init"):
        make_config("cppo-code", {"lambda_init": 1.0, "lam_start": 1.0})
    # every old name is gone from the configs, every new one is a field of some config
    fields = {f.name for c in algos.CONFIGS.values() for f in dataclasses.fields(c)}
    assert not set(RENAMED_FIELDS) & fields and set(RENAMED_FIELDS.values()) <= fields
    # a config.json written before the rename: read as today's, and no difference on resume
    old = dataclasses.asdict(make_config("cppo-code", {"env_id": "Hopper-v5"}))
    old["hidden"] = list(old["hidden"])
    for before, now in (
        ("lam", "gae_lambda"),
        ("lam_lr", "lambda_lr"),
        ("lam_start", "lambda_init"),
    ):
        old[before] = old.pop(now)
    again = config_from_dict(old)
    assert again.gae_lambda == 0.97 and again.lambda_init == 0.5
    assert config_differences(old, again) == []
    assert config_differences({**old, "lam": 0.5}, again) == ["gae_lambda"]


def test_a_shipped_run_written_with_the_older_names_loads():
    shipped = sorted(Path(PACKAGE.parent, "results", "lite", "runs").glob("*/Hopper-v5/seed0"))
    assert shipped, "lite's shipped runs"
    for run in shipped:
        stored = read_json(run / runfolder.CONFIG)
        assert "lam" in stored  # written before the rename
        cfg = config_from_dict(stored)
        assert cfg.gae_lambda == stored["lam"]


# -- progress columns: the authors' nu is logged as nu; older files said eta ---------------------
def test_nu_is_read_from_eta_in_files_written_before_the_nu_column():
    old_rows = [{"epoch": 0, "eta": 12.5, "lam": 0.5}, {"epoch": 1, "eta": 13.0, "lam": 0.6}]
    mixed = [old_rows[0], {"epoch": 1, "eta": None, "nu": 14.0, "lam": 0.6}]  # resumed by today's
    assert [r["nu"] for r in runfolder.nu_from_eta(old_rows, "cppo-code")] == [12.5, 13.0]
    assert [r["nu"] for r in runfolder.nu_from_eta(mixed, "pg-cmdp-code")] == [12.5, 14.0]
    assert all(r["eta"] is None for r in runfolder.nu_from_eta(mixed, "cppo-code"))
    assert runfolder.nu_from_eta(old_rows, "cppo") == old_rows  # cppo's eta is eta
    assert set(algos.nu_loggers()) == {"cppo-code", "pg-cmdp-code"}


def test_a_shipped_cppo_code_run_reads_its_nu_where_the_analysis_asks():
    from paper_repro.analysis.results import read_run_progress

    run = PACKAGE.parent / "results" / "lite" / "runs" / "cppo-code" / "Hopper-v5" / "seed0"
    raw = runfolder.read_progress(run / runfolder.PROGRESS)
    assert "nu" not in raw[0] and raw[-1]["eta"] is not None  # written before the nu column
    frame = read_run_progress(run / runfolder.PROGRESS, None, "cppo-code")
    assert frame["nu"].tolist() == [r["eta"] for r in raw] and frame["eta"].isna().all()
    ppo = run.parent.parent.parent / "ppo" / "Hopper-v5" / "seed0"
    assert "nu" not in read_run_progress(ppo / runfolder.PROGRESS, None, "ppo")
