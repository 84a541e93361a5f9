"""The documentation a clone holds: every relative link resolves, no reference points outside
the repository, the README's findings are those of figures/, and the own-task page runs."""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import pytest

from paper_repro.frontdoor import END, START, findings_block, readme_findings, update_readme

REPO = Path(__file__).resolve().parent.parent
README = REPO / "README.md"
DOCS = sorted((REPO / "docs").glob("*.md"))
PAGES = [README, *DOCS]
FENCE = re.compile(r"^(```|~~~).*?^\1\s*$", flags=re.M | re.S)
LINK = re.compile(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
# References a reader of a clone cannot follow: a file the repository does not hold, a tracker.
OUTSIDE = re.compile(r"FACTS\.md|\bissues? #?\d+", flags=re.I)


def github_slug(heading: str) -> str:
    """The anchor GitHub gives a heading: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"<[^>]+>", "", heading).strip().lower()
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def anchors(markdown: str) -> set[str]:
    """The anchors of a markdown page's headings (outside code blocks), duplicates numbered."""
    seen: dict[str, int] = {}
    out = set()
    for line in FENCE.sub("", markdown).splitlines():
        m = re.match(r"^#{1,6}\s+(.+?)\s*#*\s*$", line)
        if not m:
            continue
        slug = github_slug(m.group(1))
        n = seen.get(slug, 0)
        seen[slug] = n + 1
        out.add(slug if n == 0 else f"{slug}-{n}")
    return out


def links(markdown: str) -> list[str]:
    """Link and image targets of a page, outside code blocks and inline code."""
    text = re.sub(r"`[^`\n]*`", "", FENCE.sub("", markdown))
    return LINK.findall(text)


def broken_links(page: Path) -> list[str]:
    out = []
    for target in links(page.read_text()):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target):  # https:, mailto:, ...
            continue
        path, _, anchor = target.partition("#")
        file = (page.parent / path).resolve() if path else page
        if not file.exists():
            out.append(f"{target}: no such file")
        elif anchor and file.suffix == ".md" and anchor not in anchors(file.read_text()):
            out.append(f"{target}: no heading #{anchor} in {file.name}")
    return out


def test_the_slugs_are_githubs():
    assert github_slug("Where `cppo-code`'s gains come from: the discount ablation") == (
        "where-cppo-codes-gains-come-from-the-discount-ablation"
    )
    assert github_slug("The theorems (Sections 3-4, Appendix B)") == (
        "the-theorems-sections-3-4-appendix-b"
    )
    assert anchors("# A\n## A\n```\n# not a heading\n```\n") == {"a", "a-1"}


def test_the_link_checker_finds_a_broken_link(tmp_path):
    (tmp_path / "other.md").write_text("# Here\n")
    page = tmp_path / "page.md"
    page.write_text(
        "[ok](other.md#here) [file](missing.md) [anchor](other.md#there) `[code](x.md)`\n"
        "```\n[fenced](y.md)\n```\n[web](https://example.org) ![img](other.md)\n"
    )
    assert broken_links(page) == [
        "missing.md: no such file",
        "other.md#there: no heading #there in other.md",
    ]


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_every_relative_link_resolves(page):
    assert broken_links(page) == []


def _notebook_text(path: Path) -> str:
    nb = json.loads(path.read_text())
    return "\n".join("".join(c["source"]) for c in nb["cells"])


@pytest.mark.parametrize(
    "path",
    [
        *PAGES,
        *sorted((REPO / "profiles").glob("*.toml")),
        *sorted((REPO / "notebooks").glob("*.ipynb")),
        *sorted((REPO / "notebooks" / "text").glob("*.md")),  # texts the notebooks show
    ],
    ids=lambda p: p.name,
)
def test_no_reference_points_outside_the_repository(path):
    text = _notebook_text(path) if path.suffix == ".ipynb" else path.read_text()
    found = [text[max(0, m.start() - 40) : m.end() + 10] for m in OUTSIDE.finditer(text)]
    if "PRE-REGISTERED" in text or "protocol in profiles/cppo-sensitivity.toml" in text:
        # A pre-registered protocol stays as it was committed before its runs (its old
        # "issue 20" names the tracker issue that asked for the study; docs/results.md says
        # what the study was): only that one reference is allowed there.
        found = [f for f in found if "issue 20" not in f.lower()]
    assert found == []


