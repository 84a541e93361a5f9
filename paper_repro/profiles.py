"""Experiment profiles: which runs to train and how to evaluate them, as TOML data files.

A profile lives in ``profiles/<name>.toml`` (or any path) and is read with :func:`load_profile`,
which checks every key and number and raises ``ValueError`` naming the offending entry.
The format (every table but the first block optional)::

    description = "what this profile is for"
    algos = ["ppo", "cppo"]             # from paper_repro.config.CONFIGS
    envs = ["Hopper-v5"]                # Gymnasium ids, or 'module:Name-vN'
    seeds = [0, 1]                      # or {start = 0, count = 10}
    total_steps = 8000                  # environment steps per run

    [overrides]                         # config fields for every run (make_config validates)
    steps_per_epoch = 2000
    [env_overrides."Hopper-v5"]         # ... for the runs on one environment
    max_ep_len = 500
    [algo_overrides.cppo]               # ... for the runs of one entry of algos (applied last)
    eta_lr = 5.0

    [variants."ppo-gamma0.999"]         # a named variant: an algorithm with config overrides,
    algo = "ppo"                        # listed in algos like an algorithm; its runs, tables,
    overrides = { gamma = 0.999 }       # figures and claims rows carry its name

    seeds_per_process = 1               # train up to this many seeds of one (algorithm, env,
    batched_critic = false              # config) in one process; batch their critic fits

    job_order = "env"                   # "env": env, seed, algo; "seed": seed, env, algo (a
                                        # partial grid then holds whole seeds of every task)
    [env_algos]                         # the entries of algos trained on one env (default:
    "Swimmer-v5" = ["ppo", "cppo"]      # all of them), in the order a seed trains them

    [[reference]]                       # finished runs of another results folder, read, never
    results = "lite"                    # trained or evaluated here: results/lite next to this
    algos = ["ppo"]                     # profile's folder; envs and seeds default to this
                                        # profile's, and they must have been evaluated with the
                                        # same settings and trained for the same total_steps

    [evaluate]                          # defaults of every disturbance below
    episodes = 5
    deterministic = false               # the authors' scripts use stochastic policies
    policy = "final"                    # "final", "best", or a list of both
    alpha = 0.9                         # CVaR level of the ret_cvar column
    seed = 0                            # evaluation seed
    [evaluate.none]                     # one table per disturbance (paper_repro.disturbances)
    [evaluate.mass]
    levels = "default"                  # evaluate.py's default grid for each env ...
    [evaluate.noise]
    levels = "authors"                  # ... the authors' preset (paper_repro.perturb) ...
    [evaluate.fgsm]
    levels = [0.0, 0.1, 0.2]            # ... explicit levels,
    episodes = 3                        # and any [evaluate] setting, for this disturbance only
    [evaluate.critic]
    levels = { default = "default", "Hopper-v5" = [0.0, 0.075] }   # ... or per environment

    [risk]                              # return, CVaR and VFR of each policy (policy_risk_stats)
    episodes = 10                       # optional: policy, deterministic, alpha, seed

    [analysis]                          # a study's analysis plan, declared before its runs:
    [[analysis.rows]]                   # families of planned rows (paper_repro.plan); the
    family = "primary"                  # sweep ignores it

Overrides are layered: ``total_steps``, then ``[overrides]``, then ``env_overrides``, then a
variant's ``overrides``, then ``algo_overrides``. Levels are those of :func:`paper_repro.evaluate.evaluate_runs`: mass scales
k for ``mass`` (every body mass times k; 1 is the unchanged task), perturbation sizes eps (raw
observation units) for the observation disturbances; ``none`` takes no levels.

Every key, with what ``"default"`` and ``"authors"`` levels mean: ``docs/profiles.md``. A
profile of ``profiles/`` sweeps into ``results/<name>``, one given as a path elsewhere into
``results/<name>`` beside its file (:func:`paper_repro.sweep.default_results_dir`).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from paper_repro.algos import CONFIGS
from paper_repro.config import BaseConfig, did_you_mean, make_config
from paper_repro.disturbances import UNDISTURBED
from paper_repro.disturbances import get as get_disturbance
from paper_repro.disturbances import names as disturbance_names
from paper_repro.plan import Plan, parse_plan
from paper_repro.runfolder import POLICIES, RUNS

PROFILES_DIR = Path(__file__).resolve().parent.parent / "profiles"
DEFAULT_LEVELS = "default"  # the routine grid (paper_repro.disturbances.default_levels)
AUTHORS_LEVELS = "authors"  # the authors' preset (paper_repro.disturbances.authors_protocol)

_TOP_KEYS = {
    "name",
    "description",
    "algos",
    "envs",
    "seeds",
    "total_steps",
    "overrides",
    "env_overrides",
    "algo_overrides",
    "evaluate",
    "risk",
    "variants",
    "reference",
    "seeds_per_process",
    "batched_critic",
    "job_order",
    "env_algos",
    "analysis",
}
JOB_ORDERS = ("env", "seed")
_VARIANT_KEYS = {"algo", "overrides", "description"}
_REFERENCE_KEYS = {"results", "algos", "envs", "seeds"}
_EVAL_SETTINGS = {"episodes", "deterministic", "policy", "alpha", "seed"}
_RISK_KEYS = {"episodes", "policy", "deterministic", "alpha", "seed"}


@dataclass(frozen=True)
class EvalSpec:
    """How to evaluate every run under one disturbance.

    ``levels`` maps an env id (or ``"*"`` for all others) to a tuple of levels, to ``None`` for
    the disturbance's default grid, or to ``"authors"`` for the authors' preset.
    """

    disturbance: str
    levels: Mapping[str, tuple[float, ...] | str | None]
    episodes: int
    deterministic: bool
    policies: tuple[str, ...]
    alpha: float
    seed: int

    def levels_for(self, env_id: str) -> list[float] | None:
        """The levels to use on ``env_id``: a list, or None for evaluate.py's default grid."""
        lv = self.levels.get(env_id, self.levels.get("*"))
        if lv == AUTHORS_LEVELS:
            return _authors_levels(self.disturbance, env_id)
        return None if lv is None else list(lv)


