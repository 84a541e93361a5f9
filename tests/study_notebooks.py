"""Running one study notebook in a test: shared by the tests of the studies' own notebooks."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from paper_repro.notebooks import NOTEBOOKS, run_notebook


def run_for_summary(name: str, tmp_path: Path, **parameters: Any) -> dict:
    """Run ``notebooks/<name>.ipynb`` quickly into ``tmp_path/figures`` (executed copy in
    ``tmp_path/build``) with ``parameters``, and return the summary it wrote."""
    figures = tmp_path / "figures"
    run_notebook(
        NOTEBOOKS / f"{name}.ipynb",
        {"figures_dir": str(figures), "quick": True, **parameters},
        out_dir=tmp_path / "build",
    )
    return json.loads((figures / f"{name}_summary.json").read_text())