def test_the_readme_is_a_front_door():
    text = README.read_text()
    assert len(text.splitlines()) <= 250
    assert "make figures   # the main job" in text and "make test      # the test suite" in text
    assert "## Deviations" in text and "docs/method.md#deviations" in text
    for name in (p.stem for p in (REPO / "notebooks").glob("*.ipynb")):
        assert f"| `{name}` |" in text, f"the README has no line for {name}"
    for doc in DOCS:
        assert f"docs/{doc.name}" in text, f"the README does not link docs/{doc.name}"


def test_the_readmes_findings_are_those_of_the_shipped_figures():
    block = readme_findings(README.read_text())
    assert block is not None, f"README.md has no {START} ... {END} block"
    assert block == findings_block(REPO / "figures"), (
        "README.md's findings differ from figures/: run `paper-repro figures` (or "
        "paper_repro.frontdoor.update_readme) to rewrite them"
    )
    lines = [line for line in block.splitlines() if line.strip()]
    # the lead's five-task table (10), the front-door study (4), the other pre-registered
    # studies (1-2), lite's table (8), notes
    assert 5 <= len(lines) <= 30
    assert max(len(line.split()) for line in lines if not line.startswith("|")) <= 95


def test_the_findings_follow_a_corrected_verdict_and_the_readme_update_is_idempotent(tmp_path):
    import shutil

    import pandas as pd

    from paper_repro.frontdoor import ABLATION_SUMMARY, CLAIMS_SUMMARY, CLAIMS_TABLE

    figures = tmp_path / "figures"
    figures.mkdir()
    for name in (CLAIMS_TABLE, CLAIMS_SUMMARY, ABLATION_SUMMARY):
        shutil.copy(REPO / "figures" / name, figures / name)
    before = findings_block(figures)
    claims = pd.read_csv(figures / CLAIMS_TABLE)
    row = (
        (claims["claim"] == "mass")
        & (claims["disturbance"] == "mass")
        & (claims["target"] == "cppo-code")
        & (claims["env"] == "Swimmer-v5")
        & (claims["metric"] == "ret_disturbed")
    )
    # The shipped verdict: decided on its own p, not after the correction (suggestive).
    assert list(claims.loc[row, "verdict"]) == ["holds"]
    assert list(claims.loc[row, "verdict_corrected"]) == ["suggestive: holds"]
    claims.loc[row, "verdict_corrected"] = "holds"  # as if it had survived the correction
    claims.to_csv(figures / CLAIMS_TABLE, index=False)
    after = findings_block(figures)
    lines = [[x for x in t.splitlines() if x.startswith("| 5.3")][0] for t in (before, after)]
    ours = [line.split("; in the authors' mass mode")[-2].rsplit("|", 1)[-1] for line in lines]
    assert "(✓) Swimmer 0.92" in ours[0] and "(✓)" not in ours[1]
    assert "✓ Swimmer 0.92" in ours[1]
    # Without the column, the raw verdict is read.
    claims.drop(columns="verdict_corrected").to_csv(figures / CLAIMS_TABLE, index=False)
    raw = [x for x in findings_block(figures).splitlines() if x.startswith("| 5.3")][0]
    assert "(✓)" not in raw
    claims.to_csv(figures / CLAIMS_TABLE, index=False)  # back to the corrected table

    readme = tmp_path / "README.md"
    readme.write_text(f"# x\n\n{START}\nold\n{END}\n\nrest\n")
    assert update_readme(readme, figures) is True
    assert readme.read_text() == f"# x\n\n{START}\n{after}\n{END}\n\nrest\n"
    mtime = readme.stat().st_mtime_ns
    assert update_readme(readme, figures) is False and readme.stat().st_mtime_ns == mtime
    readme.write_text("# no block\n")
    with pytest.raises(ValueError, match="has no findings block"):
        update_readme(readme, figures)
    (figures / ABLATION_SUMMARY).unlink()
    with pytest.raises(FileNotFoundError, match="ablation_discount_summary.json is missing"):
        findings_block(figures)


