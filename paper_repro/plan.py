"""A study's analysis plan, declared in its profile (``[analysis]``) before its first run.

A plan is a list of rows, each one question with its family; the families are corrected by Holm
within themselves (the family named ``primary`` is one test and is not corrected). A row spec
in the profile expands to one planned row per (env, measure, disturbance), or one pooled row
over its envs::

    [analysis]
    margin = 0.10                       # the equivalence margin of every measure (relative)
    margin_set_after = false            # true: the margin came after the runs (exploratory)

    [[analysis.rows]]
    family = "primary"
    kind = "compare"                    # the default: target against baseline (P(better),
    target = "cppo-code"                #   the rank test, the effect and its equivalence)
    baseline = "ppo"
    envs = ["Ant-v5", "Walker2d-v5"]
    pooled = true                       # one row over the envs (default: one row per env)
    measures = ["final_ret"]
    disturbances = ["none"]             # the default; ret_disturbed and drop need a disturbance

    [[analysis.rows]]
    family = "S1 trend"
    kind = "trend"                      # Jonckheere-Terpstra over ordered cells (one env)
    cells = ["ppo-gamma0.999", "cppo-code", "dose-low"]
    envs = ["Hopper-v5"]
    measures = ["norm_drop"]

    [[analysis.rows]]
    family = "S2 mediation"
    kind = "spearman"                   # Spearman's rho across the runs of the cells, x
    cells = ["dose-low", "dose-high"]   #   against each measure, permutation p (pooled =
                                        #   true: across the runs of every env listed)
    x = "vfr_mc_099"
    envs = ["Hopper-v5"]
    measures = ["norm_drop"]

    [[analysis.rows]]
    family = "S3 the paper's numbers"
    kind = "paper"                      # our runs' mean against the paper's Table 1 (Welch)
    target = "cppo-code"
    baseline = "paper:cppo"
    envs = ["Ant-v5"]
    measures = ["best_ret_mean"]

Beside the rows, ``[analysis]`` may name the families added after the study
(``exploratory = [...]``: their names should say so; they never change a registered family's
rows), the families whose every row the results spell out in numbers (``spelled_out = [...]``),
and one sentence per family saying what its rows claim (``[analysis.statements]``, family =
"sentence"). A pre-registered profile without ``[analysis]`` may keep its plan beside it, in
``plans/<profile>.toml`` (:func:`paper_repro.profiles.load_profile`), so that its registered
file stays as it was committed.

This module only reads and checks plans (no torch, no pandas): :mod:`paper_repro.analysis.planned`
computes their rows.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from paper_repro.disturbances import UNDISTURBED

PRIMARY = "primary"  # the family of one test, never corrected
KINDS = ("compare", "paper", "trend", "spearman")
# Measures a plan may name, with the side that is better (a trend or rho row claims this side).
TRAINING_MEASURES = ("final_ret", "best_ret_mean", "best_ret_smooth")
ROBUSTNESS_MEASURES = ("ret_disturbed", "drop")  # per disturbance
RUN_MEASURES = ("norm_drop", "vfr_mc_099", "vfr_mc", "vfr_critic", "ret_cvar", "dose")
LOWER_IS_BETTER = frozenset({"drop", "norm_drop", "vfr_mc_099", "vfr_mc", "vfr_critic", "dose"})
MEASURES = (*TRAINING_MEASURES, *ROBUSTNESS_MEASURES, *RUN_MEASURES)
PAPER_ALGOS = ("vpg", "trpo", "ppo", "pg-cmdp", "cppo")  # the rows of the paper's Table 1
SIGNS = ("negative", "positive")
_PLAN_KEYS = ("margin", "margin_set_after", "rows", "exploratory", "spelled_out", "statements")
_ROW_KEYS = {
    "family", "kind", "target", "baseline", "envs", "pooled", "measures", "disturbances",
    "cells", "x", "sign",
}  # fmt: skip


@dataclass(frozen=True)
class PlannedRow:
    """One planned question. ``envs`` holds one env, or several for a pooled row; ``cells``
    are the ordered cells of a trend row or the pooled cells of a Spearman row; ``x`` the
    Spearman row's other measure; ``higher_is_better`` the claimed side (for a Spearman row:
    the claimed sign of rho is positive)."""

    family: str
    kind: str
    target: str
    baseline: str
    envs: tuple[str, ...]
    disturbance: str
    metric: str
    higher_is_better: bool
    cells: tuple[str, ...] = ()
    x: str = ""

    @property
    def env(self) -> str:
        """The row's env, or "all" for a pooled row."""
        return self.envs[0] if len(self.envs) == 1 else "all"


