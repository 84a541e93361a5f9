"""Fault injection: a process killed (SIGKILL, its whole process group) at a file-write boundary
of ``train``, ``evaluate`` or a sweep, then run again, must end with exactly the files of an
uninterrupted run: byte for byte, up to wall times (which are not meant to be byte-stable).

The boundaries come from ``paper_repro.io.fault_point``: with ``PAPER_REPRO_FAULT=<log>`` (and
the arming variable that only these tests set) every
process appends one line per boundary (a temporary file created, written, renamed onto its
target; a checkpoint renamed; a sweep-log line appended), and with ``<log>:<n>`` the n-th
boundary kills the process group there. A first, uninterrupted run lists the boundaries; each
case kills at one of them. The exhaustive versions (every boundary) are marked slow; the fast
ones kill at a representative few, the final-save window of a training included.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from paper_repro.io import FAULT_ARM_ENV, FAULT_ARM_TOKEN, FAULT_ENV
from paper_repro.runfolder import TIMING_COLUMNS

TESTS = Path(__file__).resolve().parent
REPO = TESTS.parent

TRAIN = [
    "train", "--algo", "cppo-code", "--env", "Hopper-v5", "--seed", "3", "--total-steps", "1200",
    "--set", "steps_per_epoch=400", "--set", "num_envs=2", "--set", "max_ep_len=100",
    "--set", "hidden=8", "--set", "checkpoint_every=1", "--no-progress",
]  # fmt: skip
# Files that are not meant to be byte-stable or are not results: wall times, locks, logs.
UNSTABLE = {"checkpoint.safetensors", "checkpoint.next.safetensors", "sweep-log.jsonl"}


def run_cli(args: list[str], cwd: Path, fault: str | None) -> subprocess.CompletedProcess:
    """``python -m paper_repro.cli ARGS`` in its own session (so a kill of its process group
    hits it and its workers, never pytest)."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(TESTS), str(REPO)])}
    env.pop(FAULT_ENV, None)
    env.pop(FAULT_ARM_ENV, None)
    if fault is not None:
        env[FAULT_ENV] = fault
        env[FAULT_ARM_ENV] = FAULT_ARM_TOKEN  # the hook fires only when the suite arms it
    return subprocess.run(
        [sys.executable, "-m", "paper_repro.cli", *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
        start_new_session=True,
    )


def stable_files(folder: Path) -> dict[str, object]:
    """Every file under ``folder`` by relative path, as the bytes that must match (progress
    files without their wall-time columns, the manifest without its stage durations)."""
    out: dict[str, object] = {}
    for p in sorted(folder.rglob("*")):
        if not p.is_file() or p.name in UNSTABLE or p.name.endswith(".lock"):
            continue
        rel = str(p.relative_to(folder))
        if p.name == "progress.csv":
            lines = p.read_text().splitlines()
            head = lines[0].split(",")
            keep = [i for i, c in enumerate(head) if c not in TIMING_COLUMNS]
            out[rel] = [[row.split(",")[i] for i in keep] for row in lines]
        elif p.suffix == ".json":
            d = json.loads(p.read_text())
            for job in d.get("jobs", []):  # the manifest's stage timings
                job.pop("train_seconds", None)
                job.pop("eval_seconds", None)
            out[rel] = d
        else:
            out[rel] = p.read_bytes()
    return out


def boundaries(args: list[str], cwd: Path) -> list[str]:
    log = cwd / "boundaries.log"
    res = run_cli(args, cwd, str(log))
    assert res.returncode == 0, res.stderr
    return log.read_text().splitlines()


def kill_then_resume(args: list[str], resume: list[str], cwd: Path, n: int) -> None:
    """Kill the command at boundary n, check it died there, then run ``resume`` to the end."""
    log = cwd / "kill.log"
    res = run_cli(args, cwd, f"{log}:{n}")
    assert res.returncode == -signal.SIGKILL, (n, res.returncode, res.stderr[-2000:])
    assert len(log.read_text().splitlines()) == n
    again = run_cli(resume, cwd, None)
    assert again.returncode == 0, (n, again.stderr[-2000:])


def check_case(tmp_path: Path, make: str, args, resume, n: int, reference: dict) -> None:
    case = tmp_path / f"case{n}"
    case.mkdir()
    kill_then_resume(args, resume, case, n)
    got = stable_files(case / make)
    assert set(got) == set(reference), (n, sorted(set(got) ^ set(reference)))
    for rel in reference:
        assert got[rel] == reference[rel], (n, rel)
    assert not list((case / make).rglob(".*.tmp")), n  # no temporary file left behind


def reference_run(tmp_path: Path, args: list[str], make: str) -> tuple[list[str], dict]:
    ref = tmp_path / "reference"
    ref.mkdir()
    labels = boundaries(args, ref)
    return labels, stable_files(ref / make)


def pick(labels: list[str], wanted: list[str]) -> list[int]:
    """1-based indices: the last occurrence of each wanted label (the run's end is where the
    final-save window is)."""
    out = []
    for w in wanted:
        hits = [i + 1 for i, lab in enumerate(labels) if lab == w]
        assert hits, (w, labels)
        out.append(hits[-1])
    return out


# -- train --------------------------------------------------------------------------------------
def _train_cases(tmp_path: Path) -> tuple[list[str], list[str], list[str], dict]:
    args = [*TRAIN, "--out", "run"]
    labels, reference = reference_run(tmp_path, args, "run")
    assert {"renamed checkpoint.safetensors", "tmp policy_final.safetensors"} <= set(labels)
    return labels, args, [*args, "--resume"], reference


def test_train_killed_at_a_write_boundary_resumes_to_the_uninterrupted_run(tmp_path):
    labels, args, resume, reference = _train_cases(tmp_path)
    # The final-save window (after the last checkpoint, before and between the final files),
    # and a progress write in the middle of the run.
    cases = pick(labels, ["renamed checkpoint.safetensors", "tmp done.json"])
    cases.append(labels.index("written progress.csv") + 1)
    for n in cases:
        check_case(tmp_path, "run", args, resume, n, reference)


@pytest.mark.slow
def test_train_killed_at_every_write_boundary_resumes_to_the_uninterrupted_run(tmp_path):
    labels, args, resume, reference = _train_cases(tmp_path)
    for n in range(1, len(labels) + 1):
        check_case(tmp_path, "run", args, resume, n, reference)


# -- evaluate -----------------------------------------------------------------------------------
def _evaluate_cases(tmp_path: Path) -> tuple[list[str], list[str], dict]:
    shared = tmp_path / "shared"
    shared.mkdir()
    res = run_cli([*TRAIN, "--out", str(shared / "run")], tmp_path, None)
    assert res.returncode == 0, res.stderr
    args = [
        "evaluate", str(shared / "run"), "--disturbance", "mass", "--levels", "0.5", "1.0", "1.5",
        "--episodes", "2", "--out", "eval/mass.csv", "--no-progress",
    ]  # fmt: skip
    labels, reference = reference_run(tmp_path, args, "eval")
    assert labels.count("renamed mass.csv") == 3  # one rewrite per finished row
    return labels, args, reference


def test_evaluate_killed_at_a_write_boundary_resumes_to_the_uninterrupted_table(tmp_path):
    labels, args, reference = _evaluate_cases(tmp_path)
    for n in pick(labels, ["written mass.csv"]):
        check_case(tmp_path, "eval", args, args, n, reference)


@pytest.mark.slow
def test_evaluate_killed_at_every_write_boundary_resumes_to_the_uninterrupted_table(tmp_path):
    labels, args, reference = _evaluate_cases(tmp_path)
    for n in range(1, len(labels) + 1):
        check_case(tmp_path, "eval", args, args, n, reference)


# -- a sweep ------------------------------------------------------------------------------------
SWEEP_PROFILE = """
algos = ["ppo"]
envs = ["Hopper-v5"]
seeds = [0]
total_steps = 800
[overrides]
steps_per_epoch = 400
num_envs = 2
max_ep_len = 100
hidden = [8]
checkpoint_every = 1
[evaluate]
episodes = 2
[evaluate.none]
[evaluate.noise]
levels = [0.0, 0.3]
[risk]
episodes = 2
"""


def _sweep_cases(tmp_path: Path) -> tuple[list[str], list[str], dict]:
    (tmp_path / "faults.toml").write_text(SWEEP_PROFILE)
    args = ["sweep", "--profile", str(tmp_path / "faults.toml"), "--results", "res"]
    args += ["--jobs", "1", "--no-progress"]
    labels, reference = reference_run(tmp_path, args, "res")
    return labels, args, reference


def test_sweep_killed_at_a_write_boundary_resumes_to_the_uninterrupted_results(tmp_path):
    labels, args, reference = _sweep_cases(tmp_path)
    # The last checkpoint of the training (the final-save window), and a per-run table of the
    # evaluation.
    cases = pick(labels, ["renamed checkpoint.safetensors", "written noise.final.csv"])
    for n in cases:
        check_case(tmp_path, "res", args, args, n, reference)


@pytest.mark.slow
def test_sweep_killed_at_every_write_boundary_resumes_to_the_uninterrupted_results(tmp_path):
    labels, args, reference = _sweep_cases(tmp_path)
    for n in range(1, len(labels) + 1):
        check_case(tmp_path, "res", args, args, n, reference)


# -- the probe's other rows, one by one ----------------------------------------------------------
TINY = {"steps_per_epoch": 400, "num_envs": 2, "max_ep_len": 100, "hidden": "8"}


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory) -> Path:
    from paper_repro.train import train

    out = tmp_path_factory.mktemp("finished") / "run"
    train("ppo", env_id="Hopper-v5", seed=0, total_steps=800, out=out, overrides=TINY,
          progress_bar=False)  # fmt: skip
    return out


