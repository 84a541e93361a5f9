"""The README's first screen: what the package found, generated from the notebooks' outputs.

:func:`findings_block` turns the claims table and the discount ablation's summary of a figures
folder into a few lines of markdown: each of the paper's claims with its verdict for ``cppo``
(Appendix A), ``cppo-tuned`` and ``cppo-code``, two lines on the claims that are not about CPPO,
and what the discount ablation attributes. :func:`update_readme` writes them between the
README's markers (:data:`START`, :data:`END`); ``paper-repro figures`` calls it after writing the
shipped ``figures/``, and a test fails when README and figures disagree, so the README's
numbers cannot go stale.

Inputs (all in the figures folder):

* ``claims.csv`` (the ``claims`` notebook): one row per claim, task and comparison, with its
  verdict; ``claims_summary.json`` for the profile and seeds;
* ``ablation_discount_summary.json`` (the ``ablation_discount`` notebook): ``verdicts``, one
  row per comparison of the 2 x 2 design.

The findings open with the lead study of ``notebooks/studies.toml`` (``lead``: the paper's budget
on all five tasks): per task, what the CVaR term does to the final return at a matched discount
and as the paper compares, each from the claims table of the study that ran the task
(``figures/<study>/<own>_claims.csv``, rows chosen by
:func:`paper_repro.analysis.claims.cvar_term_rows`), and the pooled primary once its study is
complete; then the front-door study's answer, the other pre-registered studies, and lite.

Every verdict is read through :func:`verdict_of`, which prefers a corrected verdict
(``verdict_corrected``, for example after a multiple-testing correction) where a row has one.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import pandas as pd

from paper_repro.analysis.claims import (
    TERM_BASELINE,
    TERM_TARGET,
    cell_discounts,
    comparison_in_words,
    correlation_label,
    cvar_term_rows,
)
from paper_repro.io import read_table, write_text_atomic
from paper_repro.studies import load_studies

START = "<!-- findings:start -->"
END = "<!-- findings:end -->"
# The study the findings lead with (notebooks/studies.toml's front_door) and its summary file
# (none outside the repository: then its findings are missing, as its figures would be).
_STUDIES = load_studies()
_FRONT_STUDY = _STUDIES.front_door
STUDY_FIGURES = _FRONT_STUDY.profile if _FRONT_STUDY else ""  # figures/<profile>/
STUDY_SUMMARY = _FRONT_STUDY.summary if _FRONT_STUDY else "(no front-door study)"


def _profile(profile: str) -> Any:
    """``profiles/<profile>.toml``, loaded (imported here: the profiles import the algorithms)."""
    from paper_repro.profiles import load_profile

    return load_profile(profile)


def study_runs(profile: str = STUDY_FIGURES) -> int:
    """The runs of the study's profile (``profiles/<profile>.toml``: cells x envs x seeds)."""
    return len(_profile(profile).jobs())


def _finished(summary: Mapping[str, Any]) -> int:
    """The runs a study's summary counts as trained and evaluated."""
    return sum(summary.get("finished_runs", {}).values())


def _lead_studies() -> list[str]:
    """The studies whose runs the lead study reads (its profile's ``[[reference]]`` folders), in
    its order; none without a lead."""
    lead = _STUDIES.lead
    refs = _profile(lead.profile).references if lead else ()
    return list(dict.fromkeys(Path(ref.results).name for ref in refs))


def study_design(profile: str) -> str:
    """A profile's design in words: ``"Hopper, 10 seeds x 3M steps"``."""
    prof = _profile(profile)
    envs = ", ".join(_short_env(e) for e in prof.envs)
    return f"{envs}, {len(prof.seeds)} seeds x {prof.total_steps / 1e6:g}M steps"


# What the study does to a lite verdict (claims.compare_with_lite), the decided changes first.
LITE_OUTCOMES = ("overturns", "no longer decided", "confirms", "decides", "leaves undecided")
CLAIMS_TABLE = "claims.csv"
CLAIMS_SUMMARY = "claims_summary.json"
ABLATION_SUMMARY = "ablation_discount_summary.json"
CORRECTED = "verdict_corrected"  # preferred over "verdict" where a row has it
TARGETS = {t.cell: t.label for t in _STUDIES.targets}  # the table's columns
# The paper's claims about CPPO, in its order: claim id of claims.csv -> the table's row label.
# "return" is read pooled over the tasks (best-policy return against every baseline), the
# robustness claims task by task (the return under the disturbance against PPO's).
CPPO_CLAIMS = {
    "return": "5.2: a better policy than every baseline (best-policy return, over all tasks)",
    "mass": "5.3: a higher return than PPO when the masses change",
    "noise": "5.4: a higher return than PPO under observation noise",
    "fgsm": "App. C: a higher return than PPO under FGSM attacks",
}
HOLDS, FAILS, UNDECIDED = "holds", "does not hold", "undecided"
# Decided on the row's own p, not after the correction within its family: not a finding.
SUG_HOLDS, SUG_FAILS = "suggestive: holds", "suggestive: does not hold"
VERDICTS = (HOLDS, FAILS, SUG_HOLDS, SUG_FAILS, UNDECIDED)
EVIDENCE = "docs/results.md#verdicts"
ABLATION_EVIDENCE = "docs/results.md#where-cppo-codes-gains-come-from-the-discount-ablation"
OVERVIEW = "figures/claims_overview.md"


def _label(disturbance: str) -> str:
    """A disturbance's name in prose (its registry entry's label: "FGSM", "MAD")."""
    from paper_repro.disturbances import DISTURBANCES

    entry = DISTURBANCES.get(disturbance)
    return disturbance if entry is None else entry.label


def verdict_of(row: Mapping[str, Any]) -> str:
    """A row's verdict: ``verdict_corrected`` where present and filled, else ``verdict``."""
    corrected = row.get(CORRECTED)
    if isinstance(corrected, str) and corrected.strip():
        return corrected.strip()
    return str(row["verdict"]).strip()