@dataclass(frozen=True)
class RiskSpec:
    """Settings of ``policy_risk_stats`` (returns, CVaR and VFR of each run's policy)."""

    episodes: int
    policies: tuple[str, ...]
    deterministic: bool
    alpha: float
    seed: int


@dataclass(frozen=True)
class Variant:
    """A named variant: the algorithm ``algo`` with config ``overrides`` (validated)."""

    name: str
    algo: str
    overrides: dict[str, Any]
    description: str = ""


@dataclass(frozen=True)
class Reference:
    """Finished runs of another results folder that a profile reads but never trains.

    ``results`` is that folder relative to this profile's results folder (``../lite``).
    """

    results: str
    algos: tuple[str, ...]
    envs: tuple[str, ...]
    seeds: tuple[int, ...]


@dataclass(frozen=True)
class Job:
    """One (algorithm or variant, env, seed) of a profile: where it lives and how it is trained.

    ``algo`` is the algorithm that trains it; ``name`` its label (the variant's name, or the
    algorithm's). A job with ``reference`` set lives in that other results folder and is only
    read.
    """

    algo: str
    env_id: str
    seed: int
    total_steps: int
    overrides: dict[str, Any]
    name: str = ""
    reference: str | None = None

    @property
    def label(self) -> str:
        return self.name or self.algo

    @property
    def key(self) -> str:
        return f"{self.label}/{self.env_id}/seed{self.seed}"

    def run_dir(self, results: str | Path) -> Path:
        """``<results>/runs/<label>/<env>/seed<k>`` (or the same in the referenced folder)."""
        if self.reference is None:
            root = Path(results)
        else:  # "<results>/../lite" resolves even before <results> itself exists
            root = Path(os.path.normpath(Path(results) / self.reference))
        return root / RUNS / self.label / _safe_name(self.env_id) / f"seed{self.seed}"

    def config(self) -> BaseConfig:
        """The config this job trains with: its overrides over its algorithm's defaults, at its
        env, seed and budget (what the sweep hands to training)."""
        values = {**self.overrides, "env_id": self.env_id, "seed": self.seed}
        return make_config(self.algo, {**values, "total_steps": self.total_steps})