def test_a_second_writer_of_one_table_fails_at_once_saying_who_holds_it(finished_run, tmp_path):
    from paper_repro.evaluate import evaluate_runs, policy_risk_stats
    from paper_repro.io import exclusive_lock

    out = tmp_path / "mass.csv"
    with exclusive_lock(tmp_path / ".mass.csv.lock", "a test"):
        with pytest.raises(
            RuntimeError, match=r"mass.csv is in use by another evaluate or risk run \(pid \d+"
        ):
            evaluate_runs([finished_run], "mass", levels=[1.0], episodes=1, out=out)
        with pytest.raises(RuntimeError, match="in use"):
            policy_risk_stats([finished_run], episodes=1, out=out)
    assert not out.exists()
    evaluate_runs([finished_run], "mass", levels=[1.0], episodes=1, out=out, progress=False)
    assert len(pd.read_csv(out)) == 1


def test_a_second_training_of_one_folder_fails_at_once(tmp_path):
    from paper_repro.io import exclusive_lock
    from paper_repro.runfolder import TRAIN_LOCK
    from paper_repro.train import train

    out = tmp_path / "run"
    with exclusive_lock(out / TRAIN_LOCK, "another training"):
        with pytest.raises(RuntimeError, match="in use by another training"):
            train("ppo", env_id="Hopper-v5", seed=1, total_steps=400, out=out, overrides=TINY,
                  progress_bar=False)  # fmt: skip
    assert not (out / "config.json").exists()