def _with_verdicts(rows: Iterable[Mapping[str, Any]] | pd.DataFrame) -> pd.DataFrame:
    """``rows`` with a column ``final``: each row's verdict (:func:`verdict_of`), checked."""
    df = pd.DataFrame(rows).copy()
    # "undecided at 5 seeds" (the wording of verdict_text) reads as undecided.
    df["final"] = [
        UNDECIDED if v.startswith(UNDECIDED) else v
        for v in (verdict_of(r) for r in df.to_dict(orient="records"))
    ]
    unknown = set(df["final"]) - set(VERDICTS)
    if unknown:
        raise ValueError(f"unknown verdict(s) {sorted(unknown)}; allowed: {', '.join(VERDICTS)}")
    return df


def _read(figures: Path, name: str) -> Path:
    path = figures / name
    if not path.is_file():
        raise FileNotFoundError(
            f"{path} is missing: the README's findings are made from it (run `paper-repro "
            "figures`, which writes it)"
        )
    return path


def _short_env(env_id: str) -> str:
    return env_id.split(":")[-1].rsplit("-v", 1)[0]


def _p(x: Any) -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{float(x):.2f}"


def _names(items: list[str]) -> str:
    return ", ".join(items)


MARK = {HOLDS: "✓", FAILS: "✗", SUG_HOLDS: "(✓)", SUG_FAILS: "(✗)", UNDECIDED: "?"}
ORDER = (FAILS, SUG_FAILS, UNDECIDED, SUG_HOLDS, HOLDS)  # how a cell lists its comparisons


def _overall(verdicts: Iterable[str]) -> str:
    """A claim about every baseline (or task): holds if every comparison holds, does not hold
    if any does not (after the correction), undecided otherwise (suggestive rows decide
    nothing)."""
    vs = set(verdicts)
    return FAILS if FAILS in vs else (HOLDS if vs == {HOLDS} else UNDECIDED)


def _return_cell(rows: pd.DataFrame) -> str:
    """One target against every baseline, pooled over the tasks (``env == "all"``)."""
    if rows.empty:
        return "not run"
    parts = []
    for v in ORDER:
        sub = rows[rows["final"] == v]
        if len(sub):
            parts.append(
                f"{MARK[v]} " + _names([f"`{r.baseline}` {_p(r.poi)}" for r in sub.itertuples()])
            )
    return f"**{_overall(rows['final'])}** ({'; '.join(parts)})"


def _per_task_cell(rows: pd.DataFrame) -> str:
    """One target against PPO under one disturbance, task by task (disturbed return)."""
    if rows.empty:
        return "not run"
    n, parts = len(rows), []
    for v in ORDER:
        sub = rows[rows["final"] == v]
        if len(sub) == n:
            parts.append(f"{MARK[v]} on all {n} tasks")
        elif v == UNDECIDED and len(sub):
            parts.append(f"? on {len(sub)} of {n}")
        elif len(sub):
            parts.append(
                f"{MARK[v]} "
                + _names([f"{_short_env(r.env)} {_p(r.poi)}" for r in sub.itertuples()])
            )
    return f"**{_overall(rows['final'])}** ({'; '.join(parts)})"


def _tally(rows: pd.DataFrame, what: str = "") -> str:
    """'2 of 30 cells (20 suggestive, 8 undecided)': how many comparisons hold after the
    correction, and what the others are."""
    counts = {v: int((rows["final"] == v).sum()) for v in VERDICTS}
    suggestive = counts[SUG_HOLDS] + counts[SUG_FAILS]
    rest = [
        f"{counts[FAILS]} opposite",
        f"{suggestive} suggestive",
        f"{counts[UNDECIDED]} undecided",
    ]
    rest = [r for r in rest if not r.startswith("0 ")]
    what = f" {what}" if what else ""
    return f"{counts[HOLDS]} of {len(rows)}{what}" + (f" ({', '.join(rest)})" if rest else "")


def _caption(figures: Path) -> str:
    summary = json.loads(_read(figures, CLAIMS_SUMMARY).read_text())
    params = summary.get("parameters", {})
    bits = [f"profile `{params.get('profile', '?')}`"]
    if summary.get("seeds"):
        bits.append(str(summary["seeds"]))
    if params.get("quick"):
        bits.append("QUICK RUN, not a result")
    return ", ".join(bits)


# Families of rows added after the grid ran (exploratory), counted apart from the paper's claims.
EXPLORATORY_FAMILY_PREFIXES = ("return_smoothed:",)


def _questions(figures: Path) -> str:
    """How many questions the claims asked, and what the correction leaves of the answers."""
    summary = json.loads(_read(figures, CLAIMS_SUMMARY).read_text())
    families = [
        f
        for f in summary.get("families") or []
        if not str(f["family"]).startswith(EXPLORATORY_FAMILY_PREFIXES)
    ]
    if not families:
        return ""
    rows = sum(f["rows"] for f in families)
    raw = sum(f["decided_raw"] for f in families)
    kept = sum(f["decided_corrected"] for f in families)
    rate = summary.get("per_row_null_rate")
    null = f" (about {rows * rate:.0f} would be decided if no claim held anywhere)" if rate else ""
    return (
        f"Of {rows} questions in {len(families)} families, {raw} are decided on their own "
        f"p{null} and {kept} after Holm's correction within each family."
    )


def _tally_decided(rows: pd.DataFrame) -> str:
    decided = int(rows["final"].isin([HOLDS, FAILS]).sum())
    return f"{decided} of {len(rows)} comparisons"


def _ablation_label(r: Mapping[str, Any]) -> str:
    metric, dist = r["metric"], r.get("disturbance", "none")
    if metric == "best_ret_mean":
        what = "best-policy return"
    elif metric == "final_ret":
        what = "final return"
    elif metric == "ret_undisturbed":
        what = "undisturbed return"
    elif metric == "ret_disturbed":
        what = f"{_label(dist)} return"
    else:
        what = f"{_label(dist)} {metric}"
    env = "pooled" if r["env"] == "all" else _short_env(r["env"])
    return f"{env} {what}"