@dataclass(frozen=True)
class Profile:
    """A validated profile (see the module docstring for the file format)."""

    name: str
    path: Path
    description: str
    algos: tuple[str, ...]
    envs: tuple[str, ...]
    seeds: tuple[int, ...]
    total_steps: int
    overrides: dict[str, Any] = field(default_factory=dict)
    env_overrides: dict[str, dict[str, Any]] = field(default_factory=dict)
    algo_overrides: dict[str, dict[str, Any]] = field(default_factory=dict)
    evaluations: tuple[EvalSpec, ...] = ()
    risk: RiskSpec | None = None
    variants: dict[str, Variant] = field(default_factory=dict)
    references: tuple[Reference, ...] = ()
    seeds_per_process: int = 1  # seeds of one (algorithm, env, config) trained in one process
    batched_critic: bool = False  # their critics fitted as one batched computation
    job_order: str = "env"  # "env": env, seed, algo; "seed": seed, env, algo
    env_algos: dict[str, tuple[str, ...]] = field(default_factory=dict)  # env -> its entries
    plan: Plan | None = None  # the analysis plan of [analysis] (paper_repro.plan)

    def algos_for(self, env_id: str) -> tuple[str, ...]:
        """The entries of ``algos`` trained on ``env_id`` (``env_algos``, else all of them)."""
        return self.env_algos.get(env_id, self.algos)

    def base_algo(self, name: str) -> str:
        """The algorithm behind an entry of ``algos`` (itself, or its variant's algorithm)."""
        return self.variants[name].algo if name in self.variants else name

    def run_overrides(self, name: str, env_id: str) -> dict[str, Any]:
        """The config overrides of one run, layered (profile < env < variant < algo_overrides);
        total_steps included. ``name`` is an entry of ``algos`` (algorithm or variant)."""
        out: dict[str, Any] = {"total_steps": self.total_steps}
        out.update(self.overrides)
        out.update(self.env_overrides.get(env_id, {}))
        if name in self.variants:
            out.update(self.variants[name].overrides)
        out.update(self.algo_overrides.get(name, {}))
        return out

    def run_config(self, name: str, env_id: str) -> BaseConfig:
        """The config an entry of ``algos`` trains with on ``env_id`` (at the first seed):
        :meth:`run_overrides` over the algorithm's defaults and its per-task settings. A
        ValueError names the entry and the task when it does not build."""
        ov = self.run_overrides(name, env_id)
        for k in ("algo", "env_id", "seed"):
            if k in ov:
                raise ValueError(f"overrides may not set {k!r}; use the algos/envs/seeds lists")
        base = self.base_algo(name)
        try:
            return make_config(base, {**ov, "env_id": env_id, "seed": self.seeds[0]})
        except ValueError as err:
            what = f"variant {name} ({base})" if name in self.variants else name
            raise ValueError(f"overrides for {what} on {env_id}: {err}") from None

    def jobs(self) -> list[Job]:
        """Every (algo, env, seed) to train, ordered env, seed, algo (slow environments are not
        bunched), or with ``job_order = "seed"`` seed, env, algo (every task of seed k before
        any of seed k + 1); the algos of an env in ``algos_for``'s order. Referenced runs are in
        :meth:`reference_jobs`."""
        if self.job_order == "seed":
            cells = [(e, s) for s in self.seeds for e in self.envs]
        else:
            cells = [(e, s) for e in self.envs for s in self.seeds]
        jobs = []
        for env_id, seed in cells:
            for name in self.algos_for(env_id):
                ov = self.run_overrides(name, env_id)
                total = int(ov.pop("total_steps"))
                variant = name if name in self.variants else ""
                jobs.append(Job(self.base_algo(name), env_id, seed, total, ov, variant))
        return jobs

    def reference_jobs(self) -> list[Job]:
        """The runs read from other results folders (their algorithm is read from their config)."""
        return [
            Job(name, env_id, seed, self.total_steps, {}, "", ref.results)
            for ref in self.references
            for env_id in ref.envs
            for seed in ref.seeds
            for name in ref.algos
        ]

    def eval_settings(self, env_id: str) -> dict[str, Any]:
        """How a run on ``env_id`` is evaluated, with every grid resolved for that env (None:
        the disturbance's default grid). Two profiles with equal settings for an env give
        its runs the same tables, whatever their other envs."""
        if env_id not in self.envs:
            raise ValueError(
                f"{env_id!r} is not an env of profile {self.name!r}: {list(self.envs)}"
            )
        return {
            "evaluations": [_eval_spec(e, e.levels_for(env_id)) for e in self.evaluations],
            "risk": _risk_spec(self.risk),
        }

    def eval_fingerprint(self) -> str:
        """A hash of the evaluation settings; a run evaluated with other settings is redone."""
        spec = {
            "evaluations": [
                {
                    **_eval_spec(
                        e, {k: list(v) if isinstance(v, tuple) else v for k, v in e.levels.items()}
                    ),
                    # "authors" names a preset whose grid has changed before (it did once):
                    # its resolved levels are part of the fingerprint.
                    **(
                        {"authors_levels": {env: e.levels_for(env) for env in self.envs}}
                        if AUTHORS_LEVELS in e.levels.values()
                        else {}
                    ),
                }
                for e in self.evaluations
            ],
            "risk": _risk_spec(self.risk),
        }
        return hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()[:16]


