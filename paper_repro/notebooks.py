"""Run the papermill notebooks: executed copies go to ``build/notebooks/``, figures to ``figures/``.

Every notebook has a cell tagged ``parameters`` with at least ``figures_dir`` and ``quick``;
experiment notebooks also take ``profile`` and ``results_dir``. Only parameters a notebook
declares are passed to it.
"""

from __future__ import annotations

import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
NOTEBOOKS = REPO / "notebooks"
BUILD = REPO / "build" / "notebooks"


def notebook_paths(only: list[str] | None = None) -> list[Path]:
    """Notebooks in run order (theory first, then the experiment figures)."""
    paths = sorted(
        NOTEBOOKS.glob("*.ipynb"), key=lambda p: (not p.stem.startswith("theory"), p.stem)
    )
    if only:
        names = {Path(n).stem for n in only}
        unknown = names - {p.stem for p in paths}
        if unknown:
            raise ValueError(
                f"unknown notebook(s) {sorted(unknown)}; available: {[p.stem for p in paths]}"
            )
        paths = [p for p in paths if p.stem in names]
    return paths


def declared_parameters(path: Path) -> set[str]:
    import papermill as pm

    return set(pm.inspect_notebook(str(path)))


def run_notebook(path: Path, parameters: dict, out_dir: Path = BUILD) -> Path:
    """Execute one notebook (cwd: notebooks/) with the declared subset of ``parameters``."""
    import papermill as pm

    declared = declared_parameters(path)
    if not {"figures_dir", "quick"} <= declared:
        raise ValueError(f"{path.name} lacks a parameters cell with figures_dir and quick")
    params = {k: v for k, v in parameters.items() if k in declared}
    out_dir.mkdir(parents=True, exist_ok=True)
    out = out_dir / path.name
    pm.execute_notebook(
        str(path),
        str(out),
        parameters=params,
        cwd=str(path.parent),
        progress_bar=False,
        kernel_name="python3",
    )
    return out


def run_all(
    profile: str = "smoke",
    figures_dir: str | Path = "figures",
    quick: bool = False,
    only: list[str] | None = None,
    results_dir: str | Path | None = None,
    out_dir: Path = BUILD,
    envs: list[str] | None = None,
    algos: list[str] | None = None,
) -> list[Path]:
    """Run every notebook (or ``only`` these) and return the executed copies' paths.

    ``envs``/``algos`` restrict the experiment notebooks to these tasks and algorithms (None:
    all in the results); a name with no run is an error raised by the notebook.
    """
    figures = Path(figures_dir).resolve()
    params = {"figures_dir": str(figures), "quick": quick, "profile": profile}
    if envs is not None:
        params["envs"] = list(envs)
    if algos is not None:
        params["algos"] = list(algos)
    if results_dir is not None:
        params["results_dir"] = str(Path(results_dir).resolve())
    done = []
    paths = notebook_paths(only)
    for i, path in enumerate(paths, 1):
        t0 = time.perf_counter()
        print(f"[{i}/{len(paths)}] {path.stem} ...", flush=True)
        done.append(run_notebook(path, params, out_dir))
        print(
            f"[{i}/{len(paths)}] {path.stem} done in {time.perf_counter() - t0:.1f} s", flush=True
        )
    print(f"figures in {figures}; executed notebooks in {out_dir}")
    return done