@dataclass(frozen=True)
class Plan:
    """A study's plan: its rows; the families added after the study (``exploratory``, never
    changing a registered family's rows); the families whose every row its results spell out
    in numbers, decided or not (``spelled_out``); one sentence per family saying what its
    rows claim (``statements``); and whether the equivalence margin was set after the study ran
    (``margin_set_after``: its equivalence verdicts are then exploratory)."""

    margin: float
    rows: tuple[PlannedRow, ...]
    exploratory: tuple[str, ...] = ()
    spelled_out: tuple[str, ...] = ()
    statements: Mapping[str, str] = field(default_factory=dict)
    margin_set_after: bool = False

    @property
    def families(self) -> list[str]:
        return list(dict.fromkeys(r.family for r in self.rows))

    @property
    def cells(self) -> tuple[str, ...]:
        """Every cell the rows compare, in the plan's order (the paper's published numbers
        aside): the cells whose runs a seed needs before it enters the analysis."""
        named = (n for r in self.rows for n in (r.target, r.baseline, *r.cells))
        return tuple(dict.fromkeys(n for n in named if n and not n.startswith("paper:")))

    @property
    def disturbances(self) -> tuple[str, ...]:
        """The disturbances the rows read, in the plan's order (the undisturbed one aside)."""
        return tuple(
            dict.fromkeys(r.disturbance for r in self.rows if r.disturbance != UNDISTURBED)
        )


def parse_plan(
    data: Any,
    algos: Sequence[str],
    envs: Sequence[str],
    disturbances: Sequence[str],
    algos_for: Mapping[str, Sequence[str]] | None = None,
) -> Plan:
    """Check a profile's ``[analysis]`` table against the profile (its ``algos``, ``envs``, the
    ``disturbances`` it evaluates, and the entries trained on each env) and expand it.
    ValueError names the row spec and the key that is wrong."""
    if not isinstance(data, Mapping):
        raise ValueError(f"analysis must be a table; got {data!r}")
    unknown = sorted(set(data) - set(_PLAN_KEYS))
    if unknown:
        raise ValueError(
            f"unknown key(s) {unknown} in [analysis]; allowed: {', '.join(_PLAN_KEYS)}"
        )
    margin = data.get("margin", 0.10)
    if isinstance(margin, bool) or not isinstance(margin, int | float) or not 0 < margin < 1:
        raise ValueError(f"analysis.margin must be a number in (0, 1); got {margin!r}")
    specs = data.get("rows", [])
    if not isinstance(specs, list) or not specs:
        raise ValueError("analysis.rows must be a non-empty array of tables ([[analysis.rows]])")
    trained = {e: tuple((algos_for or {}).get(e, algos)) for e in envs}
    rows: list[PlannedRow] = []
    for i, spec in enumerate(specs):
        rows += _expand(spec, f"analysis.rows #{i + 1}", trained, set(disturbances))
    primary = [r for r in rows if r.family == PRIMARY]
    if len(primary) > 1:
        raise ValueError(
            f"the family {PRIMARY!r} must be one test; the plan gives it {len(primary)}"
        )
    families = Plan(float(margin), tuple(rows)).families
    named = {k: _family_list(data, k, families) for k in ("exploratory", "spelled_out")}
    if PRIMARY in named["exploratory"]:
        raise ValueError(
            f"analysis.exploratory: the family {PRIMARY!r} is registered, by definition"
        )
    statements = data.get("statements", {})
    if not isinstance(statements, Mapping) or not all(
        isinstance(v, str) and v for v in statements.values()
    ):
        raise ValueError(
            f'analysis.statements must be a table of family = "sentence"; got {statements!r}'
        )
    _check_families(sorted(statements), families, "analysis.statements")
    after = data.get("margin_set_after", False)
    if not isinstance(after, bool):
        raise ValueError(f"analysis.margin_set_after must be true or false; got {after!r}")
    return Plan(
        float(margin),
        tuple(rows),
        named["exploratory"],
        named["spelled_out"],
        dict(statements),
        after,
    )


def _check_families(names: Sequence[str], families: Sequence[str], where: str) -> None:
    for f in names:
        if f not in families:
            raise ValueError(f"{where}: {f!r} is not a family of the plan's rows {families}")


