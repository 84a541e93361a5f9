"""How the studies are drawn: ``notebooks/studies.toml`` read and checked.

A study's profile says what runs (and, pre-registered, how it is analysed); this file says which
notebooks draw its figures into ``figures/<profile>/``, which of them belong to it alone, which
study the README's findings lead with, which notebooks of the main run read another profile's
results, and how the named variants are labelled, coloured and ordered. The library names no
profile: :mod:`paper_repro.notebooks`, :mod:`paper_repro.frontdoor`, :mod:`paper_repro.plotting`
and :mod:`paper_repro.analysis.results` ask this module.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from paper_repro.algos import REGISTRY

STUDIES_FILE = Path(__file__).resolve().parent.parent / "notebooks" / "studies.toml"
_STUDY_KEYS = {
    "notebooks", "own", "front_door", "lead", "table1", "question", "title", "evidence",
}  # fmt: skip
_VARIANT_KEYS = {"algo", "label", "color"}
_HEX = set("0123456789abcdefABCDEF")


@dataclass(frozen=True)
class Table1Cell:
    """A row of a study's Table 1 at the paper's budget: the ``cell`` (an algorithm or a
    variant of the profile), ``what`` it is in words, and the row of the paper's Table 1 it
    stands beside (``paper``: one of :data:`paper_repro.plan.PAPER_ALGOS`, or "" for none)."""

    cell: str
    what: str
    paper: str = ""


@dataclass(frozen=True)
class StudyFigures:
    """One study's figures: ``notebooks`` draw ``figures/<profile>/`` in order; ``own`` are
    those run for this profile only; ``front_door``: the README's findings lead with it;
    ``table1``: the rows of its Table 1 beside the paper's, in order; ``question``: what a
    pre-registered study asks, in plain words (the README's findings name it with its state);
    ``title`` and ``evidence`` (a link into docs/): how the front-door study's answer is
    headed in the README; ``lead``: the README's findings open with this study's per-task table
    of what the CVaR term does (a profile that reads the runs of other studies: each task from
    the study that ran it), above the front-door study."""

    profile: str
    notebooks: tuple[str, ...]
    own: tuple[str, ...] = ()
    front_door: bool = False
    table1: tuple[Table1Cell, ...] = ()
    question: str = ""
    title: str = ""
    evidence: str = ""
    lead: bool = False

    @property
    def summary(self) -> str:
        """The file of ``figures/<profile>/`` that the front door reads: its own notebook's
        summary."""
        return f"{self.own[0]}_summary.json"


@dataclass(frozen=True)
class Variant:
    """How a named variant of ``algo`` is drawn: its ``label`` and ``color`` (``#rrggbb``)."""

    name: str
    algo: str
    label: str
    color: str


@dataclass(frozen=True)
class ClaimTarget:
    """A CPPO whose paper claims are tested against every baseline (``cell``: an algorithm or
    variant), with its column ``label`` in the README's table."""

    cell: str
    label: str


@dataclass(frozen=True)
class AblationComparison:
    """One comparison of the discount ablation's 2 x 2: ``claim`` (cvar_term or discount),
    ``target`` against ``baseline``, and the discounts it compares, in words."""

    claim: str
    target: str
    baseline: str
    compared: str


@dataclass(frozen=True)
class Studies:
    """All of ``studies.toml``: the studies in file order, ``readers`` (notebook -> the
    profile whose results it reads), the named variants' labels and colours, and the paper's
    claims as tested: their CPPO ``targets`` and the ``discount_ablation``'s comparisons."""

    studies: dict[str, StudyFigures]
    readers: dict[str, str]
    variants: dict[str, Variant] = field(default_factory=dict)
    targets: tuple[ClaimTarget, ...] = ()
    discount_ablation: tuple[AblationComparison, ...] = ()

    def display_order(self) -> tuple[str, ...]:
        """Every algorithm in the registry's order (the paper's), each followed by its listed
        variants in file order: the order of tables and legends."""
        return tuple(
            n
            for a in REGISTRY
            for n in (a, *(v.name for v in self.variants.values() if v.algo == a))
        )

    @property
    def own_notebooks(self) -> dict[str, str]:
        """Notebook -> the study it belongs to alone (not run for the main profile)."""
        return {nb: s.profile for s in self.studies.values() for nb in s.own}

    @property
    def front_door(self) -> StudyFigures | None:
        """The study the README's findings lead with (None: no study has front_door = true)."""
        return next((s for s in self.studies.values() if s.front_door), None)

    @property
    def lead(self) -> StudyFigures | None:
        """The study whose per-task table opens the README's findings (None: no study has
        lead = true)."""
        return next((s for s in self.studies.values() if s.lead), None)


def parse_studies(data: dict[str, Any], where: str = "studies.toml") -> Studies:
    """Check and build :class:`Studies` from the parsed TOML ``data``; a ValueError says what is
    wrong and where."""
    unknown = sorted(set(data) - {"studies", "readers", "variants", "claims"})
    if unknown:
        raise ValueError(
            f"{where}: unknown table(s) {unknown}; allowed: studies, readers, variants, claims"
        )
    studies = {}
    for profile, spec in data.get("studies", {}).items():
        at = f"{where} [studies.{profile}]"
        if not isinstance(spec, dict):
            raise ValueError(f"{at}: must be a table")
        if bad := sorted(set(spec) - _STUDY_KEYS):
            raise ValueError(
                f"{at}: unknown key(s) {bad}; allowed: {', '.join(sorted(_STUDY_KEYS))}"
            )
        notebooks = spec.get("notebooks")
        if not notebooks or not all(isinstance(n, str) for n in notebooks):
            raise ValueError(f"{at}: notebooks must be a non-empty list of notebook names")
        own = spec.get("own", [])
        if not isinstance(own, list) or not set(own) <= set(notebooks):
            raise ValueError(f"{at}: own must list notebooks of its notebooks; got {own!r}")
        front = spec.get("front_door", False)
        if not isinstance(front, bool) or (front and not own):
            raise ValueError(f"{at}: front_door must be true or false, and needs an own notebook")
        table1 = _parse_table1(spec.get("table1", []), f"{at} table1")
        question = spec.get("question", "")
        if not isinstance(question, str) or (question and not own):
            raise ValueError(f"{at}: question must be a string, and needs an own notebook")
        title, evidence = spec.get("title", ""), spec.get("evidence", "")
        if not isinstance(title, str) or not isinstance(evidence, str) or evidence[:1] == "/":
            raise ValueError(f"{at}: title and evidence must be strings, evidence a relative link")
        lead = spec.get("lead", False)
        if not isinstance(lead, bool):
            raise ValueError(f"{at}: lead must be true or false")
        if (front or lead) and not (title and question and evidence):
            which = "front-door" if front else "lead"
            raise ValueError(f"{at}: the {which} study needs a title, a question and evidence")
        studies[profile] = StudyFigures(
            profile, tuple(notebooks), tuple(own), front, table1, question, title, evidence, lead
        )
    for key in ("front_door", "lead"):
        if sum(getattr(s, key) for s in studies.values()) > 1:
            raise ValueError(f"{where}: {key} is true for more than one study")
    claimed = [nb for s in studies.values() for nb in s.own]
    if len(claimed) != len(set(claimed)):
        raise ValueError(f"{where}: a notebook is the own notebook of two studies: {claimed}")
    readers = data.get("readers", {})
    if not all(isinstance(v, str) for v in readers.values()):
        raise ValueError(f"{where} [readers]: each value must be a profile name")
    targets, ablation = _parse_claims(data.get("claims", {}), f"{where} [claims]")
    return Studies(
        studies, dict(readers), _parse_variants(data.get("variants", {}), where), targets, ablation
    )


def _rows(
    rows: Any, keys: tuple[str, ...], at: str, optional: tuple[str, ...] = ()
) -> list[dict[str, str]]:
    """An array of tables, each with every one of ``keys`` and maybe some of ``optional``,
    every value a non-empty string."""
    if not isinstance(rows, list) or not all(
        isinstance(r, dict)
        and set(keys) <= set(r) <= {*keys, *optional}
        and all(isinstance(v, str) and v for v in r.values())
        for r in rows
    ):
        extra = f"; {', '.join(optional)} optional" if optional else ""
        raise ValueError(
            f"{at}: must be an array of {{ {', '.join(keys)} }} tables of strings (each needs "
            f"{' and '.join(keys)}{extra})"
        )
    return rows


def _parse_claims(
    data: Any, at: str
) -> tuple[tuple[ClaimTarget, ...], tuple[AblationComparison, ...]]:
    if not isinstance(data, dict) or (bad := sorted(set(data) - {"targets", "discount_ablation"})):
        raise ValueError(f"{at}: a table of targets and discount_ablation; unknown: {bad}")
    targets = _rows(data.get("targets", []), ("cell", "label"), f"{at} targets")
    ablation = _rows(
        data.get("discount_ablation", []),
        ("claim", "target", "baseline", "compared"),
        f"{at} discount_ablation",
    )
    for r in ablation:
        if r["claim"] not in ("cvar_term", "discount"):
            raise ValueError(f"{at} discount_ablation: claim must be cvar_term or discount")
    return (
        tuple(ClaimTarget(**r) for r in targets),
        tuple(AblationComparison(**r) for r in ablation),
    )


def _parse_table1(rows: Any, at: str) -> tuple[Table1Cell, ...]:
    from paper_repro.plan import PAPER_ALGOS

    for row in _rows(rows, ("cell", "what"), at, optional=("paper",)):
        if row.get("paper", PAPER_ALGOS[0]) not in PAPER_ALGOS:
            raise ValueError(
                f"{at}: paper must be a row of the paper's Table 1 ({', '.join(PAPER_ALGOS)});"
                f" got {row['paper']!r}"
            )
    return tuple(Table1Cell(**row) for row in rows)


def table1_cells(profile: str, studies: Studies | None = None) -> tuple[Table1Cell, ...]:
    """The Table 1 rows of ``profile``'s study; ValueError naming the file when it has none."""
    study = (studies or load_studies()).studies.get(profile)
    if study is None or not study.table1:
        raise ValueError(
            f"{STUDIES_FILE.name} gives no table1 for the profile {profile!r}: add "
            f"[[studies.{profile}.table1]] rows (cell, what, paper)"
        )
    return study.table1


def _parse_variants(data: dict[str, Any], where: str) -> dict[str, Variant]:
    variants = {}
    for name, spec in data.items():
        at = f"{where} [variants.{name}]"
        if not isinstance(spec, dict) or set(spec) != _VARIANT_KEYS:
            got = sorted(spec) if isinstance(spec, dict) else spec
            raise ValueError(f"{at}: needs exactly {', '.join(sorted(_VARIANT_KEYS))}; got {got}")
        if spec["algo"] not in REGISTRY:
            raise ValueError(
                f"{at}: algo {spec['algo']!r} is not a registered algorithm; "
                f"allowed: {', '.join(REGISTRY)}"
            )
        color = str(spec["color"])
        if not (len(color) == 7 and color[0] == "#" and all(c in _HEX for c in color[1:])):
            raise ValueError(f"{at}: color must be '#rrggbb'; got {color!r}")
        if name in REGISTRY:
            raise ValueError(f"{at}: {name} is an algorithm; its label is the registry's")
        variants[name] = Variant(name, spec["algo"], str(spec["label"]), color)
    return variants


def load_studies(path: str | Path = STUDIES_FILE) -> Studies:
    """The studies of ``path``; none where there is no such file (a wheel installed outside the
    repository has no notebooks either; variants are then drawn under their names)."""
    path = Path(path)
    if not path.is_file():
        return Studies({}, {})
    with path.open("rb") as fh:
        try:
            data = tomllib.load(fh)
        except tomllib.TOMLDecodeError as err:
            raise ValueError(f"{path.name}: not valid TOML ({err})") from None
    return parse_studies(data, path.name)