def _ablation_lines(figures: Path, claims: pd.DataFrame) -> list[str]:
    summary = json.loads(_read(figures, ABLATION_SUMMARY).read_text())
    ab = _with_verdicts(summary["verdicts"])
    comparisons = {(c["target"], c["baseline"]): c for c in summary.get("comparisons", [])}
    cvar = ab[ab["claim"] == "cvar_term"]
    discount = ab[ab["claim"] == "discount"]
    envs = sorted(set(ab["env"]) - {"all"})
    # cppo-code's wins over PPO in the claims on the ablation's tasks, and what explains each.
    claim_metric = {"return": None, "mass": "mass", "noise": "noise", "fgsm": "fgsm"}
    candidates = claims[
        (claims["target"] == "cppo-code")
        & (claims["baseline"] == "ppo")
        & claims["env"].isin(envs)
        & claims["metric"].isin(["best_ret_mean", "final_ret", "ret_disturbed"])
        & claims["claim"].isin(list(claim_metric))
        & claims["disturbance"].isin(["none", *claim_metric])  # ours, not the authors' mass mode
    ]
    # Its wins: decided after the correction, or failing that, those decided on their own p.
    wins = candidates[candidates["final"] == HOLDS]
    suggestive = wins.empty
    if suggestive:
        wins = candidates[candidates["final"] == SUG_HOLDS]
    to_cvar, to_discount, neither = [], [], []

    def cell(frame: pd.DataFrame, w: Mapping[str, Any], dist: str) -> pd.DataFrame:
        return frame[
            (frame["env"] == w["env"])
            & (frame["metric"] == w["metric"])
            & (frame["disturbance"] == dist)
        ]

    for w in wins.to_dict(orient="records"):
        dist = claim_metric[w["claim"]] or "none"
        label = _ablation_label({**w, "disturbance": dist})
        matched = cell(cvar[cvar["target"] == "cppo-code"], w, dist)  # both at gamma 0.999
        decided = [HOLDS, SUG_HOLDS] if suggestive else [HOLDS]
        if matched["final"].isin(decided).any():
            to_cvar.append(label)
        elif cell(discount, w, dist)["final"].isin(decided).any():
            to_discount.append(label)
        else:
            p = matched["poi"]
            neither.append(label + (f" (CVaR term P = {_p(p.iloc[0])})" if len(p) else ""))
    wins_text = (
        _names(
            [
                _ablation_label({**w, "disturbance": claim_metric[w["claim"]] or "none"})
                for w in wins.to_dict(orient="records")
            ]
        )
        or "none"
    )
    held = []
    for r in cvar[cvar["final"].isin([HOLDS, FAILS]) & (cvar["env"] != "all")].to_dict("records"):
        c = comparisons.get((r["target"], r["baseline"]), {})
        at = f", {c['discounts']}" if c.get("discounts") else ""
        held.append(f"{MARK[r['final']]} {_ablation_label(r)} ({_p(r['poi'])}{at})")
    how = (
        "(only suggestively: no such win survives the correction; the attribution below is "
        "at the same level)"
        if suggestive
        else "(after the correction)"
    )
    n_sug = int(cvar["final"].isin([SUG_HOLDS, SUG_FAILS]).sum())
    lines = [
        f"- **The discount ablation** ({', '.join(_short_env(e) for e in envs)}; "
        f"[evidence]({ABLATION_EVIDENCE})): `cppo-code` beats PPO there in {wins_text} {how}. "
        f"The CVaR term at a matched discount explains {_names(to_cvar) or 'none of them'}; "
        f"the discount alone (0.999 against 0.99) explains {_names(to_discount) or 'none'}; "
        f"neither is shown for {_names(neither) or 'none'}.",
        f"- At a matched discount the CVaR term decides {_tally_decided(cvar)} after the "
        f"correction ({n_sug} only suggestively): {_names(held) or 'nothing'}.",
    ]
    return lines


def findings_block(figures_dir: str | os.PathLike) -> str:
    """The README's findings, as markdown, from the figures folder ``figures_dir``.

    Raises:
        FileNotFoundError: an input (:data:`CLAIMS_TABLE`, :data:`CLAIMS_SUMMARY`,
            :data:`ABLATION_SUMMARY`) is missing.
        ValueError: a verdict is none of holds, does not hold, undecided.
    """
    figures = Path(figures_dir)
    claims = _with_verdicts(read_table(_read(figures, CLAIMS_TABLE)))
    header = "| the paper's claim | " + " | ".join(TARGETS.values()) + " |"
    study = _lead_lines(figures) + _study_lines(figures) + _other_study_lines(figures)
    lines = [*study, ""] if study else []
    lines += [
        f"**On the lite grid**, the detail ({_caption(figures)}): ✓ holds, ✗ does not hold, "
        "(✓)/(✗) only suggestive, ? undecided (the words are defined below); the numbers are "
        f"P(target better than baseline). {_questions(figures)} "
        f"Evidence: [the verdicts]({EVIDENCE}), [every comparison]({OVERVIEW}).",
        "",
        header,
        "|---|" + "---|" * len(TARGETS),
    ]
    for claim, label in CPPO_CLAIMS.items():
        cells = []
        for target in TARGETS:
            rows = claims[(claims["claim"] == claim) & (claims["target"] == target)]
            if claim == "return":
                rows = rows[(rows["metric"] == "best_ret_mean") & (rows["env"] == "all")]
                cells.append(_return_cell(rows))
            else:
                rows = rows[(rows["metric"] == "ret_disturbed") & (rows["env"] != "all")]
                cell = _per_task_cell(rows[rows["disturbance"] == claim])
                authors = rows[rows["disturbance"] == f"{claim}-authors"]
                if len(authors):  # the mass claim in the authors' mode too
                    cell += f"; in the authors' mass mode {_per_task_cell(authors)}"
                cells.append(cell)
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    lines.append("")
    degrades = claims[claims["claim"] == "degrades"]
    if len(degrades):
        held = [
            f"{_short_env(r['env'])} {_label(r['disturbance'])}"
            for r in degrades[degrades["final"] == HOLDS].to_dict("records")
        ]
        lines.append(
            "- **Every algorithm degrades under the disturbances** (5.3-5.4, App. C; each "
            "algorithm counted once): holds in "
            f"{_tally(degrades, '(task, disturbance) cells')}"
            + (f": {_names(held)}." if held else ".")
        )
    low = claims[claims["claim"] == "low_vfr"]
    if len(low):
        parts = []
        for i, baseline in enumerate(
            sorted(set(low["baseline"].dropna()), key=lambda b: b != "ppo")
        ):
            b = low[low["baseline"] == baseline]
            vfr = b[b["metric"].isin(["vfr_critic", "vfr_mc"])]
            drop = b[b["metric"] == "drop"]
            if i == 0:
                parts.append(
                    f"a lower VFR than `{baseline}` in {_tally(vfr, 'comparisons')}, a smaller "
                    f"drop in {_tally(drop)}"
                )
            else:
                parts.append(f"against `{baseline}`, {_tally(vfr)} and {_tally(drop)}")
        targets = ", ".join(f"`{t}`" for t in dict.fromkeys(low["target"]))
        lines.append(
            f"- **VPG and PG-CMDP have a low VFR and stay robust** (5.3-5.4; {targets}, per "
            f"task, both VFR estimates): {'; '.join(parts)}."
        )
    lines += _exploratory_line(claims)
    lines += _ablation_lines(figures, claims)
    return "\n".join(lines)


