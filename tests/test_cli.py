"""The command line as a newcomer meets it: help on every option, errors that say what was
meant, a sweep's jobs listed without running them, and where a path profile's results go."""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from pathlib import Path

import pytest
from test_sweep import tiny_profile, write_profile

from paper_repro import cli
from paper_repro.cli import build_parser
from paper_repro.cli import main as cli_main
from paper_repro.config import make_config
from paper_repro.perturb import format_level, format_levels
from paper_repro.profiles import load_profile, parse_profile

# In the order `paper-repro --help` lists them (as it did before build_parser was split up).
COMMANDS = ("train", "bench", "evaluate", "risk", "play", "dose", "figures", "sweep", "report")


def _actions(parser: argparse.ArgumentParser, path: tuple[str, ...] = ("paper-repro",)):
    """(command path, action) for every action of ``parser`` and its subcommands."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _actions(sub, (*path, name))
        yield path, action


def test_every_option_of_every_command_has_help():
    missing = [
        f"{' '.join(path)} {'/'.join(a.option_strings) or a.dest}"
        for path, a in _actions(build_parser())
        if not (a.help or "").strip()
    ]
    assert missing == []


def test_the_top_level_help_names_every_command(capsys):
    with pytest.raises(SystemExit) as exit_:
        cli_main(["--help"])
    assert exit_.value.code == 0
    text = capsys.readouterr().out
    assert all(c in text for c in COMMANDS), text
    assert "as they land" not in text
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    assert tuple(sub.choices) == COMMANDS


def _declaration(action: argparse.Action) -> tuple:
    """Everything of an option that its help shows or its parsing depends on."""
    return (
        type(action),
        tuple(action.option_strings),
        action.dest,
        action.nargs,
        action.const,
        action.default,
        action.type,
        action.choices,
        action.required,
        action.help,
        action.metavar,
    )


# (helper, its keyword arguments, the commands that take their options from it)
SHARED_OPTIONS = [
    (cli._add_tensorboard_option, {}, ("train", "sweep")),
    (cli._add_deterministic_option, {}, ("evaluate", "risk", "play")),
    (cli._add_progress_bar_option, {}, ("train", "evaluate", "risk")),
    (cli._add_eval_options, {"episodes_default": None}, ("evaluate",)),
    (cli._add_eval_options, {"episodes_default": 10}, ("risk",)),
    (cli._add_debug_option, {"after_command": True}, COMMANDS),
]


@pytest.mark.parametrize(
    "helper, kwargs, commands",
    SHARED_OPTIONS,
    ids=[f"{h.__name__}{sorted(kw.items())}" for h, kw, _ in SHARED_OPTIONS],
)
def test_a_shared_option_is_declared_alike_on_every_command_that_takes_it(
    helper: Callable[..., None], kwargs: dict[str, object], commands: tuple[str, ...]
) -> None:
    # A command that redeclares a shared option by hand, or drops it, drifts from the others.
    alone = argparse.ArgumentParser(add_help=False)
    helper(alone, **kwargs)
    expected = [_declaration(a) for a in alone._actions]
    parsers = next(
        a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)
    ).choices
    for command in commands:
        declared = {a.dest: a for a in parsers[command]._actions}
        got = [_declaration(declared[a.dest]) for a in alone._actions if a.dest in declared]
        assert got == expected, command


def test_a_mistyped_config_key_suggests_the_key(capsys, tmp_path):
    code = cli_main(["train", "--algo", "ppo", "--set", "gama=0.995", "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1
    assert err.startswith("paper-repro train: error: unknown config key(s) for ppo: gama")
    assert "did you mean 'gamma'?" in err
    assert not any(tmp_path.iterdir())


def test_alpha_on_ppo_says_which_algorithms_take_it():
    with pytest.raises(ValueError) as err:
        make_config("ppo", {"alpha": 0.95})
    message = str(err.value)
    assert "alpha is a setting of" in message and "the CVaR algorithms" in message
    named = message.split("alpha is a setting of ")[1].split(" (the CVaR")[0].split(", ")
    assert sorted(named) == sorted(["cppo", "pg-cmdp", "cppo-code", "pg-cmdp-code"])
    assert make_config("cppo", {"alpha": 0.95}).alpha == 0.95


def test_a_mistyped_algorithm_suggests_the_algorithm(capsys, tmp_path):
    with pytest.raises(SystemExit) as exit_:
        cli_main(["train", "--algo", "cpo", "--out", str(tmp_path)])
    assert exit_.value.code == 2
    assert "did you mean 'cppo'?" in capsys.readouterr().err
    with pytest.raises(ValueError, match="unknown algorithm 'trpoo' .did you mean 'trpo'.."):
        make_config("trpoo")


@pytest.mark.parametrize(
    "entry, expected",
    [
        ("ppo-gamma0.999", '[variants."ppo-gamma0.999"] with algo = "ppo"'),
        ("cppo-code-fast", '[variants."cppo-code-fast"] with algo = "cppo-code"'),
        ("cpo", "did you mean 'cppo'?"),
    ],
)
def test_an_algos_entry_without_its_variant_says_how_to_declare_it(entry, expected):
    data = {"algos": [entry], "envs": ["Hopper-v5"], "seeds": [0], "total_steps": 8000}
    with pytest.raises(ValueError, match=f"unknown algorithm '{entry}' in algos") as err:
        parse_profile(data)
    assert expected in str(err.value)


def test_evaluate_on_a_results_folder_says_which_folder_to_pass(tmp_path, capsys):
    results = tmp_path / "results"
    (results / "runs" / "ppo" / "Hopper-v5" / "seed0").mkdir(parents=True)
    (results / "manifest.json").write_text("{}")
    code = cli_main(
        ["evaluate", str(results), "--disturbance", "none", "--out", str(tmp_path / "x.csv")]
    )
    err = capsys.readouterr().err
    assert code == 2
    assert "is a results folder" in err and "pass runs/<algo>/<env>/seed<k>" in err
    assert "runs/ppo/Hopper-v5/seed0" in err
    assert not (tmp_path / "x.csv").exists()


def test_a_profile_given_as_a_path_keeps_its_results_beside_it(tmp_path):
    from paper_repro.sweep import default_results_dir

    (tmp_path / "mine").mkdir()
    path = write_profile(tmp_path / "mine", tiny_profile(name="mystudy"))
    assert default_results_dir(load_profile(path)) == tmp_path / "mine" / "results" / "mystudy"
    assert default_results_dir(load_profile("smoke")) == Path("results") / "smoke"


def test_sweep_dry_run_lists_each_job_with_its_state_and_writes_nothing(tmp_path, capsys):
    from paper_repro.sweep import sweep

    results = tmp_path / "results"
    runs = results / "runs"
    # ppo: trained and evaluated (by a sweep); cppo: trained only; vpg: its training failed
    # (manifest).
    ppo_only = write_profile(tmp_path, tiny_profile(algos=["ppo"]))
    assert sweep(ppo_only, results=results, progress=False).ok
    path = write_profile(tmp_path, tiny_profile(algos=["ppo", "cppo", "vpg"]))
    (runs / "cppo" / "Hopper-v5" / "seed0").mkdir(parents=True)
    (runs / "cppo" / "Hopper-v5" / "seed0" / "done.json").write_text("{}")
    failed = {"id": "vpg/Hopper-v5/seed0", "state": "failed", "error": "TrainingDiverged: NaN"}
    (results / "manifest.json").write_text(json.dumps({"jobs": [failed]}))
    before = sorted((p, p.stat().st_mtime_ns) for p in tmp_path.rglob("*"))

    code = cli_main(["sweep", "--profile", str(path), "--results", str(results), "--dry-run"])
    out = capsys.readouterr().out
    states = {line.split()[1]: line.split()[0] for line in out.splitlines()[:-1]}
    assert code == 0
    assert states == {
        "ppo/Hopper-v5/seed0": "evaluated",
        "cppo/Hopper-v5/seed0": "trained",
        "vpg/Hopper-v5/seed0": "failed",
    }
    assert "TrainingDiverged: NaN" in out
    assert "would train 1 and evaluate 1" in out.splitlines()[-1]
    assert sorted((p, p.stat().st_mtime_ns) for p in tmp_path.rglob("*")) == before


def test_levels_are_printed_rounded():
    assert format_level(0.1 + 0.05) == "0.15" and 0.1 + 0.05 == 0.15000000000000002
    assert format_levels([0.0, 0.30000000000000004, 1e-5]) == "0, 0.3, 1e-05"
    data = {
        "algos": ["ppo"],
        "envs": ["Hopper-v5"],
        "seeds": [0],
        "total_steps": 8000,
        "evaluate": {"noise": {"levels": [0.1 + 0.05, 0.15000000000000002]}},
    }
    with pytest.raises(ValueError, match=r"has duplicates: \[0.15, 0.15\]") as err:
        parse_profile(data)
    assert "0.15000000000000002" not in str(err.value)


def test_a_mistyped_profile_name_suggests_the_profile(capsys):
    assert cli_main(["sweep", "--profile", "lit", "--dry-run"]) == 2
    err = capsys.readouterr().err
    assert "no profile 'lit' (did you mean 'lite'?)" in err and len(err.strip().splitlines()) == 1