def test_the_own_task_pages_commands_run_as_written_from_the_tasks_folder(tmp_path):
    """The page's command-line block, each line as written, from the folder that holds
    my_tasks.py and with no PYTHONPATH: the CLI finds the task's module there."""
    import os
    import shlex
    import subprocess

    text = (REPO / "docs" / "own-task.md").read_text()
    module = re.findall(r"```python\n(.*?)```", text, re.S)[0]
    (tmp_path / "my_tasks.py").write_text(module)
    (commands,) = re.findall(r"```bash\n(.*?)```", text, re.S)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    lines = [c for c in commands.splitlines() if c.strip()]
    assert len(lines) == 2 and all(c.startswith("paper-repro ") for c in lines)
    for line in lines:
        argv = shlex.split(line)[1:]
        # The console script, as a user types it (`python -m` would add the folder itself).
        script = Path(sys.executable).with_name("paper-repro")
        res = subprocess.run([str(script), *argv], cwd=tmp_path, env=env,
                             capture_output=True, text=True, timeout=300)  # fmt: skip
        assert res.returncode == 0, (line, res.stderr)
    assert (tmp_path / "runs" / "line-cli" / "done.json").is_file()
    assert len((tmp_path / "runs" / "line-cli-noise.csv").read_text().splitlines()) == 1 + 3


def test_the_own_task_page_runs_as_written(tmp_path, monkeypatch):
    """docs/own-task.md's two blocks: the module that registers the task, then train, load the
    policy and act with it, run as they stand."""
    import gymnasium as gym

    blocks = re.findall(r"```python\n(.*?)```", (REPO / "docs" / "own-task.md").read_text(), re.S)
    assert len(blocks) == 2
    module, script = blocks
    (tmp_path / "my_tasks.py").write_text(module)
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    scope: dict = {}
    try:
        exec(compile(script, "own-task.md", "exec"), scope)
    finally:
        sys.modules.pop("my_tasks", None)
        gym.registry.pop("PointOnALine-v0", None)
    result, action = scope["result"], scope["action"]
    assert result.complete and (tmp_path / "runs" / "line-cppo" / "done.json").is_file()
    assert len(result.progress) == 2 and result.config.algo == "cppo"
    assert result.config.max_ep_len == 30  # the registered limit, as the page says
    assert all(row["len_mean"] == 30 for row in result.progress)
    assert action.shape == (1,)


def test_each_study_section_matches_its_figures():
    """docs/results.md's generated block of each study (paper-hopper's "At the paper's budget",
    paper-rest's) is what paper_repro.frontdoor makes from figures/<profile>/ (rewritten by make
    figures), so its numbers cannot go stale."""
    from paper_repro.frontdoor import STUDY_FIGURES, study_block, study_markers

    text = (REPO / "docs" / "results.md").read_text()
    for profile in (STUDY_FIGURES, "paper-rest"):
        start, end = study_markers(profile)
        assert start in text and end in text, f"docs/results.md has no {profile} block"
        block = text.split(start, 1)[1].split(end, 1)[0].strip("\n")
        assert block == study_block(REPO / "figures", profile), (
            f"docs/results.md's {profile} section differs from figures/{profile}/: run "
            "`make figures` (or paper_repro.notebooks.update_study_sections) to rewrite it"
        )


def test_study_sections_are_rewritten_between_their_markers_and_kept_without_figures(tmp_path):
    from paper_repro.frontdoor import study_markers
    from paper_repro.notebooks import update_study_sections

    start, end = study_markers("paper-rest")
    hopper_start, hopper_end = study_markers("paper-hopper")
    md = tmp_path / "results.md"
    md.write_text(f"# R\n{start}\nold\n{end}\ntail\n{hopper_start}\nkept\n{hopper_end}\n")
    (tmp_path / "figures" / "paper-rest").mkdir(parents=True)
    summary = {
        "caption": "profile paper-rest, 1 seed",
        "finished_runs": {"ppo": 2, "cppo-code": 2},
        "complete_seeds": {"Ant-v5": [0], "Walker2d-v5": []},
        "primary_sentence": "P.",
        "answer": None,
    }
    (tmp_path / "figures" / "paper-rest" / "paper_rest_summary.json").write_text(
        json.dumps(summary)
    )
    assert update_study_sections(tmp_path / "figures", md) == ["paper-rest"]
    text = md.read_text()
    assert "old" not in text and "\ntail\n" in text and "\nkept\n" in text  # no figures: kept
    block = text.split(start, 1)[1].split(end, 1)[0]
    assert "**Status: 4 of 100 runs trained and evaluated**" in block
    assert (
        "on each task, the seeds finished in every cell of that task (Ant seed 0; Walker2d" in block
    )
    assert "- P." in block and "In words" not in block  # no answer before every run is in
    assert update_study_sections(tmp_path / "figures", md) == []  # unchanged: not rewritten
    summary.update(finished_runs={"ppo": 50, "cppo-code": 50}, answer="**Yes**: it does.")
    (tmp_path / "figures" / "paper-rest" / "paper_rest_summary.json").write_text(
        json.dumps(summary)
    )
    assert update_study_sections(tmp_path / "figures", md) == ["paper-rest"]
    block = md.read_text().split(start, 1)[1].split(end, 1)[0]
    assert "- In words: **Yes**: it does." in block and "interim" not in block