def _lead_lines(figures: Path) -> list[str]:
    """The lead study's answer over its tasks (notebooks/studies.toml's ``lead``): a heading with
    the runs so far, one table row per task with what the CVaR term does to the final return (at
    a matched discount, and as the paper compares), each from the claims table of the study that
    ran the task, and the primary of the study whose primary pools tasks. A task whose study is
    still running says so and gives no number. None without every read study's figures."""
    lead = _STUDIES.lead
    if lead is None:
        return []
    prof = _profile(lead.profile)
    by_env: dict[str, tuple[Any, pd.DataFrame, dict[str, Any]]] = {}  # env -> its study's
    done = total = 0
    pooled: list[str] = []
    drops = []  # the term's rows on the drop, of the complete studies
    for name in _lead_studies():
        study = _STUDIES.studies[name]
        claims_path = figures / name / f"{study.own[0]}_claims.csv"
        summary_path = figures / name / study.summary
        if not (claims_path.is_file() and summary_path.is_file()):
            return []
        summary = json.loads(summary_path.read_text())
        finished, runs = _finished(summary), study_runs(name)
        done, total = done + finished, total + runs
        study_prof = _profile(name)
        plan = study_prof.plan
        claims = read_table(claims_path)
        cells, exploratory = cell_discounts(study_prof), plan.exploratory if plan else ()
        rows = cvar_term_rows(claims, cells, exploratory)
        if finished >= runs:
            drop = cvar_term_rows(claims, cells, exploratory, metric="drop")
            drops.append(drop[drop["comparison"] == "term"])
        state = dict(
            summary, complete=finished >= runs, margin_after=plan and plan.margin_set_after
        )
        for env in study_prof.envs:
            by_env[env] = (study_prof, rows[rows["env"] == env], state)
        primary = (summary.get("primary") or [{}])[0]
        if primary.get("env", "all") == "all" and len(study_prof.envs) > 1:
            pooled.append(_pooled_line(name, study_prof, summary, finished >= runs))
    link = " and ".join(f"[`{n}`](profiles/{n}.toml)" for n in _lead_studies())
    lines = [
        f"**{lead.title}** ({study_design(lead.profile)}; {done} of {total} runs of the "
        f"pre-registered {link}; [evidence]({lead.evidence})). The question: {lead.question}",
        *pooled,
        "- **Task by task**, on final return: the effect of the first cell over the second (its "
        "IQM, relative) with its 90% interval, and the verdict after the family's correction:",
        "",
        "| task | CPPO's discount | the CVaR term alone (both at the same discount) | "
        "`cppo-code` vs `ppo`, as the paper compares |",
        "|---|---|---|---|",
    ]
    for env in prof.envs:
        if env not in by_env:
            continue
        study_prof, rows, state = by_env[env]
        gamma = study_prof.run_config(TERM_TARGET, env).gamma  # the task's CPPO discount
        if not state["complete"]:
            seeds = (state.get("complete_seeds") or {}).get(env, state.get("analysed_seeds", []))
            running = f"running: {len(seeds)} of {len(study_prof.seeds)} seeds"
            lines.append(f"| {_short_env(env)} | {gamma:g} | {running} | {running} |")
            continue
        after = bool(state["margin_after"])
        term = rows[rows["comparison"] == "term"].to_dict("records")
        paper = rows[rows["comparison"] == "paper"].to_dict("records")
        term_cell = "; ".join(_term_cell(r, after, len(term) > 1) for r in term) or "not asked"
        same = any((r["target"], r["baseline"]) == (TERM_TARGET, TERM_BASELINE) for r in term)
        paper_cell = (
            "the same comparison"
            if same
            else "; ".join(_term_cell(r, after) for r in paper) or "not asked"
        )
        lines.append(f"| {_short_env(env)} | {gamma:g} | {term_cell} | {paper_cell} |")
    robust = _term_robustness_line(pd.concat(drops) if drops else pd.DataFrame(), prof.envs)
    if robust:
        lines[len(pooled) + 1 : len(pooled) + 1] = [robust]
    return [*lines, ""]


def _term_robustness_line(drops: pd.DataFrame, envs: Iterable[str]) -> str:
    """What the CVaR term alone does to the drop under each disturbance, over the tasks whose
    study is complete: how many rows are decided each way after the family's correction, the
    span of their 90% intervals, and how many are equivalent ("" without such rows)."""
    if drops.empty or drops["effect_lo90"].isna().all():
        return ""
    tasks = [_short_env(e) for e in envs if e in set(drops["env"])]
    verdicts = drops["verdict_corrected"]
    smaller, larger = int((verdicts == "holds").sum()), int((verdicts == "does not hold").sum())
    eq = int((drops["equivalence_corrected"] == "equivalent").sum())
    n, n_dist = len(drops), drops["disturbance"].nunique()
    return (
        f"- **Robustness, the CVaR term alone** ({_names(tasks)}: the drop under each of "
        f"{n_dist} disturbances, both cells at the same discount; the tasks whose study is "
        f"complete): a smaller drop in {smaller} and a larger one in {larger} of {n} rows after "
        "each family's correction; every effect lies within "
        f"{drops['effect_lo90'].min():+.0%} to {drops['effect_hi90'].max():+.0%} of the "
        f"undisturbed return (90% intervals), and {eq} of {n} are shown equivalent within "
        f"±{float(drops['margin'].iloc[0]):.0%}."
    )


