"""The robustness figures (Figs. 2-5), one table of what tells them apart (:data:`FIGURES`).

One notebook, ``notebooks/fig_robustness.ipynb``, draws all four: return against the size of
a disturbance, one row of panels per disturbance, and the drop table and summary beside it.
Its parameter ``figure`` names an entry here, which says which disturbances make its rows,
its title and its row labels; the figure's explanatory text (what is plotted, how it maps to
the paper, the deviations) is ``notebooks/text/<name>.md``, shown by :func:`figure_text`.
:data:`paper_repro.notebooks.NOTEBOOK_VARIANTS` runs the notebook once per entry, under the
entry's name, so each figure keeps its file names and its executed notebook.
"""

from __future__ import annotations

import re
from collections.abc import Collection, Mapping
from dataclasses import dataclass, field
from pathlib import Path

#: The notebook that draws every figure of :data:`FIGURES`.
NOTEBOOK = "fig_robustness"
#: The figures' explanatory texts, one markdown file per figure.
TEXT_DIR = Path(__file__).resolve().parent.parent / "notebooks" / "text"
# A line of a text that stands for another file of TEXT_DIR: the parts the figures share
# have one home, and each figure's file still reads top to bottom in the notebook's order.
INCLUDE = re.compile(r"^<!-- include: (?P<file>[\w.-]+\.md) -->$", flags=re.M)


@dataclass(frozen=True)
class RobustnessFigure:
    """One robustness figure.

    Attributes:
        name: the stem of its figure, table, summary and executed notebook (``fig2_mass``).
        disturbances: the disturbances it plots, one row of panels each, in this order.
        title: the first line of its suptitle (the caption of the runs follows it).
        only_evaluated: plot only the rows the results evaluated (the first if none is), for
            a disturbance a profile may leave out (the authors' mass mode); otherwise every
            row is drawn, a missing one as empty panels.
        row_labels: the y label of a row's first panel where the figure has several rows
            (default ``"<disturbance>: return"``).
        row_label_size: their font size (None: the style's axis-label size).
    """

    name: str
    disturbances: tuple[str, ...]
    title: str
    only_evaluated: bool = False
    row_labels: Mapping[str, str] = field(default_factory=dict)
    row_label_size: float | None = None

    def rows(self, evaluated: Collection[str]) -> list[str]:
        """The disturbances of its rows, given those the results have a table of."""
        if not self.only_evaluated:
            return list(self.disturbances)
        return [d for d in self.disturbances if d in evaluated] or [self.disturbances[0]]

    def row_ylabel(self, disturbance: str, nrows: int) -> tuple[str, dict[str, float]]:
        """The y label of a row's first panel and its text properties (``set_ylabel``'s
        keywords): plain "return" when the figure has one row."""
        if nrows == 1:
            return "return", {}
        label = self.row_labels.get(disturbance, f"{disturbance}: return")
        return label, {} if self.row_label_size is None else {"fontsize": self.row_label_size}


FIGURES: dict[str, RobustnessFigure] = {
    f.name: f
    for f in (
        RobustnessFigure(
            "fig2_mass",
            ("mass", "mass-authors"),
            "Return vs torso mass (paper Fig. 2)",
            only_evaluated=True,
            row_labels={
                "mass": "ours: mass and inertia\nreturn",
                "mass-authors": "authors' mode: masses only\nreturn",
            },
            row_label_size=8,
        ),
        RobustnessFigure(
            "fig3_observation_noise",
            ("noise",),
            "Return vs Gaussian observation noise (paper Fig. 3)",
        ),
        RobustnessFigure("fig4_fgsm", ("fgsm",), "Return vs FGSM attack budget (paper App. C)"),
        RobustnessFigure(
            "fig5_strong_attacks",
            ("critic", "mad"),
            "Return vs critic / MAD attack budget (not in the paper)",
        ),
    )
}


def get(name: str) -> RobustnessFigure:
    """The entry of ``name``; ValueError naming the figures otherwise."""
    try:
        return FIGURES[name]
    except KeyError:
        raise ValueError(
            f"unknown robustness figure {name!r}; the figures: {', '.join(FIGURES)}"
        ) from None


def figure_text(name: str, text_dir: Path = TEXT_DIR) -> str:
    """The markdown of figure ``name`` (``<text_dir>/<name>.md``), each include line replaced
    by the file it names (one level: an included file includes nothing)."""
    get(name)

    def included(m: re.Match[str]) -> str:
        return (text_dir / m["file"]).read_text().rstrip("\n")

    return INCLUDE.sub(included, (text_dir / f"{name}.md").read_text()).rstrip("\n")