@pytest.mark.parametrize(
    "finished, seeds, waiting, says",
    [
        (
            19,
            [0, 1, 2],
            1,
            "uses the 3 seeds finished in all 6 cells (seeds 0-2); 1 finished "
            "run of the next seed waits for its other cells.",
        ),  # fmt: skip
        (24, [0, 1, 2, 3], 0, "uses the 4 seeds finished in all 6 cells (seeds 0-3). The"),
        (6, [0], 0, "uses the 1 seed finished in all 6 cells (seed 0)."),
        (60, list(range(10)), 0, None),  # complete: nothing is left out
    ],
)
def test_the_paper_budget_status_says_which_seeds_the_analysis_uses(
    tmp_path, finished, seeds, waiting, says
):
    from paper_repro.frontdoor import STUDY_FIGURES, STUDY_SUMMARY, study_block

    (tmp_path / STUDY_FIGURES).mkdir()
    summary = {
        "caption": "profile paper-hopper",
        "finished_runs": {"ppo": finished},
        "analysed_seeds": seeds,
        "waiting_runs": waiting,
    }
    (tmp_path / STUDY_FIGURES / STUDY_SUMMARY).write_text(json.dumps(summary))
    status = study_block(tmp_path).splitlines()[0]
    assert status.startswith(f"**Status: {finished} of 60 runs trained and evaluated**")
    if says is None:
        assert "The analysis uses" not in status and "interim" not in status
        assert (
            "partial grid" not in status and "the pre-registered analysis of all of them" in status
        )
    else:
        assert says in status and "**These are interim looks, not the study's result**" in status


def test_the_paper_budget_section_names_each_decided_row_and_each_lite_outcome(tmp_path):
    from paper_repro.frontdoor import STUDY_FIGURES, STUDY_SUMMARY, study_block

    (tmp_path / STUDY_FIGURES).mkdir()
    summary = {
        "finished_runs": {"ppo": 10},
        "families": [
            {"family": "primary", "rows": 1, "decided": 1, "decided_raw": 1},
            {"family": "S1 return", "rows": 5, "decided": 1, "decided_raw": 2},
            {"family": "S2 robustness", "rows": 12, "decided": 0, "decided_raw": 3},
        ],
        "decided_rows": {"S1 return": ["a vs b, final return: holds"], "S2 robustness": []},
        "family_numbers": {"S2 robustness": ["a vs b, drop: IQM 1 against 2; undecided"]},
        "vs_lite": {"leaves undecided": 1, "overturns": 1},
        "vs_lite_rows": {
            "leaves undecided": ["c vs d, drop under mass (lite: undecided, now: undecided)"],
            "overturns": ["a vs e, final return (lite: holds, now: does not hold)"],
        },
    }
    (tmp_path / STUDY_FIGURES / STUDY_SUMMARY).write_text(json.dumps(summary))
    lines = study_block(tmp_path).splitlines()
    assert (
        "- S1 return: 1 of 5 rows decided after the correction (2 on their own p): "
        "a vs b, final return: holds."
    ) in lines
    s2 = lines.index(
        "- S2 robustness: 0 of 12 rows decided after the correction (3 on their own p)."
    )
    assert lines[s2 + 1] == "  - a vs b, drop: IQM 1 against 2; undecided."  # its rows spelled out
    # A pooled correlation read again within tasks sits under its family, marked exploratory.
    summary["within_tasks"] = [
        {"family": "S2 robustness", "cells": "c", "x": "dose", "metric": "norm_drop",
         "rho": -0.25, "p": 0.31, "n": 30, "tasks": 3},
        {"family": "S2 robustness", "cells": "c", "x": "dose", "metric": "drop",
         "rho": None, "p": None, "n": 2, "tasks": 1},
    ]  # fmt: skip
    (tmp_path / STUDY_FIGURES / STUDY_SUMMARY).write_text(json.dumps(summary))
    again = study_block(tmp_path).splitlines()
    assert again[s2 + 2 : s2 + 4] == [
        "  - *Exploratory, not in the plan:* c runs, dose against normalised drop within tasks"
        " (each task's runs ranked on their own, so what a task sets in both measures counts"
        " for nothing): rho = -0.25 across 30 runs of 3 tasks, p = 0.31.",
        "  - *Exploratory, not in the plan:* c runs, dose against drop within tasks (each task's"
        " runs ranked on their own, so what a task sets in both measures counts for nothing):"
        " too few runs (2).",
    ]
    del summary["within_tasks"]
    assert not any("primary:" in line for line in lines)
    outcomes = lines[lines.index(next(x for x in lines if x.startswith("- Lite's"))) + 1 :]
    assert outcomes == [  # the decided changes first, one line per comparison
        "  - overturns (1):",
        "    - a vs e, final return (lite: holds, now: does not hold).",
        "  - leaves undecided (1):",
        "    - c vs d, drop under mass (lite: undecided, now: undecided).",
        "  - no longer decided: none.",
        "  - confirms: none.",
        "  - decides: none.",
    ]
    # Lite decided none of the rows: the three outcomes of a decided lite row are named at once.
    summary["vs_lite"] = {"leaves undecided": 1}
    (tmp_path / STUDY_FIGURES / STUDY_SUMMARY).write_text(json.dumps(summary))
    assert study_block(tmp_path).splitlines()[-2:] == [
        "  - overturns, no longer decided, confirms: none; lite decided none of these rows"
        " after its correction.",
        "  - decides: none.",
    ]