def test_risk_out_merges_rows_of_several_calls(finished_run, tmp_path):
    from paper_repro.evaluate import policy_risk_stats
    from paper_repro.train import train

    other = tmp_path / "other"
    train("ppo", env_id="Hopper-v5", seed=1, total_steps=400, out=other, overrides=TINY,
          progress_bar=False)  # fmt: skip
    out = tmp_path / "risk.csv"
    policy_risk_stats([finished_run], episodes=2, out=out, progress=False)
    first = pd.read_csv(out)
    policy_risk_stats([other], episodes=2, out=out, progress=False)
    both = pd.read_csv(out)
    assert len(both) == 2 and both.iloc[0].equals(first.iloc[0])
    policy_risk_stats([other], episodes=2, out=out, progress=False)  # the same again: replaced
    assert pd.read_csv(out).equals(both)


def test_run_dir_is_relative_to_the_table_so_a_rerun_from_elsewhere_resumes(
    finished_run, tmp_path, monkeypatch
):
    from paper_repro.evaluate import evaluate_runs

    out = tmp_path / "t" / "mass.csv"
    monkeypatch.chdir(tmp_path)
    evaluate_runs([finished_run], "mass", levels=[0.8, 1.0], episodes=1, out=out, progress=False)
    before = out.read_bytes()
    elsewhere = tmp_path / "deep" / "er"
    elsewhere.mkdir(parents=True)
    monkeypatch.chdir(elsewhere)
    calls = []
    import paper_repro.evaluate as ev

    real = ev.run_episodes
    monkeypatch.setattr(ev, "run_episodes", lambda *a, **k: calls.append(1) or real(*a, **k))
    evaluate_runs([finished_run], "mass", levels=[0.8, 1.0], episodes=1, out=out, progress=False)
    assert calls == [] and out.read_bytes() == before  # 2 rows, none redone
    assert pd.read_csv(out)["run_dir"].iloc[0] == os.path.relpath(finished_run, out.parent)