def _eval_spec(e: EvalSpec, levels: Any) -> dict[str, Any]:
    """One disturbance's evaluation settings as plain data, with ``levels`` as given."""
    return {
        "disturbance": e.disturbance, "levels": levels, "episodes": e.episodes,
        "deterministic": e.deterministic, "policies": list(e.policies), "alpha": e.alpha,
        "seed": e.seed,
    }  # fmt: skip


def _risk_spec(risk: RiskSpec | None) -> dict[str, Any] | None:
    if risk is None:
        return None
    return {
        "episodes": risk.episodes, "policies": list(risk.policies),
        "deterministic": risk.deterministic, "alpha": risk.alpha, "seed": risk.seed,
    }  # fmt: skip


def _safe_name(env_id: str) -> str:
    """A folder name for an env id ('pkg.mod:Name-v0' -> 'pkg.mod_Name-v0')."""
    return env_id.replace(":", "_").replace("/", "_")


def profile_path(name_or_path: str | Path) -> Path:
    """``smoke`` -> ``<repo>/profiles/smoke.toml``; an existing path or ``*.toml`` is taken as is."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.is_file() or len(p.parts) > 1:
        return p
    return PROFILES_DIR / f"{name_or_path}.toml"


def available_profiles() -> list[str]:
    return sorted(p.stem for p in PROFILES_DIR.glob("*.toml"))


def load_profile(name_or_path: str | Path) -> Profile:
    """Read and validate a profile by name (``profiles/<name>.toml``) or path.

    Raises:
        FileNotFoundError: no such profile (the message lists the available ones).
        ValueError: a key is unknown or a value is out of range; the message names it.
    """
    path = profile_path(name_or_path)
    if not path.is_file():
        raise FileNotFoundError(
            f"no profile {str(name_or_path)!r}{did_you_mean(str(name_or_path), available_profiles())}"
            f" (looked for {path}); available: {', '.join(available_profiles()) or 'none'}"
        )
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as err:
        raise ValueError(f"profile {path}: not valid TOML ({err})") from None
    data = _with_plan_file(data, path)
    try:
        return parse_profile(data, name=data.get("name", path.stem), path=path)
    except ValueError as err:
        raise ValueError(f"profile {path}: {err}") from None


def load_plan(name_or_path: str | Path) -> Plan:
    """The analysis plan of a profile (:func:`load_profile`). ValueError when it declares none."""
    profile = load_profile(name_or_path)
    if profile.plan is None:
        raise ValueError(
            f"profile {profile.name!r} declares no analysis plan: give it an [analysis] table, or"
            f" write one in {plan_path(profile.path).as_posix()} (see paper_repro.plan)"
        )
    return profile.plan


def plan_path(profile_file: Path) -> Path:
    """Where a profile's plan may live outside it: ``plans/<profile>.toml`` beside the profile
    (for a pre-registered profile whose file is not edited after its first run)."""
    return profile_file.parent / "plans" / f"{profile_file.stem}.toml"


def _with_plan_file(data: dict[str, Any], path: Path) -> dict[str, Any]:
    """``data`` with the ``[analysis]`` of :func:`plan_path` if that file exists. ValueError
    when the profile has its own ``[analysis]`` as well (one plan per study), or the file holds
    anything but ``[analysis]``."""
    side = plan_path(path)
    if not side.is_file():
        return data
    try:
        plan = tomllib.loads(side.read_text())
    except tomllib.TOMLDecodeError as err:
        raise ValueError(f"plan {side}: not valid TOML ({err})") from None
    if set(plan) != {"analysis"}:
        raise ValueError(f"plan {side}: must hold only an [analysis] table; got {sorted(plan)}")
    if "analysis" in data:
        raise ValueError(
            f"profile {path} has an [analysis] table and a plan file {side}: one plan per study;"
            " keep one of them"
        )
    return {**data, "analysis": plan["analysis"]}


def parse_profile(
    data: Mapping[str, Any], name: str = "custom", path: Path | None = None
) -> Profile:
    """Validate a profile given as a dict (what ``tomllib`` returns)."""
    _no_unknown(data, _TOP_KEYS, "top level")
    for key in ("algos", "envs", "seeds", "total_steps"):
        if key not in data:
            raise ValueError(f"missing required key {key!r}")
    if not isinstance(name, str) or not name or "/" in name:
        raise ValueError(f"name must be a non-empty string without '/'; got {name!r}")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise ValueError("description must be a string")
    variants = _variants(data.get("variants", {}))
    algos = _algo_list(data["algos"], variants, bool(data.get("reference")))
    envs = _str_list(data["envs"], "envs")
    for e in envs:
        _check_env_id(e)
    seeds = _seeds(data["seeds"])
    total_steps = _positive_int(data["total_steps"], "total_steps")
    overrides, env_overrides, algo_overrides = _override_tables(data, algos, envs)
    job_order = data.get("job_order", "env")
    if job_order not in JOB_ORDERS:
        raise ValueError(f"job_order must be one of {list(JOB_ORDERS)}; got {job_order!r}")
    env_algos = _env_algos(data.get("env_algos", {}), algos, envs)
    profile = Profile(
        name=name,
        path=path or Path(f"{name}.toml"),
        description=description,
        algos=algos,
        envs=envs,
        seeds=seeds,
        total_steps=total_steps,
        overrides=overrides,
        env_overrides=env_overrides,
        algo_overrides=algo_overrides,
        variants=variants,
        references=_references(data.get("reference", []), algos, envs, seeds),
        seeds_per_process=_positive_int(data.get("seeds_per_process", 1), "seeds_per_process"),
        batched_critic=_bool(data.get("batched_critic", False), "batched_critic"),
        job_order=job_order,
        env_algos=env_algos,
    )
    _check_run_configs(profile)
    evaluations, risk = _evaluations(data.get("evaluate", {}), data.get("risk"), envs)
    plan = _plan(data["analysis"], profile, evaluations) if "analysis" in data else None
    return Profile(**{**profile.__dict__, "evaluations": evaluations, "risk": risk, "plan": plan})


def _algo_list(raw: Any, variants: Mapping[str, Variant], reads: bool) -> tuple[str, ...]:
    """The profile's ``algos``: algorithms and declared variants, every variant listed. Empty
    only for a profile that ``reads`` runs of other folders (``[[reference]]``) and trains none."""
    if raw == [] and reads:
        if variants:
            raise ValueError(f"variants {sorted(variants)} are declared but algos is empty")
        return ()
    if raw == []:
        raise ValueError(
            "algos is empty: list the algorithms to train, or read runs of other results "
            "folders with [[reference]] tables (a profile that trains nothing)"
        )
    algos = _str_list(raw, "algos")
    for a in algos:
        if a not in CONFIGS and a not in variants:
            raise ValueError(_unknown_algos_entry(a, variants))
    unused = sorted(set(variants) - set(algos))
    if unused:
        raise ValueError(f"variants {unused} are declared but not listed in algos {list(algos)}")
    return algos


def _override_tables(
    data: Mapping[str, Any], algos: Sequence[str], envs: Sequence[str]
) -> tuple[dict[str, Any], dict[str, dict[str, Any]], dict[str, dict[str, Any]]]:
    """``overrides``, ``env_overrides`` and ``algo_overrides``, each naming only listed envs
    and algorithms."""
    overrides = _table(data.get("overrides", {}), "overrides")
    env_overrides = _table(data.get("env_overrides", {}), "env_overrides")
    algo_overrides = _table(data.get("algo_overrides", {}), "algo_overrides")
    for kind, table, listed in (("env", env_overrides, envs), ("algo", algo_overrides, algos)):
        for key, ov in table.items():
            if key not in listed:
                raise ValueError(
                    f"{kind}_overrides names {key!r}{did_you_mean(key, listed)}, which is not "
                    f"in {kind}s {list(listed)}"
                )
            _table(ov, f"{kind}_overrides.{key}")
    return (
        dict(overrides),
        {k: dict(v) for k, v in env_overrides.items()},
        {k: dict(v) for k, v in algo_overrides.items()},
    )


def _check_run_configs(profile: Profile) -> None:
    """Every run's config must build: make_config checks keys, types and ranges."""
    for env_id in profile.envs:
        for name in profile.algos_for(env_id):
            cfg = profile.run_config(name, env_id)
            if cfg.total_steps < cfg.steps_per_epoch:
                what = (
                    f"variant {name} ({profile.base_algo(name)})"
                    if name in profile.variants
                    else name
                )
                raise ValueError(
                    f"{what} on {env_id}: total_steps ({cfg.total_steps}) is below "
                    f"steps_per_epoch ({cfg.steps_per_epoch}): not even one epoch"
                )