def _term_cell(row: Mapping[str, Any], margin_after: bool = False, named: bool = False) -> str:
    """One comparison of the lead table: "+2.5% [-2.2%, +8.3%], undecided; equivalent" (an
    equivalence on a margin set after the study says so), with its cells and discount first
    when a task has two such rows."""
    effect = row.get("effect")
    if effect is None or not math.isfinite(float(effect)):
        return "too few runs"
    verdict = row.get("verdict_corrected") or "undecided"
    verdict = f"**{verdict}**" if verdict in ("holds", "does not hold") else verdict
    text = (
        f"{float(effect):+.1%} [{float(row['effect_lo90']):+.1%}, "
        f"{float(row['effect_hi90']):+.1%}], {verdict}"
    )
    if row.get("equivalence_corrected") == "equivalent":
        text += "; **equivalent**" + (" (margin set after the study)" if margin_after else "")
    if row.get("exploratory"):
        text += " (exploratory)"
    if named:
        text = f"at {row['gamma_target']:g} (`{row['target']}` vs `{row['baseline']}`): {text}"
    return text


def _pooled_line(name: str, prof: Any, summary: Mapping[str, Any], complete: bool) -> str:
    """The pooled primary of a study of several tasks: running, or its answer in plain words."""
    envs = _names([_short_env(e) for e in prof.envs if e in _primary_envs(prof)])
    head = f"- **Where the term acts** ({envs} pooled, the primary of `{name}`)"
    primary = (summary.get("primary") or [{}])[0]
    effect = primary.get("effect")
    if not complete or effect is None or not math.isfinite(float(effect)):
        done = _finished(summary)
        return f"{head}: no answer before every run is in ({done} of {study_runs(name)} runs)."
    return f"{head}: {comparison_in_words(primary)}"


def _primary_envs(prof: Any) -> tuple[str, ...]:
    """The tasks a profile's primary pools (all of them if its plan does not say)."""
    plan = prof.plan
    rows = [r for r in (plan.rows if plan else ()) if r.family == "primary"]
    return rows[0].envs if rows else tuple(prof.envs)


def _study_lines(figures: Path) -> list[str]:
    """The pre-registered study's answer for the README, in plain words: its primary verdict,
    how large the effect is and what that rules out (none without its figures)."""
    path = figures / STUDY_FIGURES / STUDY_SUMMARY
    if not path.is_file():
        return []
    summary = json.loads(path.read_text())
    done = _finished(summary)
    front = _FRONT_STUDY
    lines = [
        f"**{front.title}** ({study_design(front.profile)}, {done} of {study_runs()} runs, "
        f"pre-registered; [evidence]({front.evidence})). The question: {front.question}"
    ]
    primary = (summary.get("primary") or [{}])[0]
    effect = primary.get("effect")
    if primary and effect is not None and math.isfinite(effect):
        plan = _profile(front.profile).plan
        after = (
            " (The equivalence is exploratory: the margin was set after the study.)"
            if plan and plan.margin_set_after
            else ""
        )
        lines.append(f"- The answer: {comparison_in_words(primary)}{after}")
    else:
        lines.append(f"- {summary.get('primary_sentence', '')}")
    return lines + _study_reading(summary)


def _other_study_lines(figures: Path) -> list[str]:
    """One line for the other pre-registered studies (those of ``notebooks/studies.toml`` with
    a ``question``): the ones still running with their runs so far, each complete one with its
    primary in its notebook's words (``<own>_summary.json``'s ``primary_sentence``)."""
    running, done = [], []
    read = set(_lead_studies())
    for s in _STUDIES.studies.values():
        if not s.question or s.front_door or s.lead or s.profile in read:
            continue  # the lead's studies are in its lines
        path = figures / s.profile / s.summary
        summary = json.loads(path.read_text()) if path.is_file() else {}
        finished, total = _finished(summary), study_runs(s.profile)
        link = f"[`{s.profile}`](profiles/{s.profile}.toml)"
        if finished < total or not summary.get("primary_sentence"):
            running.append(f"{link}: {s.question} {finished} of {total} runs")
        else:
            # The answer in plain words where the study's notebook gives one, then its evidence.
            words = summary.get("answer") or summary["primary_sentence"]
            evidence = f" ([evidence]({s.evidence}))" if s.evidence else ""
            line = f"{s.question} {words.rstrip('.')}{evidence}."
            done.append(f"- {link} ({total} runs, pre-registered): {line}")
    if running:
        done.append(
            "- **Pre-registered and running** (no verdict before every run is in): "
            + "; ".join(running)
            + "."
        )
    return done


def _pct(x: float) -> str:
    """A relative effect in whole percent with its sign; 0 without a sign."""
    return "0%" if abs(x) < 0.005 else f"{x:+.0%}"


def _row(
    rows: list[dict], family: str, target: str, baseline: str, metric: str, dist: str = "none"
):
    for r in rows:
        if r["family"].startswith(family) and (
            r["target"],
            r["baseline"],
            r["metric"],
            r["disturbance"],
        ) == (target, baseline, metric, dist):
            return r
    return None


