"""Notebooks: stored without outputs, parameterised, and every one runs under papermill."""

import json
from pathlib import Path

import pytest
from test_analysis import EXPERIMENT_NOTEBOOKS, FIGURES_OF

from paper_repro import robustness_figures
from paper_repro.notebooks import (
    PROFILE_FIGURES,
    declared_parameters,
    notebook_paths,
    notebook_runs,
    run_all,
    run_notebook,
)

NOTEBOOKS = notebook_paths()
NOTEBOOK_BY_NAME = {p.stem: p for p in NOTEBOOKS}


EXPERIMENTS = EXPERIMENT_NOTEBOOKS


def test_there_are_notebooks():
    assert {r.name for r in notebook_runs()} >= {
        "theory_transition_bound",
        "theory_observation_bound",
        "theory_cvar_return_vs_value",
        "theory_constrained_lower_bound",
        "theory_cvar_dual_cvxpy",
        *EXPERIMENTS,
    }


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_is_stored_without_outputs(path):
    nb = json.loads(Path(path).read_text())
    for cell in nb["cells"]:
        if cell["cell_type"] == "code":
            assert not cell.get("outputs"), f"{path.name} has stored outputs"
            assert cell.get("execution_count") is None, f"{path.name} has execution counts"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_declares_parameters(path):
    assert {"figures_dir", "quick"} <= declared_parameters(path)


@pytest.mark.parametrize(
    "path", [p for p in NOTEBOOKS if p.stem.startswith("theory")], ids=lambda p: p.stem
)
def test_theory_notebook_runs_and_writes_its_figure(path, tmp_path):
    figures = tmp_path / "figures"
    run_notebook(path, {"figures_dir": str(figures), "quick": True}, out_dir=tmp_path / "build")
    name = path.stem
    for ext in ("png", "pdf", "csv"):
        assert (figures / f"{name}.{ext}").stat().st_size > 0, f"{name}.{ext} missing"
    summary = json.loads((figures / f"{name}_summary.json").read_text())
    assert summary, "empty summary"


def test_smoke_profile_end_to_end_every_experiment_figure_is_written(tmp_path):
    """The README's main job on the smoke profile: sweep, evaluate, run every experiment notebook."""
    from paper_repro.notebooks import run_all
    from paper_repro.sweep import sweep

    results, figures = tmp_path / "results", tmp_path / "figures"
    outcome = sweep("smoke", results=results, progress=False)
    assert not outcome.failed
    run_all(
        profile="smoke",
        figures_dir=figures,
        quick=True,
        only=EXPERIMENTS,
        results_dir=results,
        out_dir=tmp_path / "build",
    )
    for name in EXPERIMENTS:
        for fig_name in FIGURES_OF.get(name, [name]):
            for ext in ("png", "pdf"):
                assert (figures / f"{fig_name}.{ext}").stat().st_size > 0, f"{fig_name}.{ext}"
        assert (figures / f"{name}.csv").stat().st_size > 0, f"{name}.csv missing"
        assert json.loads((figures / f"{name}_summary.json").read_text()), f"{name} summary empty"
        assert (tmp_path / "build" / f"{name}.ipynb").is_file(), f"{name}: no executed copy"
    assert "undecided" in (figures / "claims.md").read_text()  # 2 seeds decide nothing


# -- one notebook, four robustness figures ---------------------------------------------------------
ROBUSTNESS = list(robustness_figures.FIGURES)


def test_the_robustness_figures_are_runs_of_one_notebook_under_their_own_names():
    runs = notebook_runs(["fig_robustness"])
    assert [r.name for r in runs] == ROBUSTNESS == [
        "fig2_mass", "fig3_observation_noise", "fig4_fgsm", "fig5_strong_attacks",
    ]  # fmt: skip
    for run in runs:
        assert run.path.name == "fig_robustness.ipynb" and run.parameters == {"figure": run.name}
        assert "figure" in declared_parameters(run.path)
        assert not (run.path.parent / f"{run.name}.ipynb").exists()  # one home, not two
    assert [r.name for r in notebook_runs(["fig4_fgsm"])] == ["fig4_fgsm"]
    assert "fig_robustness" not in {r.name for r in notebook_runs()}
    with pytest.raises(ValueError, match="unknown notebook.*fig7_mass"):
        notebook_runs(["fig7_mass"])
    every_run = {r.name for r in notebook_runs()}
    for profile, names in PROFILE_FIGURES.items():
        assert set(names) <= every_run, profile


