"""Faults, second pass: one test per defect a user's fault probes found (each failed before its
fix): non-finite config values, the fault hook outside the test suite, ..."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
from test_faults import SWEEP_PROFILE

from paper_repro.io import FAULT_ARM_ENV, FAULT_ENV

TESTS = Path(__file__).resolve().parent
REPO = TESTS.parent
TINY = ["--set", "steps_per_epoch=400", "--set", "num_envs=2", "--set", "max_ep_len=100",
        "--set", "hidden=8"]  # fmt: skip


def cli(
    args: list[str], cwd: Path, env: dict[str, str] | None = None
) -> subprocess.CompletedProcess:
    base = {k: v for k, v in os.environ.items() if k not in (FAULT_ENV, FAULT_ARM_ENV)}
    base["PYTHONPATH"] = os.pathsep.join([str(TESTS), str(REPO)])
    return subprocess.run(
        [sys.executable, "-m", "paper_repro.cli", *args], cwd=cwd, env={**base, **(env or {})},
        capture_output=True, text=True, timeout=600, start_new_session=True,
    )  # fmt: skip


@pytest.mark.parametrize("value", ["nan", "inf", "-inf"])
def test_a_non_finite_config_value_is_refused_before_training(value, tmp_path):
    from paper_repro.config import make_config

    with pytest.raises(ValueError, match=r"^target_kl must be finite; got"):
        make_config("ppo", {"target_kl": value})
    with pytest.raises(ValueError, match=r"^gamma must be finite"):
        make_config("cppo", {"gamma": float(value)})
    out = tmp_path / "run"
    res = cli(["train", "--algo", "ppo", "--total-steps", "400", "--out", str(out), *TINY,
               "--set", f"target_kl={value}", "--no-progress"], tmp_path)  # fmt: skip
    assert res.returncode == 2 and "target_kl must be finite" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1 and not out.exists()  # nothing stranded


def test_a_non_finite_profile_override_is_refused_naming_the_variant(tmp_path):
    from paper_repro.profiles import parse_profile

    prof = {
        "algos": ["ppo", "fast"], "envs": ["Hopper-v5"], "seeds": [0], "total_steps": 800,
        "variants": {"fast": {"algo": "ppo", "overrides": {"pi_lr": math.nan}}},
    }  # fmt: skip
    with pytest.raises(ValueError, match=r"^variants.fast: pi_lr must be finite; got nan"):
        parse_profile(prof)
    with pytest.raises(ValueError, match=r"overrides for ppo on Hopper-v5: vf_lr must be finite"):
        parse_profile({**prof, "algos": ["ppo"], "variants": {}, "overrides": {"vf_lr": math.inf}})


@pytest.mark.parametrize("spec", ["1", "log:4"])
def test_the_fault_hook_does_nothing_unless_the_test_suite_arms_it(spec, tmp_path):
    """PAPER_REPRO_FAULT=1 once wrote a file named "1" into the working directory, and =log:4
    SIGKILLed the caller's process group. Unarmed, a run finishes and says the variable is
    ignored; no log is written."""
    out = tmp_path / "run"
    res = cli(["train", "--algo", "ppo", "--total-steps", "800", "--out", str(out), *TINY,
               "--set", "checkpoint_every=1", "--no-progress"], tmp_path, {FAULT_ENV: spec})  # fmt: skip
    assert res.returncode == 0, res.stderr
    assert (out / "done.json").is_file()
    assert not (tmp_path / spec.partition(":")[0]).exists()
    assert f"{FAULT_ENV} is set but not armed" in res.stderr
    assert res.stderr.count("not armed") == 1  # said once, not at every boundary


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    from paper_repro.train import train

    out = tmp_path_factory.mktemp("tiny") / "runA"
    train("ppo", env_id="Hopper-v5", seed=0, total_steps=800, out=out, progress_bar=False,
          overrides={"steps_per_epoch": 400, "num_envs": 2, "max_ep_len": 50, "hidden": "8"})  # fmt: skip
    return out


def test_two_paths_to_one_run_are_one_run_in_a_table(tiny_run, tmp_path):
    """``../runA`` and a symbolic link to its folder once gave a table 2 rows per level."""
    import pandas as pd

    from paper_repro.evaluate import evaluate_runs

    link = tmp_path / "p3link"
    link.symlink_to(tiny_run.parent, target_is_directory=True)
    out = tmp_path / "tables" / "noise.csv"
    for path in (tiny_run, link / "runA"):
        evaluate_runs([path], "noise", levels=[0.0, 0.1], episodes=1, out=out, progress=False)
    table = pd.read_csv(out)
    assert len(table) == 2 and sorted(table["level"]) == [0.0, 0.1]


# The fault tests' tiny profile, with two runs (one to damage, one to stay sound).
SWEPT = SWEEP_PROFILE.replace("seeds = [0]", "seeds = [0, 1]")
assert "seeds = [0, 1]" in SWEPT


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    """A finished sweep of two tiny runs, evaluated; each test damages a copy of it."""
    from paper_repro.sweep import sweep

    root = tmp_path_factory.mktemp("swept")
    (root / "p.toml").write_text(SWEPT)
    assert sweep(root / "p.toml", results=root / "res", progress=False).ok
    return root


def copy_of(swept: Path, tmp_path: Path) -> Path:
    import shutil

    shutil.copytree(swept, tmp_path / "c")
    return tmp_path / "c"


@pytest.mark.parametrize("cut", ["a whole line", "inside the last value"])
def test_a_cut_merged_table_is_refused_by_every_reader(swept, tmp_path, cut):
    """A merged table cut at a line boundary once changed a figure's n silently (2 runs became
    1), and one cut inside its last value passed too: every reader now checks it."""
    from paper_repro.analysis import results as R
    from paper_repro.io import CorruptFile

    res = copy_of(swept, tmp_path) / "res"
    for name in ("eval/noise.csv", "risk.csv"):
        path = res / name
        text = path.read_text()
        lines = text.splitlines(keepends=True)
        path.write_text("".join(lines[:-1]) if cut == "a whole line" else text[:-4] + "\n")
    with pytest.raises(CorruptFile, match=r"noise.csv: .*rebuild it with `paper-repro sweep"):
        R.load_eval(res, "noise")
    with pytest.raises(CorruptFile, match=r"risk.csv: .*rebuild it with `paper-repro sweep"):
        R.load_risk(res)
    assert len(R.load_eval(res, "none")) == 2  # an intact table still reads


@pytest.mark.parametrize(
    "damage", ["progress.csv:empty", "progress.csv:cut", "config.json:empty", "done.json:empty",
               "policy_final.safetensors:garbage"],
)  # fmt: skip
def test_a_sweep_names_a_damaged_file_of_a_finished_run_and_exits_1(swept, tmp_path, damage):
    """Sweeps once said "evaluated", rc 0, over a finished run whose files were damaged."""
    from paper_repro.sweep import sweep

    root = copy_of(swept, tmp_path)
    name, how = damage.split(":")
    target = root / "res" / "runs" / "ppo" / "Hopper-v5" / "seed1" / name
    if how == "gone":
        target.unlink()
    elif how == "cut":
        target.write_text(target.read_text().splitlines()[0] + "\n")
    else:
        target.write_bytes(b"" if how == "empty" else b"not a safetensors file")
    said: list[str] = []
    out = sweep(root / "p.toml", results=root / "res", progress=False, log=said.append)
    assert not out.ok and out.failed == ["ppo/Hopper-v5/seed1"]
    lines = [m for m in said if m.startswith("FAILED")]
    assert len(lines) == 1 and name in lines[0] and "\n" not in lines[0]


def test_an_empty_progress_file_is_named_by_the_analysis(swept, tmp_path):
    from paper_repro.analysis import results as R
    from paper_repro.io import CorruptFile

    res = copy_of(swept, tmp_path) / "res"
    (res / "runs" / "ppo" / "Hopper-v5" / "seed0" / "progress.csv").write_text("")
    with pytest.raises(CorruptFile, match=r"seed0/progress.csv: empty; restore it"):
        R.load_best(res)


def test_a_full_disk_names_the_file_it_was_writing(tmp_path):
    import errno

    from paper_repro.io import atomic_write

    def fill(tmp: Path) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")  # as write() raises it: no file

    with pytest.raises(OSError, match=r"No space left on device \(writing .*table.csv\)") as err:
        atomic_write(tmp_path / "table.csv", fill)
    assert err.value.filename == str(tmp_path / "table.csv")
    assert not list(tmp_path.iterdir())  # no temporary file left behind


def test_an_evaluation_row_is_never_kept_for_a_folder_that_holds_another_run(tmp_path):
    """`evaluate --out` once matched a row by the run's path alone: a folder retrained as
    another algorithm kept its old row (14.58 for ppo, where a fresh evaluation gave 22.72), and
    a `best` row of an unfinished run survived the run's finishing. Rows now carry what they
    were computed from, and a row whose folder holds other files is recomputed."""
    import shutil

    import pandas as pd

    from paper_repro.evaluate import IDENTITY_COLUMNS, evaluate_runs, run_identity
    from paper_repro.train import train

    small = {"steps_per_epoch": 400, "num_envs": 2, "max_ep_len": 50, "hidden": "8"}
    run, out = tmp_path / "run", tmp_path / "t" / "none.csv"
    train("ppo", env_id="Hopper-v5", seed=0, total_steps=800, out=run, progress_bar=False,
          overrides=small)  # fmt: skip
    first = evaluate_runs([run], "none", episodes=2, out=out, progress=False)
    assert (first[list(IDENTITY_COLUMNS)].iloc[0].to_dict()) == run_identity(run)
    # The folder retrained as another algorithm: its row is recomputed and the old one dropped.
    shutil.rmtree(run)
    train("cppo-code", env_id="Hopper-v5", seed=0, total_steps=800, out=run, progress_bar=False,
          overrides=small)  # fmt: skip
    again = evaluate_runs([run], "none", episodes=2, out=out, progress=False)
    table = pd.read_csv(out)
    assert len(table) == 1 and table["algo"].item() == "cppo-code"
    fresh = evaluate_runs([run], "none", episodes=2, progress=False)  # no table: computed
    assert again["ret_mean"].item() == fresh["ret_mean"].item()
    # A best policy evaluated before the run finished, then the run trained on.
    part = tmp_path / "part"
    train("ppo", env_id="Hopper-v5", seed=1, total_steps=2000, out=part, progress_bar=False,
          overrides={**small, "checkpoint_every": 1}, stop_after_epochs=2)  # fmt: skip
    early = evaluate_runs([part], "none", episodes=2, policy="best", out=out, progress=False)
    train("ppo", env_id="Hopper-v5", seed=1, total_steps=2000, out=part, progress_bar=False,
          overrides={**small, "checkpoint_every": 1}, resume=True)  # fmt: skip
    late = evaluate_runs([part], "none", episodes=2, policy="best", out=out, progress=False)
    ident = run_identity(part, "best")
    assert late[list(IDENTITY_COLUMNS)].iloc[0].to_dict() == ident
    assert ident["policy_sha256"] != early["policy_sha256"].item()  # the best policy moved on
    assert ident["policy_steps"] > early["policy_steps"].item()
    rows = pd.read_csv(out)
    best = rows[rows["policy"] == "best"]
    assert len(best) == 1 and best["policy_sha256"].item() == ident["policy_sha256"]
    assert best["ret_mean"].item() == late["ret_mean"].item() != early["ret_mean"].item()


def test_a_finished_run_folder_keeps_no_lock_file(tmp_path):
    from paper_repro.runfolder import TRAIN_LOCK
    from paper_repro.train import train

    small = {"steps_per_epoch": 400, "num_envs": 2, "max_ep_len": 50, "hidden": "8"}
    out = tmp_path / "run"
    train("ppo", env_id="Hopper-v5", seed=0, total_steps=1200, out=out, progress_bar=False,
          overrides={**small, "checkpoint_every": 1}, stop_after_epochs=1)  # fmt: skip
    assert not (out / "done.json").exists()  # unfinished: the folder may still be resumed
    train("ppo", env_id="Hopper-v5", seed=0, total_steps=1200, out=out, progress_bar=False,
          overrides={**small, "checkpoint_every": 1}, resume=True)  # fmt: skip
    assert (out / "done.json").is_file() and not (out / TRAIN_LOCK).exists()