def _plan(raw: Any, profile: Profile, evaluations: Sequence[Any]) -> Plan:
    """The ``[analysis]`` plan, its cells checked against the runs each env has (the profile's
    own and its references')."""
    cells = {
        e: profile.algos_for(e)
        + tuple(a for ref in profile.references if e in ref.envs for a in ref.algos)
        for e in profile.envs
    }
    return parse_plan(raw, profile.algos, profile.envs, [e.disturbance for e in evaluations], cells)


def _env_algos(
    table: Any, algos: tuple[str, ...], envs: tuple[str, ...]
) -> dict[str, tuple[str, ...]]:
    """``env_algos``: env -> a non-empty list of entries of ``algos``; every entry of algos
    trained on some env."""
    table = _table(table, "env_algos")
    out = {}
    for env_id, names in table.items():
        if env_id not in envs:
            raise ValueError(
                f"env_algos names {env_id!r}{did_you_mean(env_id, envs)}, which is not in envs "
                f"{list(envs)}"
            )
        names = _str_list(names, f"env_algos.{env_id}")
        for a in names:
            if a not in algos:
                raise ValueError(
                    f"env_algos.{env_id} names {a!r}{did_you_mean(a, algos)}, which is not in "
                    f"algos {list(algos)}"
                )
        out[env_id] = names
    trained = {a for e in envs for a in out.get(e, algos)}
    idle = [a for a in algos if a not in trained]
    if idle:
        raise ValueError(f"algos {idle} are trained on no env (env_algos leaves them out)")
    return out