def test_the_robustness_notebook_writes_each_figure_under_its_old_names_with_its_text(tmp_path):
    """One notebook run four times on a tiny results folder: each figure's files and executed
    copy keep the figure's name, each shows that figure's text, and each plots its own rows."""
    import nbformat
    from test_analysis import write_synthetic_results

    from paper_repro.report import _first_heading

    results = write_synthetic_results(tmp_path / "synthetic", algos=("ppo", "cppo"), seeds=(0, 1))
    figures, build = tmp_path / "figures", tmp_path / "build"
    done = run_all(
        profile="synthetic",
        figures_dir=figures,
        quick=True,
        only=["fig_robustness"],
        results_dir=results,
        out_dir=build,
    )
    assert [p.name for p in done] == [f"{name}.ipynb" for name in ROBUSTNESS]
    rows = {}
    for name in ROBUSTNESS:
        for ext in ("png", "pdf", "csv"):
            assert (figures / f"{name}.{ext}").stat().st_size > 0, f"{name}.{ext}"
        rows[name] = json.loads((figures / f"{name}_summary.json").read_text())["disturbances"]
        nb = nbformat.read(build / f"{name}.ipynb", as_version=4)
        shown = [
            "".join(out["data"]["text/markdown"])
            for cell in nb.cells
            for out in cell.get("outputs", [])
            if "text/markdown" in out.get("data", {})
        ]
        assert shown == [robustness_figures.figure_text(name)], name
        assert _first_heading(nb) == shown[0].splitlines()[0].removeprefix("# ")
    assert _first_heading(nbformat.read(build / "fig2_mass.ipynb", as_version=4)) == (
        "Fig. 2: return under a transition disturbance (body mass)"
    )
    # The synthetic results have no authors' mass mode: Fig. 2 draws the one row they have.
    assert rows == {
        "fig2_mass": ["mass"],
        "fig3_observation_noise": ["noise"],
        "fig4_fgsm": ["fgsm"],
        "fig5_strong_attacks": ["critic", "mad"],
    }


# -- where figures go: never into the tracked figures/ unless asked --------------------------
FAST = "theory_transition_bound"  # a theory notebook that runs in seconds with quick=True


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_a_notebooks_own_figures_dir_is_a_scratch_folder_not_the_shipped_figures(path):
    import papermill as pm

    from paper_repro.notebooks import FIGURES, REPO, SCRATCH_FIGURES

    default = pm.inspect_notebook(str(path))["figures_dir"]["default"]
    folder = (path.parent / json.loads(default)).resolve()  # papermill gives the source text
    assert folder == SCRATCH_FIGURES.resolve()
    assert FIGURES.resolve() not in (folder, *folder.parents)
    assert (REPO / "build").resolve() in folder.parents  # build/ is not tracked


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_every_figure_a_notebook_saves_knows_whether_the_run_is_quick(path):
    nb = json.loads(Path(path).read_text())
    calls = [
        line
        for cell in nb["cells"]
        if cell["cell_type"] == "code"
        for line in "".join(cell["source"]).splitlines()
        if "save_figure(" in line and "import" not in line
    ]
    assert calls, f"{path.name} saves no figure"
    assert all(line.rstrip().endswith(", quick=quick)") for line in calls), calls


def test_a_quick_figure_carries_the_quick_mark_and_a_full_one_does_not(tmp_path, monkeypatch):
    import matplotlib.pyplot as plt

    from paper_repro.plotting import LAYOUT_ENV, QUICK_MARK, overlapping_texts, save_figure

    monkeypatch.setenv(LAYOUT_ENV, str(tmp_path / "layout"))
    for name, quick in (("full", False), ("quick", True)):
        fig, ax = plt.subplots()
        ax.plot([0, 1], [0, 1])
        ax.set_title("a panel")
        fig.suptitle("a figure")
        save_figure(fig, tmp_path, name, quick=quick)
        plt.close(fig)
    full = json.loads((tmp_path / "layout" / "full.json").read_text())
    quick = json.loads((tmp_path / "layout" / "quick.json").read_text())
    assert QUICK_MARK not in {t["text"] for t in full}
    assert "QUICK RUN" in QUICK_MARK and QUICK_MARK in {t["text"] for t in quick}
    mark = next(t for t in quick if t["text"] == QUICK_MARK)
    assert mark["box"][1] >= max(t["box"][3] for t in quick if t is not mark)  # above all
    assert not overlapping_texts(quick)