def test_a_cut_progress_file_is_rebuilt_or_refused_on_resume_and_named_in_the_tables(tmp_path):
    from paper_repro.analysis.results import load_best
    from paper_repro.io import CorruptFile
    from paper_repro.runfolder import read_progress
    from paper_repro.train import train

    kw = dict(env_id="Hopper-v5", seed=2, total_steps=2000, overrides={**TINY, "checkpoint_every": 2},
              progress_bar=False)  # fmt: skip
    full = tmp_path / "full"
    train("ppo", out=full, **kw)
    # Killed after epoch 3 (checkpoint at 2), with the progress file then cut mid-row: the rows
    # past the checkpoint are trained again, so the file is rebuilt.
    cut = tmp_path / "cut"
    train("ppo", out=cut, stop_after_epochs=3, **kw)
    text = (cut / "progress.csv").read_text()
    (cut / "progress.csv").write_text(text[: len(text) - 25])
    train("ppo", out=cut, resume=True, **kw)
    strip = lambda rows: [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows]  # noqa: E731
    assert strip(read_progress(cut / "progress.csv", 5)) == strip(
        read_progress(full / "progress.csv")
    )
    # Rows before the checkpoint lost: refused, naming the file.
    lost = tmp_path / "lost"
    train("ppo", out=lost, stop_after_epochs=3, **kw)
    lines = (lost / "progress.csv").read_text().splitlines(keepends=True)
    (lost / "progress.csv").write_text("".join(lines[:2]))
    with pytest.raises(CorruptFile, match="progress.csv.*1 valid epoch rows.*epoch 2"):
        train("ppo", out=lost, resume=True, **kw)
    # A finished run's progress file cut: the tables refuse it instead of changing numbers.
    res = tmp_path / "res" / "runs" / "ppo" / "Hopper-v5"
    res.mkdir(parents=True)
    os.rename(full, res / "seed2")
    assert len(load_best(tmp_path / "res")) == 1
    p = res / "seed2" / "progress.csv"
    p.write_text("".join(p.read_text().splitlines(keepends=True)[:-1]))  # the last row gone
    with pytest.raises(CorruptFile, match="4 epoch rows, but the finished run trained 5"):
        load_best(tmp_path / "res")