def _study_reading(summary: Mapping[str, Any]) -> list[str]:
    """The study's secondary results in plain words, from its summary's rows: robustness as the
    paper compares and at a matched discount, who matches the paper's number, and what the
    leads over PPO rest on. Empty for a summary without rows."""
    rows = summary.get("rows") or []
    if not rows:
        return []
    out = []
    s3 = [r for r in rows if r["family"].startswith("S3")]
    s2 = [r for r in rows if r["family"].startswith("S2") and r["metric"] == "drop"]
    if s3:
        held = [r for r in s3 if r["verdict_corrected"] in ("holds", "does not hold")]
        ret_rows = [r for r in held if r["metric"] == "ret_disturbed"]
        drop_rows = [r for r in held if r["metric"] == "drop"]
        und = summary.get("undisturbed", {})
        higher = (
            f" (undisturbed: {und['cppo-code']:.0f} against {und['ppo']:.0f})"
            if {"cppo-code", "ppo"} <= set(und)
            else ""
        )
        line = (
            f"- **Robustness**: as the paper compares (`cppo-code` at gamma 0.999, `ppo` at "
            f"0.99), a higher return under {len(ret_rows)} of 6 disturbances, which follows its "
            f"higher return without any{higher}, and a smaller drop under {len(drop_rows)} of 6: "
            "a higher return under disturbance, not a smaller loss to it."
        )
        if s2 and all(r.get("effect_lo90") is not None for r in s2):
            lo = min(r["effect_lo90"] for r in s2)
            hi = max(r["effect_hi90"] for r in s2)
            eq = [r["disturbance"] for r in s2 if r.get("equivalence_corrected") == "equivalent"]
            line += (
                " At a matched discount the CVaR term's effect on every drop lies within "
                f"{lo:+.0%} to {hi:+.0%} of the undisturbed return (90% intervals); "
                + (
                    f"equivalent within ±10% under {_names(eq)}."
                    if eq
                    else "none is shown within ±10%."
                )
            )
        out.append(line)
    matches = [
        r
        for r in rows
        if r["baseline"] == "paper:cppo" and r["p_value"] is not None and r["p_value"] >= 0.05
    ]
    bug_final = _row(rows, "E2", "cppo-code-bug", "ppo", "final_ret")
    low_final = _row(rows, "E2", "cppo-code-gamma0.99", "ppo", "final_ret")
    ppo_paper = _row(rows, "S6", "ppo", "paper:ppo", "best_ret_mean")
    parts = []
    if matches:
        names = [f"`{r['target']}` (p = {r['p_value']:.2f})" for r in matches]
        parts.append(f"its CPPO number (3145 ± 158) is matched by {_names(names)}")
    if bug_final and low_final:
        parts.append(
            "the lead over `ppo` of the authors' code as they ran it (`cppo-code-bug`: their "
            f"whole-buffer bug, one env copy; {_pct(bug_final['effect'])} on final return) is "
            f"the discount: the same code at PPO's discount gives {_pct(low_final['effect'])}"
        )
    if ppo_paper:
        parts.append(
            f"our PPO's best-policy return ({ppo_paper['iqm_target']:.0f}, the paper's "
            f"{ppo_paper['iqm_baseline']:.0f}) is descriptive only: the paper does not define "
            "the measure or its step count, and ran -v3 on one env copy"
        )
    if parts:
        out.append("- **The paper's numbers** (exploratory): " + "; ".join(parts) + ".")
    return out


def _exploratory_line(claims: pd.DataFrame) -> list[str]:
    """What the rows added after the grid ran say (exploratory): how many rows the
    equivalence verdict settles, and what the best 10-epoch mean return decides."""
    if "equivalence_corrected" not in claims:
        return []
    tested = int(pd.to_numeric(claims.get("p_equiv"), errors="coerce").notna().sum())
    eq = int((claims["equivalence_corrected"] == "equivalent").sum())
    smooth = claims[claims["claim"] == "return_smoothed"]
    decided = int(smooth["final"].isin([HOLDS, FAILS]).sum())
    pooled = smooth[(smooth["env"] == "all") & (smooth["target"] == "cppo-code")]
    names = [f"`{r['baseline']}` {r['poi']:.2f}" for r in pooled.to_dict("records")]
    return [
        f"- **Exploratory** (added after the grid ran): {eq} of {tested} rows are equivalent "
        "within ±10% (at 5 seeds the intervals are too wide); on the best 10-epoch mean "
        f"return, a stable best-policy measure, {decided} of {len(smooth)} rows are decided"
        + (f" (`cppo-code` over all tasks against {_names(names)})." if names else ".")
    ]


# -- the README's headline figures: the lead study's once it is complete, lite's until then ---------
HEADLINE_START = "<!-- headline:start -->"
HEADLINE_END = "<!-- headline:end -->"
LITE_HEADLINE = "docs/results.md#lites-headline-figures"  # where lite's go once they leave
# (file under figures/, its alt text, the sentence above it)
LITE_FIGURES = (
    ("claims_return.png", "The return claims: P(better) per task for cppo, cppo-tuned and "
     "cppo-code", "The paper's claims on the lite grid, task by task and pooled: P(target "
     "better than baseline) with its 95% interval and the verdict (robustness and low-VFR "
     "claims in [`claims_robustness.png`](figures/claims_robustness.png) and "
     "[`claims_low_vfr.png`](figures/claims_low_vfr.png)):"),
    ("fig1_training_curves.png", "Training curves of every algorithm on the five tasks",
     "Training return against steps, mean ± std over seeds (the paper's Fig. 1; lite, 1M steps "
     "x 5 seeds):"),
    ("ablation_discount.png", "The discount ablation on Hopper and Swimmer", "The discount "
     "ablation: `ppo` and `cppo-code`, each at gamma 0.99 and 0.999, on Hopper and Swimmer:"),
)  # fmt: skip
BUDGET_FIGURES = (
    ("paper_budget.png", "Table 1 at the paper's budget: every run beside the paper's number",
     "Table 1 at the paper's budget (3M steps x 10 seeds, five tasks): every run's best-policy "
     "and final return beside the paper's mean ± std and lite's runs (the table: "
     "[`table1_best_returns.md`](figures/{profile}/table1_best_returns.md)):"),
    ("fig1_training_curves.png", "Training curves of PPO and CPPO on the five tasks at 3M steps",
     "Training return against steps, mean ± std over the 10 seeds (the paper's Fig. 1):"),
    ("fig2_mass.png", "Return against the mass scale on the five tasks at 3M steps", "Return "
     "when the masses change (the paper's Fig. 2; noise and FGSM in "
     "[`fig3_observation_noise.png`](figures/{profile}/fig3_observation_noise.png) and "
     "[`fig4_fgsm.png`](figures/{profile}/fig4_fgsm.png)):"),
)  # fmt: skip