def test_the_readmes_papermill_example_writes_into_the_scratch_folder(tmp_path, monkeypatch):
    """``cd notebooks && papermill X.ipynb out.ipynb -p quick True`` in a clone: the figures go
    to build/scratch-figures, marked quick; figures/ is not touched."""
    import shutil

    import papermill as pm

    from paper_repro.plotting import LAYOUT_ENV, QUICK_MARK

    clone = tmp_path / "clone"
    (clone / "notebooks").mkdir(parents=True)
    shutil.copy(NOTEBOOK_BY_NAME[FAST], clone / "notebooks")
    monkeypatch.setenv(LAYOUT_ENV, str(tmp_path / "layout"))
    pm.execute_notebook(
        str(clone / "notebooks" / f"{FAST}.ipynb"),
        str(tmp_path / "out.ipynb"),
        parameters={"quick": True},
        cwd=str(clone / "notebooks"),
        progress_bar=False,
        kernel_name="python3",
    )
    assert (clone / "build" / "scratch-figures" / f"{FAST}.png").stat().st_size > 0
    assert not (clone / "figures").exists()
    layout = json.loads((tmp_path / "layout" / f"{FAST}.json").read_text())
    assert QUICK_MARK in {t["text"] for t in layout}


def test_figures_quick_writes_into_build_quick_figures_not_figures(tmp_path, monkeypatch):
    import paper_repro.notebooks as N
    from paper_repro.cli import main as cli_main

    shipped, quick = tmp_path / "figures", tmp_path / "build" / "quick-figures"
    readme = tmp_path / "README.md"
    monkeypatch.setattr(N, "FIGURES", shipped)
    monkeypatch.setattr(N, "QUICK_FIGURES", quick)
    monkeypatch.setattr(N, "REPO", tmp_path)  # the README a shipped run would rewrite
    code = cli_main(["figures", "--quick", "--no-sweep", "--only", FAST])
    assert code == 0
    assert (quick / f"{FAST}.png").stat().st_size > 0
    assert json.loads((quick / f"{FAST}_summary.json").read_text())["parameters"]["quick"]
    assert (quick / "notebooks" / f"{FAST}.ipynb").is_file()  # beside the figures
    assert not shipped.exists() and not readme.exists()


def test_figures_dir_puts_the_executed_notebooks_beside_its_figures(tmp_path):
    from paper_repro.cli import main as cli_main
    from paper_repro.notebooks import BUILD

    before = {p.name: p.stat().st_mtime_ns for p in BUILD.glob("*.ipynb")}
    figures = tmp_path / "mine"
    code = cli_main(
        ["figures", "--quick", "--no-sweep", "--only", FAST, "--figures-dir", str(figures)]
    )
    assert code == 0
    assert (figures / f"{FAST}.png").is_file()
    assert (figures / "notebooks" / f"{FAST}.ipynb").is_file()
    assert {p.name: p.stat().st_mtime_ns for p in BUILD.glob("*.ipynb")} == before
    other = tmp_path / "executed"
    code = cli_main(
        ["figures", "--quick", "--no-sweep", "--only", FAST, "--figures-dir", str(figures)]
        + ["--notebooks-dir", str(other)]
    )
    assert code == 0 and (other / f"{FAST}.ipynb").is_file()


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_no_two_saves_of_a_notebook_write_one_csv(path):
    """save_table(df, dir, name) and save_figure(fig, dir, name, data=df) both write
    ``name.csv``: one name for both would leave only the last of the two tables."""
    import re

    nb = json.loads(Path(path).read_text())
    code = "\n".join("".join(c["source"]) for c in nb["cells"] if c["cell_type"] == "code")
    calls = re.findall(r"\b(save_table|save_figure)\(([^\n]*)\)", code)
    # Every call is read whole: its arguments on its own line.
    assert len(calls) == len(re.findall(r"\b(save_table|save_figure)\(", code)), path.name
    names = [
        [a.strip() for a in args.split(",")][2]  # (what, figures_dir, name, ...)
        for fn, args in calls
        if fn == "save_table" or "data=" in args
    ]
    assert len(names) == len(set(names)), f"{path.name}: one CSV name saved twice: {names}"


def test_running_a_notebook_prints_no_kernel_start_up_warning(tmp_path, capfd):
    """`make figures` once printed "Kernel is running over TCP without encryption" for every
    notebook (27 times)."""
    run_notebook_path = NOTEBOOK_BY_NAME[FAST]
    from paper_repro.notebooks import run_notebook

    run_notebook(run_notebook_path, {"figures_dir": str(tmp_path / "f"), "quick": True},
                 out_dir=tmp_path / "build")  # fmt: skip
    err = capfd.readouterr().err
    assert "without encryption" not in err and (tmp_path / "f" / f"{FAST}.png").is_file()