def _unknown_algos_entry(name: str, variants: Mapping[str, Variant]) -> str:
    """The error for an entry of ``algos`` that is neither an algorithm nor a declared variant:
    the closest name, and how to declare it as a variant (its algorithm guessed from a prefix
    such as ``ppo-`` in ``ppo-gamma0.999``)."""
    prefixes = [a for a in CONFIGS if name.startswith(a + "-")]
    base = max(prefixes, key=len) if prefixes else None
    hint = "" if base else did_you_mean(name, [*CONFIGS, *variants])
    declared = f", or a declared variant ({', '.join(variants)})" if variants else ""
    return (
        f"unknown algorithm {name!r} in algos{hint}; allowed: {', '.join(CONFIGS)}{declared}. "
        f"To train an algorithm with other settings under this name, declare it as a variant: "
        f'[variants."{name}"] with algo = "{base or "<one of the algorithms>"}" and '
        "overrides = { ... }"
    )


def _variants(v: Any) -> dict[str, Variant]:
    """``[variants.<name>]`` tables: ``algo`` (required), ``overrides``, ``description``."""
    out = {}
    for name, t in _table(v, "variants").items():
        where = f"variants.{name}"
        if not isinstance(name, str) or not name or "/" in name or name.startswith("."):
            raise ValueError(f"variant name must be a non-empty folder name; got {name!r}")
        if name in CONFIGS:
            raise ValueError(
                f"variant name {name!r} clashes with the algorithm of that name; pick another "
                f"(for example {name}-tuned)"
            )
        t = _table(t, where)
        _no_unknown(t, _VARIANT_KEYS, f"[{where}]")
        algo = t.get("algo")
        if algo not in CONFIGS:
            hint = did_you_mean(str(algo), CONFIGS) if isinstance(algo, str) else ""
            raise ValueError(
                f"{where}.algo must be one of {', '.join(CONFIGS)}; got {algo!r}{hint}"
                + (" (a variant cannot build on another variant)" if algo in v else "")
            )
        overrides = dict(_table(t.get("overrides", {}), f"{where}.overrides"))
        for k in ("algo", "env_id", "seed"):
            if k in overrides:
                raise ValueError(f"{where}.overrides may not set {k!r}")
        try:  # unknown keys and ill-typed values, named here rather than per run
            make_config(algo, overrides)
        except ValueError as err:
            raise ValueError(f"{where}: {err}") from None
        description = t.get("description", "")
        if not isinstance(description, str):
            raise ValueError(f"{where}.description must be a string")
        out[name] = Variant(name, algo, overrides, description)
    return out