def test_the_findings_begin_with_the_studys_answer_when_its_figures_are_there(tmp_path):
    import shutil

    from paper_repro.frontdoor import (
        ABLATION_SUMMARY,
        CLAIMS_SUMMARY,
        CLAIMS_TABLE,
        STUDY_FIGURES,
        STUDY_SUMMARY,
    )

    figures = tmp_path / "figures"
    figures.mkdir()
    for name in (CLAIMS_TABLE, CLAIMS_SUMMARY, ABLATION_SUMMARY):
        shutil.copy(REPO / "figures" / name, figures / name)
    without = findings_block(figures)
    assert "At the paper's budget" not in without and "The Hopper study" not in without
    (figures / STUDY_FIGURES).mkdir()
    summary = {"finished_runs": {"ppo": 7, "trpo": 5}, "primary_sentence": "**Primary**: x."}
    (figures / STUDY_FIGURES / STUDY_SUMMARY).write_text(json.dumps(summary))
    lines = findings_block(figures).splitlines()
    # The Hopper study's answer comes first (the lead's table needs paper-rest's figures too),
    # then lite's detail.
    assert lines[0].startswith("**The Hopper study** (Hopper, 10 seeds x 3M steps, 12 of 60")
    assert "(docs/results.md#at-the-papers-budget-hopper)" in lines[0]
    assert lines[1] == "- **Primary**: x."  # a summary without the effect: its sentence alone
    assert any(line.startswith("**On the lite grid**") for line in lines[2:])
    assert "## At the paper's budget: Hopper" in (REPO / "docs" / "results.md").read_text()


def test_the_findings_name_each_other_pre_registered_study_running_or_with_its_primary(tmp_path):
    from paper_repro.frontdoor import _other_study_lines, study_runs
    from paper_repro.studies import load_studies

    all_studies = load_studies()
    read = {"paper-rest", "paper-hopper"}  # paper-budget's studies: the lead's lines give them
    assert all_studies.lead.profile == "paper-budget"
    studies = [
        s
        for s in all_studies.studies.values()
        if s.question and not (s.front_door or s.lead or s.profile in read)
    ]
    assert [s.profile for s in studies] == ["dose-hopper"]
    (first,) = studies
    total = study_runs(first.profile)
    (tmp_path / first.profile).mkdir()
    summary = tmp_path / first.profile / first.summary
    summary.write_text(json.dumps({"finished_runs": {"a": 3, "b": 4}, "primary_sentence": "P."}))
    (line,) = _other_study_lines(tmp_path)
    assert line.startswith("- **Pre-registered and running**")
    assert (
        f"[`{first.profile}`](profiles/{first.profile}.toml): {first.question} 7 of {total}" in line
    )
    assert "P." not in line  # a partial study's interim primary is not a finding
    assert not any(f"`{name}`" in line for name in (*read, "paper-budget"))
    summary.write_text(json.dumps({"finished_runs": {"a": total}, "primary_sentence": "P."}))
    (done,) = _other_study_lines(tmp_path)
    evidence = f" ([evidence]({first.evidence}))" if first.evidence else ""
    assert (
        done
        == f"- [`{first.profile}`](profiles/{first.profile}.toml) ({total} runs, pre-registered): {first.question} P{evidence}."
    )
    # Where the notebook gives the answer in plain words, the line gives that instead.
    summary.write_text(
        json.dumps({"finished_runs": {"a": total}, "primary_sentence": "P.", "answer": "Yes: A."})
    )
    (done,) = _other_study_lines(tmp_path)
    assert done.endswith(f"{first.question} Yes: A{evidence}.") and "P." not in done


