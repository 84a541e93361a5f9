"""The robustness figures' table: what tells Figs. 2-5 apart, and each figure's own text."""

from __future__ import annotations

import pytest

from paper_repro import disturbances
from paper_repro import robustness_figures as RF

COMMON = RF.TEXT_DIR / "robustness_common.md"


def test_every_figure_plots_registered_disturbances_under_its_own_name():
    assert list(RF.FIGURES) == [f.name for f in RF.FIGURES.values()]
    for figure in RF.FIGURES.values():
        assert figure.disturbances, figure.name
        for d in figure.disturbances:
            disturbances.get(d)  # raises for a name the registry does not know
        assert set(figure.row_labels) <= set(figure.disturbances), figure.name
    with pytest.raises(ValueError, match="unknown robustness figure 'fig7'.*fig2_mass"):
        RF.get("fig7")


def test_fig2_draws_the_mass_modes_the_results_have_and_the_others_every_row():
    fig2, fig5 = RF.get("fig2_mass"), RF.get("fig5_strong_attacks")
    assert fig2.rows(["none", "mass", "mass-authors", "noise"]) == ["mass", "mass-authors"]
    assert fig2.rows(["none", "mass-authors"]) == ["mass-authors"]
    assert fig2.rows(["none"]) == ["mass"]  # an empty row that says so, not no figure
    assert fig5.rows(["none", "critic"]) == ["critic", "mad"]
    assert RF.get("fig3_observation_noise").rows([]) == ["noise"]


def test_row_labels_name_the_row_only_when_there_are_several():
    fig2, fig5 = RF.get("fig2_mass"), RF.get("fig5_strong_attacks")
    assert fig2.row_ylabel("mass", 1) == ("return", {})
    assert fig2.row_ylabel("mass-authors", 2) == (
        "authors' mode: masses only\nreturn",
        {"fontsize": 8},
    )
    assert fig5.row_ylabel("mad", 2) == ("mad: return", {})
    assert fig5.row_ylabel("critic", 1) == ("return", {})


@pytest.mark.parametrize("name", list(RF.FIGURES))
def test_each_figure_has_its_own_text_with_the_shared_part_in_it(name):
    text = RF.figure_text(name)
    number = {"fig4_fgsm": "Fig. 4 (paper Appendix C)"}.get(name, f"Fig. {name[3]}")
    assert text.startswith(f"# {number}")
    sections = [
        "**What is plotted.**",
        "**How it maps to the paper.**",
        "**Deviations common to the robustness figures.**",
        "**Summary numbers.**",
    ]
    at = [text.index(s) for s in sections]
    assert at == sorted(at), name
    assert text.count(COMMON.read_text().rstrip("\n")) == 1
    assert "<!--" not in text and not text.endswith("\n")
    assert "paper" in text.rsplit("\n\n", 1)[-1]  # it ends with what the paper claims


def test_every_text_file_is_a_figures_or_included_by_one():
    used = {f"{name}.md" for name in RF.FIGURES}
    for name in RF.FIGURES:
        used |= {m["file"] for m in RF.INCLUDE.finditer((RF.TEXT_DIR / f"{name}.md").read_text())}
    assert {p.name for p in RF.TEXT_DIR.glob("*.md")} == used
    assert not RF.INCLUDE.search(COMMON.read_text())  # one level of includes


def test_an_include_line_becomes_the_file_it_names(tmp_path):
    (tmp_path / "fig3_observation_noise.md").write_text(
        "# Title\n\nbefore\n\n<!-- include: part.md -->\n\nafter\n"
    )
    (tmp_path / "part.md").write_text("the shared part\n")
    assert RF.figure_text("fig3_observation_noise", tmp_path) == (
        "# Title\n\nbefore\n\nthe shared part\n\nafter"
    )
    (tmp_path / "fig3_observation_noise.md").write_text("<!-- include: missing.md -->\n")
    with pytest.raises(FileNotFoundError):
        RF.figure_text("fig3_observation_noise", tmp_path)
