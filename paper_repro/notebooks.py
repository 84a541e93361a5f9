"""Run the papermill notebooks, and say where their figures and executed copies go.

Every notebook has a cell tagged ``parameters`` with at least ``figures_dir`` and ``quick``;
experiment notebooks also take ``profile`` and ``results_dir``. Only parameters a notebook
declares are passed to it.

Where things go (nothing writes into the tracked ``figures/`` unless asked to):

* ``paper-repro figures`` (``make figures``): figures to ``figures/`` (:data:`FIGURES`),
  executed notebooks to ``build/notebooks/`` (:data:`BUILD`), then the README's findings
  block is rewritten from the new summaries (:mod:`paper_repro.frontdoor`);
* ``--quick``: figures to ``build/quick-figures/`` (:data:`QUICK_FIGURES`), with a
  "QUICK RUN" title line, executed notebooks beside them (``build/quick-figures/notebooks``);
* ``--figures-dir X``: figures to ``X``, executed notebooks to ``X/notebooks`` (or the folder
  ``--notebooks-dir`` names);
* a notebook run by hand (papermill, JupyterLab) writes to its parameter's default,
  ``build/scratch-figures/`` (:data:`SCRATCH_FIGURES`).

A notebook may run several times under names of its own (:data:`NOTEBOOK_VARIANTS`): the
robustness figures, Figs. 2-5, are one notebook run once per figure, each run writing its
figures and its executed copy under the figure's name (:func:`notebook_runs`).

*Study notebooks* (:data:`STUDY_NOTEBOOKS`) belong to one profile of their own (the discount
ablation, the CPPO sensitivity study) and read ``results/<that profile>`` whatever profile the
figures are made for; they run when that folder's runs are complete and are skipped, saying
how to make them, otherwise.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from paper_repro import robustness_figures, runfolder
from paper_repro.runfolder import study_complete
from paper_repro.studies import load_studies

REPO = Path(__file__).resolve().parent.parent
NOTEBOOKS = REPO / "notebooks"
FIGURES = REPO / "figures"  # the shipped figures (tracked)
BUILD = REPO / "build" / "notebooks"  # executed notebooks of the shipped figures
QUICK_FIGURES = REPO / "build" / "quick-figures"  # paper-repro figures --quick
SCRATCH_FIGURES = REPO / "build" / "scratch-figures"  # the notebooks' own figures_dir default
# run name -> (notebook, the parameters of that run). One notebook draws the four robustness
# figures; run under each figure's name, each keeps its own figures and executed copy.
NOTEBOOK_VARIANTS: dict[str, tuple[str, dict[str, Any]]] = {
    name: (robustness_figures.NOTEBOOK, {"figure": name}) for name in robustness_figures.FIGURES
}
# Which notebooks draw which study's figures (notebooks/studies.toml, paper_repro.studies): the
# profiles whose figures the shipped run (`make figures`) also makes, into figures/<profile>/,
# from their results as they are; the notebooks of one study only; and the notebooks of the
# main run that read another profile's results (run when those are complete).
_STUDIES = load_studies()
PROFILE_FIGURES: dict[str, tuple[str, ...]] = {
    name: s.notebooks for name, s in _STUDIES.studies.items()
}
PROFILE_ONLY_NOTEBOOKS: dict[str, str] = _STUDIES.own_notebooks
STUDY_NOTEBOOKS: dict[str, str] = _STUDIES.readers


def study_results_complete(profile: str, results_root: Path = REPO / "results") -> bool:
    """Whether ``results/<profile>`` holds a manifest whose every job is evaluated (what the
    study notebooks ask of their profile's folder)."""
    return study_complete(results_root / profile)


def _run_order(name: str) -> tuple[bool, str]:
    return (not name.startswith("theory"), name)


def notebook_paths() -> list[Path]:
    """The notebooks of ``notebooks/``, theory first."""
    return sorted(NOTEBOOKS.glob("*.ipynb"), key=lambda p: _run_order(p.stem))


@dataclass(frozen=True)
class NotebookRun:
    """One run of a notebook: the name of its figures and executed copy, the notebook, and
    the parameters that make it this run (none for a notebook run under its own name)."""

    name: str
    path: Path
    parameters: dict[str, Any] = field(default_factory=dict)


def notebook_runs(only: list[str] | None = None) -> list[NotebookRun]:
    """What ``paper-repro figures`` runs, in order (theory first, then the experiment
    figures): every notebook under its own name, one with :data:`NOTEBOOK_VARIANTS` once per
    variant instead.

    Args:
        only: run names (``fig2_mass``), or notebook names (``fig_robustness``: all its runs).

    Raises:
        ValueError: ``only`` names neither a run nor a notebook.
    """
    variants: dict[str, list[NotebookRun]] = {}
    for name, (notebook, parameters) in NOTEBOOK_VARIANTS.items():
        run = NotebookRun(name, NOTEBOOKS / f"{notebook}.ipynb", parameters)
        variants.setdefault(notebook, []).append(run)
    runs = [r for p in notebook_paths() for r in variants.get(p.stem, [NotebookRun(p.stem, p)])]
    runs.sort(key=lambda r: _run_order(r.name))
    if only:
        names = {Path(n).stem for n in only}
        known = [r.name for r in runs] + sorted(variants)
        unknown = names - set(known)
        if unknown:
            raise ValueError(f"unknown notebook(s) {sorted(unknown)}; available: {known}")
        runs = [r for r in runs if names & {r.name, r.path.stem}]
    return runs


def declared_parameters(path: Path) -> set[str]:
    import papermill as pm

    return set(pm.inspect_notebook(str(path)))


def notebooks_dir_for(figures_dir: str | Path) -> Path:
    """Where the executed notebooks of a figures folder go: ``build/notebooks`` for the shipped
    ``figures/``, ``<figures_dir>/notebooks`` for any other."""
    figures = Path(figures_dir).resolve()
    return BUILD if figures == FIGURES.resolve() else figures / "notebooks"


def run_notebook(
    path: Path, parameters: dict, out_dir: Path | None = None, name: str | None = None
) -> Path:
    """Execute one notebook (cwd: notebooks/) with the declared subset of ``parameters``.

    The executed copy, ``<name>.ipynb`` (default: the notebook's own name), goes to
    ``out_dir`` (default: :func:`notebooks_dir_for` the ``figures_dir`` parameter, or
    ``build/scratch-figures/notebooks`` without one).
    """
    import papermill as pm

    declared = declared_parameters(path)
    if not {"figures_dir", "quick"} <= declared:
        raise ValueError(f"{path.name} lacks a parameters cell with figures_dir and quick")
    params = {k: v for k, v in parameters.items() if k in declared}
    if out_dir is None:
        out_dir = notebooks_dir_for(params.get("figures_dir", SCRATCH_FIGURES))
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    out = out_dir / f"{name or path.stem}.ipynb"
    pm.execute_notebook(
        str(path),
        str(out),
        parameters=params,
        cwd=str(path.parent),
        progress_bar=False,
        kernel_name="python3",
        # The kernel's start-up warning ("running over TCP without encryption": a local kernel
        # on loopback) would print once per notebook; errors still show.
        extra_arguments=["--IPKernelApp.log_level=ERROR"],
    )
    return out


def run_all(
    profile: str = "smoke",
    figures_dir: str | Path | None = None,
    quick: bool = False,
    only: list[str] | None = None,
    results_dir: str | Path | None = None,
    out_dir: str | Path | None = None,
    envs: list[str] | None = None,
    algos: list[str] | None = None,
) -> list[Path]:
    """Run every notebook (or ``only`` these) and return the executed copies' paths.

    Args:
        figures_dir: where figures, tables and summaries go (default: the shipped
            ``figures/``, or ``build/quick-figures/`` when ``quick``).
        out_dir: where the executed notebooks go (default: :func:`notebooks_dir_for`
            ``figures_dir``).
        envs, algos: restrict the experiment notebooks to these tasks and algorithms (None:
            all in the results); a name with no run is an error raised by the notebook.

    When the figures are the shipped ``figures/``, the README's findings block is rewritten
    from them afterwards (:func:`paper_repro.frontdoor.update_readme`; unchanged: untouched).
    """
    if figures_dir is None:
        figures_dir = QUICK_FIGURES if quick else FIGURES
    figures = Path(figures_dir).resolve()
    out_dir = notebooks_dir_for(figures) if out_dir is None else Path(out_dir).resolve()
    params = {"figures_dir": str(figures), "quick": quick, "profile": profile}
    if envs is not None:
        params["envs"] = list(envs)
    if algos is not None:
        params["algos"] = list(algos)
    if results_dir is not None:
        params["results_dir"] = str(Path(results_dir).resolve())
    done = []
    runs = [r for r in notebook_runs(only) if r.name not in PROFILE_ONLY_NOTEBOOKS]
    for i, run in enumerate(runs, 1):
        study = STUDY_NOTEBOOKS.get(run.name)
        if study is not None and not study_results_complete(study):
            print(
                f"[{i}/{len(runs)}] {run.name}: skipped, results/{study} is incomplete "
                f"(make it with `paper-repro sweep --profile {study}`)",
                flush=True,
            )
            continue
        t0 = time.perf_counter()
        print(f"[{i}/{len(runs)}] {run.name} ...", flush=True)
        done.append(run_notebook(run.path, {**params, **run.parameters}, out_dir, run.name))
        print(f"[{i}/{len(runs)}] {run.name} done in {time.perf_counter() - t0:.1f} s", flush=True)
    print(f"figures in {figures}; executed notebooks in {out_dir}")
    if figures == FIGURES.resolve() and envs is None and algos is None:
        done += run_profile_figures(quick, only)
    if figures == FIGURES.resolve():
        from paper_repro.frontdoor import update_readme

        readme = REPO / "README.md"
        try:
            if update_readme(readme, figures):
                print(f"{readme.name}: findings block rewritten from {figures.name}/")
        except FileNotFoundError as err:  # figures/ lacks the claims (e.g. --only theory_*)
            print(f"{readme.name}: findings block left as it is ({err})")
        update_study_sections(figures, REPO / "docs" / "results.md")
    return done


def update_study_sections(figures: Path, results_md: Path) -> list[str]:
    """Rewrite each study's generated section of ``results_md`` (those between the study's
    markers, :func:`paper_repro.frontdoor.study_markers`) from ``figures/<profile>/``; the
    profiles whose section changed. A study whose figures are missing keeps its section."""
    from paper_repro.frontdoor import study_block, study_markers, update_block

    changed = []
    for profile in _STUDIES.studies:
        start, end = study_markers(profile)
        if start not in results_md.read_text():
            continue
        try:
            if update_block(results_md, start, end, study_block(figures, profile)):
                print(f"docs/{results_md.name}: the {profile} section rewritten")
                changed.append(profile)
        except FileNotFoundError as err:
            print(f"docs/{results_md.name}: the {profile} section left as it is ({err})")
    return changed


def run_profile_figures(
    quick: bool = False, only: list[str] | None = None, results_root: Path = REPO / "results"
) -> list[Path]:
    """The figures of each :data:`PROFILE_FIGURES` profile whose results exist, into
    ``figures/<profile>/`` (executed notebooks: ``build/notebooks/<profile>/``), made by the
    same notebooks as the main profile's and never overwriting them."""
    done = []
    selected = {r.name for r in notebook_runs(only)}
    for profile, names in PROFILE_FIGURES.items():
        results = results_root / profile
        if not runfolder.has_runs(results):
            print(f"{profile}: no results in {results}; its figures are left as they are")
            continue
        runs = [r for r in notebook_runs(list(names)) if r.name in selected]
        figures = FIGURES / profile
        params = {
            "figures_dir": str(figures),
            "quick": quick,
            "profile": profile,
            "results_dir": str(results.resolve()),
            "ablation_profile": profile,
            "ablation_results_dir": str(results.resolve()),
        }
        for i, run in enumerate(runs, 1):
            t0 = time.perf_counter()
            print(f"[{profile} {i}/{len(runs)}] {run.name} ...", flush=True)
            done.append(
                run_notebook(run.path, {**params, **run.parameters}, BUILD / profile, run.name)
            )
            print(
                f"[{profile} {i}/{len(runs)}] {run.name} done in {time.perf_counter() - t0:.1f} s"
            )
        if runs:
            print(f"{profile}: figures in {figures}")
    return done