def test_the_readmes_headline_figures_are_lites_until_the_paper_budget_studies_are_complete(
    tmp_path,
):
    """The README shows the generated headline block; with a read study still running it is
    lite's (and says when they give way), once every read study is complete it is the paper's
    budget set, with lite's a link away in docs/results.md (which has them, under that anchor)."""

    from paper_repro.frontdoor import (
        BUDGET_FIGURES,
        HEADLINE_END,
        HEADLINE_START,
        LITE_FIGURES,
        LITE_HEADLINE,
        headline_block,
        study_runs,
    )

    text = README.read_text()
    shipped = text.split(HEADLINE_START, 1)[1].split(HEADLINE_END, 1)[0].strip("\n")
    assert shipped == headline_block(REPO / "figures"), "run paper_repro.frontdoor.update_readme"
    results_md = (REPO / "docs" / "results.md").read_text()
    assert "### Lite's headline figures" in results_md and LITE_HEADLINE.endswith(
        "#lites-headline-figures"
    )
    for name, _, _ in LITE_FIGURES:
        assert f"](../figures/{name})" in results_md

    figures = tmp_path / "figures"
    for name, _, _ in LITE_FIGURES:
        (figures / name).parent.mkdir(parents=True, exist_ok=True)
        (figures / name).write_bytes(b"png")
    (figures / "paper-budget").mkdir()
    for name, _, _ in BUDGET_FIGURES:
        (figures / "paper-budget" / name).write_bytes(b"png")
    summaries = {}
    for study, own in (("paper-rest", "paper_rest"), ("paper-hopper", "paper_hopper")):
        (figures / study).mkdir()
        summaries[study] = figures / study / f"{own}_summary.json"
        summaries[study].write_text(json.dumps({"finished_runs": {"a": study_runs(study)}}))
    summaries["paper-rest"].write_text(json.dumps({"finished_runs": {"a": 99}}))  # one to go
    running = headline_block(figures)
    assert "![The return claims" in running and "figures/paper-budget/" in running
    assert "](figures/paper-budget/" not in running  # named as what comes, not shown
    summaries["paper-rest"].write_text(json.dumps({"finished_runs": {"a": 60, "b": 40}}))
    done = headline_block(figures)
    images = [line for line in done.splitlines() if line.startswith("![")]
    assert [i.split("](")[1] for i in images] == [
        f"figures/paper-budget/{name})" for name, _, _ in BUDGET_FIGURES
    ]
    assert f"]({LITE_HEADLINE})" in done and "claims_return.png" not in done
    (figures / "paper-budget" / "fig2_mass.png").unlink()
    with pytest.raises(FileNotFoundError, match="fig2_mass.png"):
        headline_block(figures)


def test_a_study_block_marks_equivalent_rows_exploratory_only_when_the_margin_came_after(
    tmp_path,
):
    from paper_repro.frontdoor import study_block

    summary = {
        "finished_runs": {"ppo": 10},
        "families": [{"family": "S2 robustness", "rows": 4, "decided": 0, "decided_raw": 0}],
        "equivalent_rows": {"S2 robustness": ["a vs b, drop: +1% (90 % [-2%, +4%]) in ±10%"]},
    }
    lines = {}
    # paper-hopper's margin was set after its runs; paper-rest registered its margin.
    for profile in ("paper-hopper", "paper-rest"):
        (tmp_path / profile).mkdir()
        name = (
            "paper_hopper_summary.json" if profile == "paper-hopper" else "paper_rest_summary.json"
        )
        (tmp_path / profile / name).write_text(json.dumps(summary))
        block = study_block(tmp_path, profile).splitlines()
        lines[profile] = [x for x in block if x.startswith("  - equivalent within")]
    tail = ", 1 of 4: a vs b, drop: +1% (90 % [-2%, +4%]) in ±10%."
    assert lines["paper-hopper"] == ["  - equivalent within the margin (exploratory)" + tail]
    assert lines["paper-rest"] == ["  - equivalent within the pre-registered margin" + tail]