def _references(
    v: Any, algos: tuple[str, ...], envs: tuple[str, ...], seeds: tuple[int, ...]
) -> tuple[Reference, ...]:
    """``[[reference]]`` tables: runs of another results folder, read and never trained."""
    if isinstance(v, Mapping):
        v = [v]
    if not isinstance(v, list):
        raise ValueError("reference must be an array of tables ([[reference]])")
    out, seen = [], set()
    for i, t in enumerate(v):
        where = f"reference[{i}]"
        t = _table(t, where)
        _no_unknown(t, _REFERENCE_KEYS, f"[[reference]] #{i + 1}")
        res = t.get("results")
        if not isinstance(res, str) or not res or res.startswith("/"):
            raise ValueError(
                f"{where}.results must name a results folder next to this profile's "
                f'(a profile name such as "lite"); got {res!r}'
            )
        names = _str_list(t.get("algos"), f"{where}.algos")
        clash = sorted(set(names) & set(algos))
        if clash:
            raise ValueError(
                f"{where}.algos {clash} are also trained by this profile (algos); a label "
                "names one set of runs: rename the variant or drop the reference"
            )
        r_envs = _str_list(t["envs"], f"{where}.envs") if "envs" in t else envs
        bad = sorted(set(r_envs) - set(envs))
        if bad:
            raise ValueError(f"{where}.envs {bad} are not in envs {list(envs)}")
        r_seeds = _seeds(t["seeds"]) if "seeds" in t else seeds
        for a in names:
            for e in r_envs:
                if (a, e) in seen:
                    raise ValueError(f"{where}: {a} on {e} is referenced twice")
                seen.add((a, e))
        out.append(Reference("../" + res if "/" not in res else res, names, r_envs, r_seeds))
    return tuple(out)


# -- validation helpers -------------------------------------------------------------------------
def _no_unknown(table: Mapping[str, Any], allowed: set[str], where: str) -> None:
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise ValueError(
            f"unknown key(s) {', '.join(map(repr, unknown))} in {where}; "
            f"allowed: {', '.join(sorted(allowed))}"
        )


def _table(v: Any, what: str) -> Mapping[str, Any]:
    if not isinstance(v, Mapping):
        raise ValueError(f"{what} must be a table (key = value pairs); got {v!r}")
    return v


def _str_list(v: Any, what: str) -> tuple[str, ...]:
    if not isinstance(v, list) or not v or not all(isinstance(x, str) and x for x in v):
        raise ValueError(f"{what} must be a non-empty list of strings; got {v!r}")
    if len(set(v)) != len(v):
        raise ValueError(f"{what} has duplicates: {v!r}")
    return tuple(v)


def _bool(v: Any, what: str) -> bool:
    if not isinstance(v, bool):
        raise ValueError(f"{what} must be true or false; got {v!r}")
    return v


def _is_int(v: Any) -> bool:
    if isinstance(v, bool):
        return False
    return isinstance(v, int) or (isinstance(v, float) and math.isfinite(v) and v.is_integer())


def _positive_int(v: Any, what: str) -> int:
    if not _is_int(v) or v <= 0:
        raise ValueError(f"{what} must be a positive integer; got {v!r}")
    return int(v)


def _seeds(v: Any) -> tuple[int, ...]:
    if isinstance(v, Mapping):
        _no_unknown(v, {"start", "count"}, "seeds")
        start = v.get("start", 0)
        if not _is_int(start) or start < 0:
            raise ValueError(f"seeds.start must be an integer >= 0; got {start!r}")
        count = _positive_int(v.get("count"), "seeds.count")
        return tuple(range(int(start), int(start) + count))
    if not isinstance(v, list) or not v or not all(_is_int(s) and s >= 0 for s in v):
        raise ValueError(
            f"seeds must be a non-empty list of integers >= 0 or {{start, count}}; got {v!r}"
        )
    if len(set(v)) != len(v):
        raise ValueError(f"seeds has duplicates: {v!r}")
    return tuple(int(s) for s in v)


def _check_env_id(env_id: str) -> None:
    """Known to Gymnasium's registry, or 'module:Name' whose module imports and registers it."""
    from paper_repro.envs import registered_spec

    try:
        registered_spec(env_id)
    except ValueError as err:
        raise ValueError(f"envs: {err}") from None


def _number(v: Any, what: str) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise ValueError(f"{what} must be a finite number; got {v!r}")
    return float(v)


def _authors_levels(disturbance: str, env_id: str) -> list[float]:
    from paper_repro.disturbances import authors_protocol

    return [float(x) for x in authors_protocol(env_id, disturbance)[0]]


def _shown(levels: tuple[float, ...]) -> str:
    from paper_repro.perturb import format_levels

    return format_levels(levels)