def lead_complete(figures: Path) -> bool:
    """Whether every study the lead study reads has all its runs in ``figures`` (False without
    a lead or without a read study's summary)."""
    names = _lead_studies()
    paths = {n: figures / n / _STUDIES.studies[n].summary for n in names}
    return bool(names) and all(
        p.is_file() and _finished(json.loads(p.read_text())) >= study_runs(n)
        for n, p in paths.items()
    )


def _figure_lines(figures: Path, prefix: str, items: tuple, **fmt: str) -> list[str]:
    """Each (file, alt text, sentence) of ``items`` under ``figures/<prefix>`` as the sentence
    (formatted with ``fmt``) and the image; FileNotFoundError names a missing figure."""
    lines = []
    for name, alt, text in items:
        _read(figures / prefix, name)  # FileNotFoundError names a missing figure
        lines += [text.format(**fmt), "", f"![{alt}](figures/{prefix}{name})", ""]
    return lines


def headline_block(figures_dir: str | os.PathLike) -> str:
    """The README's headline figures: the lead study's (the paper's budget on all five tasks)
    once every study it reads is complete, with a link to lite's in docs; lite's until then,
    saying when they give way. Raises FileNotFoundError for a missing figure."""
    figures = Path(figures_dir)
    lead = _STUDIES.lead
    if lead is not None and lead_complete(figures):
        lines = _figure_lines(figures, f"{lead.profile}/", BUDGET_FIGURES, profile=lead.profile)
        lines.append(
            "Lite's headline figures (1M steps x 5 seeds, all eight algorithms, the paper's "
            f"claims one by one) are in [docs/results.md]({LITE_HEADLINE})."
        )
        return "\n".join(lines)
    lines = _figure_lines(figures, "", LITE_FIGURES)
    if lead is not None:
        lines.append(
            f"Once the studies at the paper's budget are complete, its figures "
            f"(`figures/{lead.profile}/`) take this place and these move to "
            f"[docs/results.md]({LITE_HEADLINE})."
        )
    return "\n".join(lines).rstrip("\n")


def readme_findings(text: str) -> str | None:
    """The text between the README's markers (None if it has none)."""
    if START not in text or END not in text:
        return None
    return text.split(START, 1)[1].split(END, 1)[0].strip("\n")


def update_readme(readme: str | os.PathLike, figures_dir: str | os.PathLike) -> bool:
    """Rewrite the findings block of ``readme`` from ``figures_dir``, and its headline figures
    where it has their markers (:data:`HEADLINE_START`, :data:`HEADLINE_END`); True if it changed.

    A README whose block is already current is not touched (not even its modification time).
    Raises ValueError if the README lacks the markers, FileNotFoundError if an input is missing.
    """
    path = Path(readme)
    text = path.read_text()
    if readme_findings(text) is None:
        raise ValueError(
            f"{path} has no findings block: put the lines {START} and {END} where it goes"
        )
    before, rest = text.split(START, 1)
    after = rest.split(END, 1)[1]
    new = f"{before}{START}\n{findings_block(figures_dir)}\n{END}{after}"
    if HEADLINE_START in new and HEADLINE_END in new:  # the headline figures, where marked
        before, rest = new.split(HEADLINE_START, 1)
        after = rest.split(HEADLINE_END, 1)[1]
        new = f"{before}{HEADLINE_START}\n{headline_block(figures_dir)}\n{HEADLINE_END}{after}"
    if new == text:
        return False
    write_text_atomic(path, new)
    return True


# -- each pre-registered study's section of docs/results.md ----------------------------------------
def study_markers(profile: str) -> tuple[str, str]:
    """The lines between which docs/results.md holds ``profile``'s generated section."""
    return f"<!-- {profile}:start -->", f"<!-- {profile}:end -->"


STUDY_START, STUDY_END = study_markers(STUDY_FIGURES)  # the front-door study's section


def _seed_range(seeds: list[int]) -> str:
    """'seeds 0-2' for consecutive seeds, else the list."""
    if not seeds:
        return "none yet"
    if seeds == list(range(seeds[0], seeds[-1] + 1)) and len(seeds) > 1:
        return f"seeds {seeds[0]}-{seeds[-1]}"
    return ("seed " if len(seeds) == 1 else "seeds ") + ", ".join(map(str, seeds))


def study_block(figures_dir: str | os.PathLike, profile: str = STUDY_FIGURES) -> str:
    """A pre-registered study's findings for its section of docs/results.md, from
    ``figures/<profile>/`` (default: the front-door study): how much of the grid is done, its
    Table 1 rows where it has them, the primary verdict in one sentence (and in plain words once
    every run is in), each secondary family's decided rows, and what the study does to lite's
    verdicts of the same comparisons."""
    study = _STUDIES.studies[profile]
    summary = json.loads(_read(Path(figures_dir) / profile, study.summary).read_text())
    lines = [_study_status(summary, profile), ""]
    table = summary.get("table1_hopper", [])
    if table:
        lines += [
            "| cell | what it is | paper | lite (1M x 5) | best-policy, 3M | final, 3M |",
            "|---|---|---|---|---|---|",
            *[
                f"| `{r['algo']}` | {r['what']} | {r['paper']} | {r['lite_best']} | "
                f"{r['best']} | {r['final']} |"
                for r in table
            ],
            "",
        ]
    lines.append(f"- {summary.get('primary_sentence', '')}")
    if summary.get("answer"):
        lines.append(f"- In words: {summary['answer']}")
    activity = summary.get("activity") or []
    if activity:
        cols = list(activity[0])
        lines += [
            "",
            f"How much the CVaR term acts on the final policies (`results/{profile}/dose.csv`:"
            " 5 fresh epochs of each final actor and critic with the run's last nu and lambda;"
            " `paper-repro dose`):",
            "",
            "| " + " | ".join(cols) + " |",
            "|" + "---|" * len(cols),
            *["| " + " | ".join(str(r[c]) for c in cols) + " |" for r in activity],
            "",
        ]
    plan = _profile(profile).plan
    margin_after = bool(plan is None or plan.margin_set_after)
    return "\n".join(
        lines + _study_families(summary, margin_after) + _study_vs_lite(summary, profile)
    )


