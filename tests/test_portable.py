"""Tracked results are portable and stable: a results folder copied elsewhere gives the same
tables and figures, holds no absolute path, and regenerating it changes no file."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import pandas as pd
import pytest
from test_sweep import tiny_profile, write_profile

from paper_repro.io import atomic_write, portable_path, read_table, write_table_atomic
from paper_repro.notebooks import REPO, notebook_runs, run_notebook
from paper_repro.sweep import LOG_NAME, make_portable, sweep

UNTRACKED = (LOG_NAME, ".sweep.lock", "checkpoint.safetensors")
FIGURE_NOTEBOOKS = ["table1_best_returns", "fig3_observation_noise"]


def snapshot(folder: Path) -> dict[str, tuple[bytes, int]]:
    """Every file under ``folder`` except the untracked ones: relative path -> (bytes, mtime)."""
    return {
        portable_path(p, folder): (p.read_bytes(), p.stat().st_mtime_ns)
        for p in sorted(folder.rglob("*"))
        if p.is_file()
        and p.name not in UNTRACKED
        and "cache" not in p.parts
        and not p.name.endswith(".lock")  # locks held while writing (untracked, .gitignore)
    }


def contents(snap: dict[str, tuple[bytes, int]]) -> dict[str, bytes]:
    return {k: v[0] for k, v in snap.items()}


def make_figures(project: Path) -> None:
    for run in notebook_runs(FIGURE_NOTEBOOKS):
        run_notebook(
            run.path,
            {
                "figures_dir": str(project / "figures"),
                "quick": True,
                "profile": "tiny",
                "results_dir": str(project / "results"),
                **run.parameters,
            },
            out_dir=project / "build",
            name=run.name,
        )


@pytest.fixture(scope="module")
def two_places(tmp_path_factory):
    """A tiny profile swept in one place, and the results folder copied to a deeper other place."""
    base = tmp_path_factory.mktemp("portable")
    first = base / "checkout-a"
    (first / "profiles").mkdir(parents=True)
    write_profile(first / "profiles", tiny_profile(algos=["ppo"]))
    outcome = sweep(first / "profiles" / "tiny.toml", results=first / "results", progress=False)
    assert outcome.ok, outcome.manifest
    second = base / "elsewhere" / "deeper" / "checkout-b"
    second.mkdir(parents=True)
    for part in ("profiles", "results"):  # what a clone holds
        shutil.copytree(first / part, second / part)
    return first, second


CLOCK_TIME = re.compile(r"\d{4}-\d\d-\d\dT\d\d:\d\d")


def test_no_tracked_file_holds_an_absolute_path_or_a_clock_time(two_places):
    first, _ = two_places
    for rel, (data, _) in snapshot(first / "results").items():
        if rel.endswith((".csv", ".json")):
            assert str(first) not in data.decode(), rel
            assert "/tmp" not in data.decode(), rel
            assert not CLOCK_TIME.search(data.decode()), rel


def test_the_shipped_results_and_benchmarks_hold_no_clock_time():
    """What a clone holds (the results folders' JSON records, the benchmark results) never
    changes with the hour it was made at."""
    tracked = [
        p
        for folder in (REPO / "results", REPO / "benchmarks" / "results")
        for p in sorted(folder.rglob("*.json"))
        if "cache" not in p.parts and p.name not in UNTRACKED
    ]
    assert len(tracked) > 400  # the lite grid alone has 200 runs
    stamped = [portable_path(p, REPO) for p in tracked if CLOCK_TIME.search(p.read_text())]
    assert not stamped, f"{len(stamped)} files hold a clock time, e.g. {stamped[:3]}"


def test_a_copied_results_folder_gives_the_same_tables_and_figures(two_places):
    first, second = two_places
    again = sweep(second / "profiles" / "tiny.toml", results=second / "results", progress=False)
    assert again.ok and all(r == [] for r in again.ran.values())
    make_figures(first)
    make_figures(second)
    a, b = snapshot(first / "results"), snapshot(second / "results")
    assert contents(a) == contents(b)
    fa, fb = snapshot(first / "figures"), snapshot(second / "figures")
    for name in FIGURE_NOTEBOOKS:
        assert {f"{name}.{e}" for e in ("png", "pdf", "csv")} | {f"{name}_summary.json"} <= set(fa)
    assert contents(fa) == contents(fb)
    for rel, (data, _) in fa.items():
        if rel.endswith((".csv", ".json", ".md")):
            assert str(first) not in data.decode(), rel


def test_regenerating_unchanged_results_changes_no_file(two_places):
    """A sweep with nothing to do and the notebooks run again leave every byte and mtime."""
    first, _ = two_places
    make_figures(first)
    before_results, before_figures = snapshot(first / "results"), snapshot(first / "figures")
    again = sweep(first / "profiles" / "tiny.toml", results=first / "results", progress=False)
    assert again.ok and all(r == [] for r in again.ran.values())
    make_figures(first)
    assert snapshot(first / "results") == before_results
    assert snapshot(first / "figures") == before_figures


def test_make_portable_migrates_absolute_paths_of_older_versions(two_places, tmp_path):
    first, _ = two_places
    old = tmp_path / "old-results"
    shutil.copytree(first / "results", old)
    expected = contents(snapshot(old))
    for table in old.glob("runs/**/eval/*.csv"):
        df = read_table(table)
        df["run_dir"] = "/somewhere/else/" + portable_path(table.parent.parent, old)
        write_table_atomic(table, df)
    # ... and clock times into the run's records.
    stamped = [*old.glob("runs/**/meta.json"), *old.glob("runs/**/done.json")]
    for record in stamped:
        d = json.loads(record.read_text())
        d["started" if record.name == "meta.json" else "finished"] = "2026-12-13T16:45:19"
        record.write_text(json.dumps(d, indent=2, sort_keys=True) + "\n")
    changed = make_portable(old)
    assert len(changed) == len(list(old.glob("runs/**/eval/*.csv"))) + len(stamped)
    assert contents(snapshot(old)) == expected
    assert make_portable(old) == []


def test_atomic_write_leaves_an_unchanged_file_untouched(tmp_path):
    path = tmp_path / "x.csv"
    write_table_atomic(path, pd.DataFrame({"a": [1.0, 2.5]}))
    stat = path.stat()
    write_table_atomic(path, pd.DataFrame({"a": [1.0, 2.5]}))
    assert path.stat().st_mtime_ns == stat.st_mtime_ns and path.stat().st_ino == stat.st_ino
    atomic_write(path, lambda p: p.write_text("other\n"))
    assert path.read_text() == "other\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.csv"]  # no temporary files left


def test_a_study_moves_between_a_frozen_checkout_and_main_without_changing_a_byte(
    two_places, tmp_path
):
    """strip_identity gives a frozen checkout (older than the identity columns) main's copy of
    a study; copy_study_runs brings its newly finished runs back: every file as the sweep made
    it, without resume state or locks, and runs already in main untouched."""
    from paper_repro.evaluate import IDENTITY_COLUMNS
    from paper_repro.sweep import copy_study_runs, strip_identity

    first, _ = two_places
    made = tmp_path / "made" / "results"  # the study so far: the tiny sweep's run, and another
    shutil.copytree(first / "results", made)
    (only,) = made.glob("runs/*/*/seed*/")
    shutil.copytree(only, only.parent / "seed7")
    make_portable(made)
    expected = contents(snapshot(made))
    frozen = tmp_path / "frozen" / "results"
    shutil.copytree(made, frozen)
    stripped = strip_identity(frozen)
    assert stripped and all(
        not set(IDENTITY_COLUMNS) & set(read_table(t).columns) for t in stripped
    )
    assert strip_identity(frozen) == []
    runs = sorted(
        portable_path(p.parent, frozen) for p in frozen.glob("runs/*/*/seed*/config.json")
    )
    older, newest = runs
    (frozen / newest / "checkpoint.safetensors").write_bytes(b"resume state")
    (frozen / newest / ".train.lock").write_text("")
    main = tmp_path / "main" / "results"
    shutil.copytree(made, main)
    shutil.rmtree(main / newest)
    before = {k: v for k, v in snapshot(main).items() if k.startswith(older + "/")}
    assert copy_study_runs(frozen, main) == [newest]
    assert contents(snapshot(main)) == expected
    assert not (main / newest / "checkpoint.safetensors").exists()
    assert not (main / newest / ".train.lock").exists()
    assert {k: v for k, v in snapshot(main).items() if k.startswith(older + "/")} == before
    assert copy_study_runs(frozen, main) == []
    # The frozen checkout evaluates a run again (a new evaluation fingerprint, the same tables):
    # main's run takes the new marker and keeps its tables, stamped as before.
    marker = frozen / older / "eval" / "done.json"
    redone = {**json.loads(marker.read_text()), "fingerprint": "0123456789abcdef"}
    marker.write_text(json.dumps(redone))
    assert copy_study_runs(frozen, main) == [older]
    assert json.loads((main / older / "eval" / "done.json").read_text()) == redone
    after = contents(snapshot(main))
    assert {k: v for k, v in after.items() if not k.endswith("done.json")} == {
        k: v for k, v in expected.items() if not k.endswith("done.json")
    }
    assert copy_study_runs(frozen, main) == []
    with pytest.raises(FileNotFoundError, match="not a swept results folder"):
        copy_study_runs(tmp_path / "nowhere", main)