def _levels(v: Any, disturbance: str, what: str) -> tuple[float, ...] | str | None:
    if v == DEFAULT_LEVELS:
        return None
    if v == AUTHORS_LEVELS:
        return AUTHORS_LEVELS
    if not isinstance(v, list) or not v:
        raise ValueError(
            f'{what} must be "default", "authors" or a non-empty list of numbers; got {v!r}'
        )
    out = tuple(_number(x, what) for x in v)
    problems = {get_disturbance(disturbance).level_problem(x) for x in out} - {None}
    if problems:
        raise ValueError(f"{what}: {min(problems)}; got [{_shown(out)}]")
    if len(set(out)) != len(out):
        raise ValueError(f"{what} has duplicates: [{_shown(out)}]")
    return out


def _policies(v: Any, what: str) -> tuple[str, ...]:
    items = [v] if isinstance(v, str) else v
    if not isinstance(items, list) or not items or any(p not in POLICIES for p in items):
        raise ValueError(f"{what} must be one of {POLICIES} or a list of them; got {v!r}")
    if len(set(items)) != len(items):
        raise ValueError(f"{what} has duplicates: {v!r}")
    return tuple(items)


def _settings(table: Mapping[str, Any], base: dict[str, Any], where: str) -> dict[str, Any]:
    """Validated episodes/deterministic/policy/alpha/seed of one table, on top of ``base``."""
    from paper_repro.risk import check_alpha

    out = dict(base)
    if "episodes" in table:
        out["episodes"] = _positive_int(table["episodes"], f"{where}.episodes")
    if "deterministic" in table:
        if not isinstance(table["deterministic"], bool):
            raise ValueError(f"{where}.deterministic must be true or false")
        out["deterministic"] = table["deterministic"]
    if "policy" in table:
        out["policies"] = _policies(table["policy"], f"{where}.policy")
    if "alpha" in table:
        alpha = _number(table["alpha"], f"{where}.alpha")
        try:
            check_alpha(alpha)
        except ValueError as err:
            raise ValueError(f"{where}.alpha: {err}") from None
        out["alpha"] = alpha
    if "seed" in table:
        if not _is_int(table["seed"]) or table["seed"] < 0:
            raise ValueError(f"{where}.seed must be an integer >= 0; got {table['seed']!r}")
        out["seed"] = int(table["seed"])
    return out


def _evaluations(
    ev: Any, risk: Any, envs: tuple[str, ...]
) -> tuple[tuple[EvalSpec, ...], RiskSpec | None]:
    ev = _table(ev, "evaluate")
    _no_unknown(
        ev, _EVAL_SETTINGS | set(disturbance_names()), "[evaluate] (disturbances and settings)"
    )
    base = _settings(
        ev,
        {"episodes": 5, "deterministic": False, "policies": ("final",), "alpha": 0.9, "seed": 0},
        "evaluate",
    )
    specs = []
    for d in disturbance_names():  # the registry's order, whatever the file's
        if d not in ev:
            continue
        t = _table(ev[d], f"evaluate.{d}")
        _no_unknown(t, _EVAL_SETTINGS | {"levels"}, f"[evaluate.{d}]")
        s = _settings(t, base, f"evaluate.{d}")
        raw = t.get("levels", DEFAULT_LEVELS)
        if d == UNDISTURBED and raw != DEFAULT_LEVELS:
            raise ValueError('evaluate.none takes no levels (leave them out or use "default")')
        if isinstance(raw, Mapping):
            levels: dict[str, tuple[float, ...] | str | None] = {}
            for k, v in raw.items():
                if k != "default" and k not in envs:
                    raise ValueError(
                        f"evaluate.{d}.levels names env {k!r}, which is not in envs {list(envs)}"
                    )
                levels["*" if k == "default" else k] = _levels(v, d, f"evaluate.{d}.levels.{k}")
            levels.setdefault("*", None)
        else:
            levels = {"*": _levels(raw, d, f"evaluate.{d}.levels")}
        spec = EvalSpec(disturbance=d, levels=levels, **s)
        for env_id in envs:  # "authors" must be defined for every env it applies to
            if levels.get(env_id, levels["*"]) == AUTHORS_LEVELS:
                try:
                    spec.levels_for(env_id)
                except ValueError as err:
                    raise ValueError(
                        f'evaluate.{d}.levels = "authors" on {env_id}: {err} (give that env '
                        'its own levels, e.g. levels = { default = "authors", "'
                        f'{env_id}" = "default" }})'
                    ) from None
        specs.append(spec)
    risk_spec = None
    if risk is not None:
        r = _table(risk, "risk")
        _no_unknown(r, _RISK_KEYS, "[risk]")
        if "episodes" not in r:
            raise ValueError("[risk] needs episodes")
        risk_spec = RiskSpec(**_settings(r, base, "risk"))
    return tuple(specs), risk_spec