def _study_status(summary: dict[str, Any], profile: str = STUDY_FIGURES) -> str:
    """How much of the study's grid is done, and how to read its verdicts so far."""
    done, total = _finished(summary), study_runs(profile)
    status = (
        f"**Status: {done} of {total} runs trained and evaluated** ({summary.get('caption', '')})."
    )
    seeds, waiting = summary.get("analysed_seeds"), summary.get("waiting_runs", 0)
    by_task = summary.get("complete_seeds")  # a study of several tasks: per task
    if seeds is not None and done < total:
        cells = len(_cells_of(profile))
        status += (
            f" The analysis uses the {len(seeds)} seed{'s' if len(seeds) != 1 else ''} finished"
            f" in all {cells} cells ({_seed_range(seeds)})"
        )
        runs_wait = "run of the next seed waits" if waiting == 1 else "runs of the next seed wait"
        status += f"; {waiting} finished {runs_wait} for its other cells." if waiting else "."
    elif by_task is not None and done < total:
        status += (
            " The analysis uses, on each task, the seeds finished in every cell of that task ("
            + "; ".join(f"{_short_env(e)} {_seed_range(s)}" for e, s in by_task.items())
            + ")."
        )
    if done < total:
        return status + (
            " The study runs seed by seed, so a partial grid compares like with like; every"
            " verdict below is the pre-registered analysis of those runs, and with fewer than 3"
            " seeds per cell it is undecided by construction."
            " **These are interim looks, not the study's result**: the pre-registered analysis"
            " is the one of all 10 seeds, a test repeated as seeds arrive is not corrected for"
            " the repetition, and a verdict now may not survive to the end."
        )
    return status + (
        " Every verdict below is the pre-registered analysis of all of them; the looks"
        " published while the grid filled changed neither the plan nor when it stopped."
    )


def _cells_of(profile: str) -> list[str]:
    """The cells (algorithms and variants) of ``profile``."""
    return list(_profile(profile).algos)


def _study_families(summary: dict[str, Any], margin_after: bool = True) -> list[str]:
    """One line per secondary family: its decided rows, its equivalent ones (exploratory when
    ``margin_after``: the margin came after the runs), its numbers."""
    lines = []
    named = summary.get("decided_rows", {})
    for f in summary.get("families", []):
        if f["family"] == "primary":
            continue
        line = (
            f"- {f['family']}: {f['decided']} of {f['rows']} rows decided after the correction "
            f"({f['decided_raw']} on their own p)"
        )
        rows = named.get(f["family"], [])
        lines.append(line + (": " + "; ".join(rows) + "." if rows else "."))
        equivalent = summary.get("equivalent_rows", {}).get(f["family"], [])
        margin = "margin (exploratory)" if margin_after else "pre-registered margin"
        if equivalent:
            lines.append(
                f"  - equivalent within the {margin}, {len(equivalent)} of "
                f"{f['rows']}: " + "; ".join(equivalent) + "."
            )
        lines += [f"  - {r}." for r in summary.get("family_numbers", {}).get(f["family"], [])]
        lines += [_within_tasks(w) for w in summary.get("within_tasks", [])
                  if w["family"] == f["family"]]  # fmt: skip
    return lines


def _within_tasks(w: dict[str, Any]) -> str:
    """A pooled Spearman row read again within tasks, in words (exploratory)."""
    label = correlation_label(w["cells"], w["x"], w["metric"])
    if w["rho"] is None or not math.isfinite(w["rho"]):
        numbers = f"too few runs ({w['n']})"
    else:
        numbers = (
            f"rho = {w['rho']:+.2f} across {w['n']} runs of {w['tasks']} tasks, p = {w['p']:.2g}"
        )
    return (
        f"  - *Exploratory, not in the plan:* {label} within tasks (each task's runs ranked on"
        f" their own, so what a task sets in both measures counts for nothing): {numbers}."
    )


def _study_vs_lite(summary: dict[str, Any], profile: str = STUDY_FIGURES) -> list[str]:
    """What the study does to lite's verdicts on its tasks, every outcome named (none: an
    answer)."""
    vs, vs_rows = summary.get("vs_lite", {}), summary.get("vs_lite_rows", {})
    if not vs:
        return []
    envs = _profile(profile).envs
    whose = f"Lite's {_short_env(envs[0])} verdicts" if len(envs) == 1 else "Lite's verdicts"
    lines = [
        f"- {whose} at this budget (the rows of the study that lite also asked"
        + ("" if len(envs) == 1 else ", each on its own task")
        + f"; the table: `figures/{profile}/{_STUDIES.studies[profile].own[0]}_vs_lite.md`):"
    ]
    for outcome in LITE_OUTCOMES:
        if outcome in vs:
            rows = vs_rows.get(outcome, [])  # one per comparison
            lines.append(f"  - {outcome} ({vs[outcome]})" + (":" if rows else "."))
            lines += [f"    - {r}." for r in rows]
    missing = [o for o in LITE_OUTCOMES if o not in vs]
    of_decided = [o for o in LITE_OUTCOMES if o not in ("decides", "leaves undecided")]
    if set(of_decided) <= set(missing):  # one reason covers all three
        lines.append(
            f"  - {', '.join(of_decided)}: none; lite decided none of these rows after its"
            " correction."
        )
        missing = [o for o in missing if o not in of_decided]
    return lines + [f"  - {o}: none." for o in missing]


def update_block(path: str | os.PathLike, start: str, end: str, text: str) -> bool:
    """Write ``text`` between the markers ``start`` and ``end`` of the file ``path``; True if it
    changed (an unchanged file is not touched). ValueError if the file lacks the markers."""
    path = Path(path)
    old = path.read_text()
    if start not in old or end not in old:
        raise ValueError(f"{path} has no block: put the lines {start} and {end} where it goes")
    before, rest = old.split(start, 1)
    new = f"{before}{start}\n{text}\n{end}{rest.split(end, 1)[1]}"
    if new == old:
        return False
    write_text_atomic(path, new)
    return True