def _family_list(data: Mapping[str, Any], key: str, families: Sequence[str]) -> tuple[str, ...]:
    """``exploratory`` or ``spelled_out``: families of the plan's rows (default: none)."""
    if key not in data:
        return ()
    names = _strings(data, key, f"analysis.{key}")
    _check_families(names, families, f"analysis.{key}")
    return tuple(names)


def _strings(spec: Mapping[str, Any], key: str, where: str, default: Any = None) -> list[str]:
    v = spec.get(key, default)
    if not isinstance(v, list) or not v or not all(isinstance(x, str) and x for x in v):
        raise ValueError(f"{where}: {key} must be a non-empty list of strings; got {v!r}")
    return list(v)


def _expand(
    spec: Any, where: str, trained: Mapping[str, tuple[str, ...]], evaluated: set[str]
) -> list[PlannedRow]:
    if not isinstance(spec, Mapping):
        raise ValueError(f"{where} must be a table; got {spec!r}")
    unknown = sorted(set(spec) - _ROW_KEYS)
    if unknown:
        raise ValueError(f"unknown key(s) {unknown} in {where}; allowed: {sorted(_ROW_KEYS)}")
    family, kind = spec.get("family"), spec.get("kind", "compare")
    if not isinstance(family, str) or not family:
        raise ValueError(f"{where}: family must be a non-empty string")
    if kind not in KINDS:
        raise ValueError(f"{where}: kind must be one of {list(KINDS)}; got {kind!r}")
    envs = _strings(spec, "envs", where)
    for e in envs:
        if e not in trained:
            raise ValueError(f"{where}: env {e!r} is not in the profile's envs {list(trained)}")
    measures = _strings(spec, "measures", where)
    for m in measures:
        if m not in MEASURES:
            raise ValueError(f"{where}: unknown measure {m!r}; known: {list(MEASURES)}")
    dists = _strings(spec, "disturbances", where, ["none"])
    for d in dists:
        if d != UNDISTURBED and d not in evaluated:
            raise ValueError(f"{where}: disturbance {d!r} is not evaluated by the profile")
    pooled = spec.get("pooled", False)
    if not isinstance(pooled, bool) or (pooled and kind not in ("compare", "spearman")):
        raise ValueError(
            f"{where}: pooled must be true or false, and only for kinds compare and spearman"
        )
    cells = tuple(_strings(spec, "cells", where) if kind in ("trend", "spearman") else ())
    target = spec.get("target", "") if kind in ("compare", "paper") else ""
    baseline = spec.get("baseline", "") if kind in ("compare", "paper") else ""
    names = cells or (target,) + (() if kind == "paper" else (baseline,))
    for e in envs:
        for name in names:
            if name not in trained[e]:
                raise ValueError(f"{where}: {name!r} is not trained on {e} by the profile")
    if kind == "paper":
        algo = baseline.split(":", 1)[1] if baseline.startswith("paper:") else ""
        if algo not in PAPER_ALGOS:
            raise ValueError(f"{where}: baseline must be paper:<{'|'.join(PAPER_ALGOS)}>")
    if kind == "trend" and (len(cells) < 2 or len(envs) != 1):
        raise ValueError(f"{where}: a trend needs at least two ordered cells and one env")
    x = spec.get("x", "") if kind == "spearman" else ""
    if kind == "spearman" and x not in MEASURES:
        raise ValueError(f"{where}: x must be a measure of {list(MEASURES)}; got {x!r}")
    sign = spec.get("sign", "negative" if kind == "spearman" else "")
    if kind == "spearman" and sign not in SIGNS:
        raise ValueError(f"{where}: sign must be one of {list(SIGNS)}; got {sign!r}")
    rows = []
    for m in measures:
        for d in dists:
            if (m in ROBUSTNESS_MEASURES) != (d != UNDISTURBED):
                raise ValueError(
                    f"{where}: {m} needs {'a disturbance' if d == UNDISTURBED else 'no disturbance'}"
                    f" (got {d!r})"
                )
            higher = sign == "positive" if kind == "spearman" else m not in LOWER_IS_BETTER
            groups = [tuple(envs)] if pooled else [(e,) for e in envs]
            rows += [
                PlannedRow(family, kind, target, baseline, g, d, m, higher, cells, x)
                for g in groups
            ]
    return rows
