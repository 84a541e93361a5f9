"""notebooks/studies.toml: which notebooks draw which study's figures, read and checked; every
name in it is a real notebook run and a real profile, and a new study there is picked up."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from paper_repro.notebooks import notebook_runs
from paper_repro.profiles import available_profiles
from paper_repro.studies import STUDIES_FILE, load_studies, parse_studies

PACKAGE = Path(__file__).resolve().parent.parent / "paper_repro"


def test_the_shipped_file_names_real_notebooks_and_real_profiles():
    studies = load_studies()
    runs = {r.name for r in notebook_runs()}
    profiles = set(available_profiles())
    assert studies.studies and studies.readers
    for name, s in studies.studies.items():
        assert name in profiles, name
        assert set(s.notebooks) <= runs, (name, set(s.notebooks) - runs)
        assert set(s.own) <= set(s.notebooks)
    for notebook, profile in studies.readers.items():
        assert notebook in runs and profile in profiles, (notebook, profile)
    front = studies.front_door
    assert front is not None and front.summary == f"{front.own[0]}_summary.json"
    lead = studies.lead  # a read-only profile: its tasks come from the studies it reads
    assert lead is not None and lead.profile == "paper-budget" and lead is not front


def test_a_new_study_in_the_file_reaches_the_figures_run_and_the_front_door(tmp_path):
    text = STUDIES_FILE.read_text().replace("front_door = true\n", "")
    text += '\n[studies.my-study]\nnotebooks = ["compute", "my_study"]\nown = ["my_study"]\n'
    text += 'front_door = true\ntitle = "Mine"\nquestion = "does it?"\nevidence = "docs/x.md"\n'
    path = tmp_path / "studies.toml"
    path.write_text(text)
    studies = load_studies(path)
    assert studies.studies["my-study"].notebooks == ("compute", "my_study")
    assert studies.own_notebooks["my_study"] == "my-study"
    assert studies.front_door.profile == "my-study"
    assert studies.front_door.summary == "my_study_summary.json"
    assert list(studies.studies)[-1] == "my-study"  # file order is the figures run's order


@pytest.mark.parametrize(
    "data, message",
    [
        ({"study": {}}, r"unknown table\(s\) \['study'\]"),
        ({"studies": {"a": {"notebooks": []}}}, "notebooks must be a non-empty list"),
        ({"studies": {"a": {"notebooks": ["x"], "own": ["y"]}}}, "own must list notebooks of"),
        (
            {"studies": {"a": {"notebooks": ["x"], "colour": "red"}}},
            r"unknown key\(s\) \['colour'\]",
        ),
        ({"studies": {"a": {"notebooks": ["x"], "front_door": True}}}, "needs an own notebook"),
        (
            {"studies": {"a": {"notebooks": ["x"], "own": ["x"], "front_door": True}}},
            "needs a title, a question and evidence",
        ),
        ({"studies": {"a": {"notebooks": ["x"], "evidence": "/abs"}}}, "a relative link"),
        ({"studies": {"a": {"notebooks": ["x"], "lead": "yes"}}}, "lead must be true or false"),
        ({"studies": {"a": {"notebooks": ["x"], "lead": True}}}, "the lead study needs a title"),
        (
            {
                "studies": {
                    k: {
                        "notebooks": [k],
                        "own": [k],
                        "lead": True,
                        "title": "t",
                        "question": "q",
                        "evidence": "e",
                    }
                    for k in "ab"
                }
            },
            "lead is true for more than one study",
        ),  # fmt: skip
        (
            {
                "studies": {
                    k: {
                        "notebooks": [k],
                        "own": [k],
                        "front_door": True,
                        "title": "t",
                        "question": "q",
                        "evidence": "e",
                    }
                    for k in "ab"
                }
            },
            "more than one study",
        ),
        (
            {"studies": {k: {"notebooks": ["x"], "own": ["x"]} for k in "ab"}},
            "own notebook of two studies",
        ),
        ({"readers": {"nb": 3}}, "each value must be a profile name"),
    ],
)
def test_a_bad_file_says_what_is_wrong(data, message):
    with pytest.raises(ValueError, match=message):
        parse_studies(data)


def test_no_file_means_no_studies(tmp_path):
    studies = load_studies(tmp_path / "absent.toml")
    assert studies.studies == {} and studies.front_door is None
    (tmp_path / "bad.toml").write_text("[studies\n")
    with pytest.raises(ValueError, match="not valid TOML"):
        load_studies(tmp_path / "bad.toml")


# Profile names that are also other things: "paper" is the word for the paper's own numbers,
# "smoke" the default profile of the CLI and the notebooks, "lite" the label of lite's column
# beside a study's in the five-task Table 1.
_ALSO_WORDS = {"paper", "smoke", "lite"}


def _profile_names_in(source: str, names: set[str]) -> list[int]:
    """Lines of ``source`` holding a string constant that is exactly one of ``names``."""
    return [
        n.lineno
        for n in ast.walk(ast.parse(source))
        if isinstance(n, ast.Constant) and isinstance(n.value, str) and n.value in names
    ]


def test_no_library_module_names_a_study_profile():
    names = set(available_profiles()) - _ALSO_WORDS
    assert {"paper-hopper", "dose-hopper", "lite"} - _ALSO_WORDS <= names
    offenders = [
        f"{p.relative_to(PACKAGE.parent)}:{line}"
        for p in sorted(PACKAGE.rglob("*.py"))
        for line in _profile_names_in(p.read_text(), names)
    ]
    assert not offenders, offenders
    assert _profile_names_in('STUDY = "dose-hopper"\nx = "dose"', names) == [1]


def test_each_listed_variant_is_a_profile_variant_of_the_same_algorithm():
    from paper_repro.profiles import load_profile

    declared = {}
    for name in available_profiles():
        prof = load_profile(name)
        for label in prof.variants:
            declared.setdefault(label, set()).add(prof.base_algo(label))
    variants = load_studies().variants
    assert variants
    for name, v in variants.items():
        assert declared.get(name) == {v.algo}, (name, declared.get(name), v.algo)


def test_the_display_order_is_the_registrys_with_each_variant_after_its_algorithm():
    from paper_repro import algos

    order = load_studies().display_order()
    assert [n for n in order if n in algos.REGISTRY] == list(algos.REGISTRY)
    for name, v in load_studies().variants.items():
        i = order.index(name)
        assert order.index(v.algo) < i  # after its algorithm, before the next algorithm
        assert all(n not in algos.REGISTRY for n in order[order.index(v.algo) + 1 : i])


@pytest.mark.parametrize(
    "spec, message",
    [
        ({"algo": "ppo", "label": "x"}, "needs exactly algo, color, label"),
        ({"algo": "ppx", "label": "x", "color": "#000000"}, "'ppx' is not a registered algorithm"),
        ({"algo": "ppo", "label": "x", "color": "teal"}, "color must be '#rrggbb'"),
    ],
)
def test_a_bad_variant_says_what_is_wrong(spec, message):
    with pytest.raises(ValueError, match=message):
        parse_studies({"variants": {"v": spec}})
    with pytest.raises(ValueError, match="ppo is an algorithm"):
        parse_studies({"variants": {"ppo": {"algo": "ppo", "label": "x", "color": "#000000"}}})


def test_each_studys_table1_rows_are_cells_its_profile_trains_beside_real_paper_rows():
    from paper_repro.analysis.tables import PAPER_TABLE1
    from paper_repro.profiles import load_profile
    from paper_repro.studies import table1_cells

    studies = load_studies()
    with_table = [s for s in studies.studies.values() if s.table1]
    assert with_table  # the paper-budget studies have one
    for study in with_table:
        prof = load_profile(study.profile)  # its own cells, or those it reads elsewhere
        trained = set(prof.algos) | {a for ref in prof.references for a in ref.algos}
        cells = [c.cell for c in table1_cells(study.profile)]
        assert set(cells) <= trained and len(cells) == len(set(cells)), study.profile
        assert {c.paper for c in study.table1 if c.paper} <= set(PAPER_TABLE1)
    with pytest.raises(ValueError, match="gives no table1 for the profile 'dose-hopper'"):
        table1_cells("dose-hopper")


@pytest.mark.parametrize(
    "rows, message",
    [
        ([{"cell": "ppo"}], "needs cell and what"),
        ([{"cell": "ppo", "what": "PPO", "paper": "sac"}], "paper must be a row of the paper's"),
        ({"cell": "ppo"}, "must be an array"),
    ],
)
def test_a_bad_table1_says_what_is_wrong(rows, message):
    data = {"studies": {"s": {"notebooks": ["compute"], "table1": rows}}}
    with pytest.raises(ValueError, match=message):
        parse_studies(data)


def test_the_claims_targets_and_the_ablations_cells_are_those_the_profiles_train():
    from paper_repro.profiles import load_profile

    studies = load_studies()
    lite = load_profile("lite")
    assert [t.cell for t in studies.targets] and {t.cell for t in studies.targets} <= set(
        lite.algos
    )
    abl = load_profile("ablation-discount")
    cells = set(abl.algos) | {a for ref in abl.references for a in ref.algos}
    pairs = {(c.target, c.baseline) for c in studies.discount_ablation}
    assert len(pairs) == 4 and {x for p in pairs for x in p} == cells  # the 2 x 2, nothing else
    hopper = set(load_profile("paper-hopper").algos)
    assert cells <= hopper  # so the study's discount family reads the same four cells


@pytest.mark.parametrize(
    "claims, message",
    [
        ({"targets": [{"cell": "cppo"}]}, r"targets: must be an array of \{ cell, label \}"),
        ({"discount_ablation": [{"claim": "x", "target": "a", "baseline": "b", "compared": "c"}]},
         "claim must be cvar_term or discount"),
        ({"target": []}, r"unknown: \['target'\]"),
    ],
)  # fmt: skip
def test_a_bad_claims_table_says_what_is_wrong(claims, message):
    with pytest.raises(ValueError, match=message):
        parse_studies({"claims": claims})