def test_corrupt_json_and_safetensors_are_named_with_what_to_do(finished_run, tmp_path, capsys):
    import shutil

    from paper_repro.analysis.results import list_runs
    from paper_repro.cli import main

    res = tmp_path / "res" / "runs" / "ppo" / "Hopper-v5"
    res.mkdir(parents=True)
    run = res / "seed0"
    shutil.copytree(finished_run, run)
    cfg = run / "config.json"
    cfg.write_text(cfg.read_text()[:40])
    with pytest.raises(ValueError, match=r"config.json: not valid JSON .*delete the run folder"):
        list_runs(tmp_path / "res")
    # A damaged checkpoint on resume: one line naming it, never a traceback.
    ck = tmp_path / "ck"
    args = [*TRAIN, "--out", str(ck)]
    assert main(args) == 0
    (ck / "done.json").unlink()
    data = (ck / "checkpoint.safetensors").read_bytes()
    (ck / "checkpoint.safetensors").write_bytes(data[: len(data) // 2])
    capsys.readouterr()
    assert main([*args, "--resume"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "checkpoint.safetensors: not a readable checkpoint" in err[0]
    assert "delete it and train again" in err[0] and "Traceback" not in err[0]
    # A damaged policy file is named when it is evaluated.
    pol = run / "policy_final.safetensors"
    pol.write_bytes(pol.read_bytes()[:100])
    cfg.write_text((finished_run / "config.json").read_text())
    assert (
        main(["evaluate", str(run), "--disturbance", "none", "--out", str(tmp_path / "x.csv")]) == 2
    )
    assert "policy_final.safetensors: not a readable safetensors file" in capsys.readouterr().err


def test_divergence_messages_and_non_finite_multipliers(tmp_path):
    import math

    import torch

    from paper_repro.config import make_config
    from paper_repro.envs import env_spec, make_env
    from paper_repro.train import TrainingDiverged, _check_finite, build_algorithm

    cfg = make_config("cppo", {"env_id": "Hopper-v5", "hidden": "8"})
    env = make_env("Hopper-v5")
    algo = build_algorithm(cfg, env_spec(env))
    env.close()
    for bad in ({"eta": -math.inf}, {"lam": math.nan}, {"loss_pi": math.inf}):
        with pytest.raises(TrainingDiverged, match="No checkpoint was written yet"):
            _check_finite({"loss_v": 1.0, **bad}, algo, 0, tmp_path)
    (tmp_path / "checkpoint.safetensors").write_bytes(b"x")
    with pytest.raises(TrainingDiverged, match="The last good checkpoint is kept"):
        _check_finite({"eta": math.inf}, algo, 3, tmp_path)
    _check_finite({"eta": 1.0, "lam": 0.0, "loss_pi": 0.1}, algo, 3, tmp_path)  # finite: fine
    with torch.no_grad():
        next(algo.actor.parameters())[0] = math.nan
    with pytest.raises(TrainingDiverged, match="network parameters"):
        _check_finite({}, algo, 3, tmp_path)


def test_cli_errors_are_one_line_and_debug_shows_the_traceback(tmp_path, capsys, monkeypatch):
    import errno

    from paper_repro import io
    from paper_repro.cli import main

    base = ["train", "--algo", "cppo", "--env", "Hopper-v5", "--no-progress"]
    # Too few steps for a complete trajectory: the CVaR terms cannot be computed.
    args = [*base, "--out", str(tmp_path / "a"), "--total-steps", "8"]
    args += ["--set", "steps_per_epoch=4", "--set", "num_envs=4"]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no complete trajectory" in err[0] and "--debug" in err[0]
    with pytest.raises(RuntimeError, match="no complete trajectory"):
        main(["--debug", *args[:-4], "--out", str(tmp_path / "b"), *args[-4:]])
    # total_steps that is not a whole number of epochs: one warning line, then whole epochs.
    args = [*base, "--out", str(tmp_path / "c"), "--total-steps", "100"]
    args += ["--set", "steps_per_epoch=400", "--set", "num_envs=2", "--set", "hidden=8"]
    from paper_repro.train import PartialEpochWarning

    with pytest.warns(PartialEpochWarning, match=r"total_steps \(100\) is not a multiple of "
                      r"steps_per_epoch \(400\).*trains 1 epoch\(s\) = 400 steps"):  # fmt: skip
        assert main(args) == 0

    # A full disk (or a read-only folder): what failed, where, and what to do.
    def full(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device", str(tmp_path / "d" / "config.json"))

    monkeypatch.setattr(io, "atomic_write", full)
    monkeypatch.setattr("paper_repro.train.write_json_atomic", lambda *a, **k: full())
    assert main([*base, "--out", str(tmp_path / "d"), "--total-steps", "400", "--set",
                 "steps_per_epoch=400"]) == 2  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "config.json" in err[0] and "the disk is full" in err[0]


def test_a_cut_per_run_table_or_cache_is_evaluated_again_never_merged(tmp_path):
    from paper_repro.profiles import load_profile
    from paper_repro.sweep import sweep

    (tmp_path / "faults.toml").write_text(SWEEP_PROFILE)
    prof = load_profile(tmp_path / "faults.toml")
    res = tmp_path / "res"
    assert sweep(prof, results=res, progress=False).ok
    merged = (res / "eval" / "noise.csv").read_bytes()
    ev = res / "runs" / "ppo" / "Hopper-v5" / "seed0" / "eval"
    table = ev / "noise.final.csv"
    table.write_text(table.read_text()[:-30])  # cut inside its last row
    cache = ev / "cache" / "noise.final.csv"
    cache.write_text(cache.read_text()[:-30])
    messages: list[str] = []
    again = sweep(prof, results=res, progress=False, log=messages.append)
    assert again.ok and again.ran["ppo/Hopper-v5/seed0"] == ["eval"]
    assert any("noise.final.csv: its last line is cut off" in m for m in messages), messages
    assert any("a corrupt cache was started again" in m for m in messages), messages
    assert (res / "eval" / "noise.csv").read_bytes() == merged
    assert pd.read_csv(res / "eval" / "noise.csv")["seed"].dtype.kind == "i"


def _children(pid: int) -> list[int]:
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def test_the_workers_of_a_hard_killed_sweep_exit_and_hold_the_folder_until_they_do(tmp_path):
    import fcntl
    import time

    long = SWEEP_PROFILE.replace("total_steps = 800", "total_steps = 400_000")
    (tmp_path / "long.toml").write_text(long)
    args = [sys.executable, "-m", "paper_repro.cli", "sweep", "--profile", "long.toml",
            "--results", "res", "--jobs", "1", "--no-progress"]  # fmt: skip
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(TESTS), str(REPO)])}
    sweep_proc = subprocess.Popen(args, cwd=tmp_path, env=env, start_new_session=True,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    progress = tmp_path / "res" / "runs" / "ppo" / "Hopper-v5" / "seed0" / "progress.csv"
    try:
        deadline = time.monotonic() + 120
        while not progress.exists():
            assert time.monotonic() < deadline and sweep_proc.poll() is None
            time.sleep(0.2)
        workers = [p for p in _children(sweep_proc.pid) if _alive(p)]
        assert workers
        lock = open(tmp_path / "res" / ".sweep-workers.lock", "a+")  # noqa: SIM115
        with pytest.raises(BlockingIOError):  # held by the living workers
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        os.kill(sweep_proc.pid, signal.SIGKILL)  # the parent only, as `kill -9 <pid>`
        sweep_proc.wait()
        deadline = time.monotonic() + 15
        while any(_alive(p) for p in workers):
            assert time.monotonic() < deadline, "an orphaned worker goes on running"
            time.sleep(0.2)
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)  # free once they are gone
        lock.close()
    finally:
        if sweep_proc.poll() is None:
            os.killpg(sweep_proc.pid, signal.SIGKILL)
