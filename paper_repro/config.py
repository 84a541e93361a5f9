"""Building a run's config: overrides from the CLI or a profile, per-environment defaults, the
time limit, validation, and the JSON form written to every run folder as ``config.json``.

The config classes themselves (every hyperparameter, CleanRL's one typed config per algorithm)
are in :mod:`paper_repro.algos.configs`; which algorithm has which is the registry's
(:mod:`paper_repro.algos`).
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import types
import typing
from collections.abc import Collection, Mapping
from typing import Any

from paper_repro.algos import CONFIGS, cvar_algos
from paper_repro.algos.configs import BaseConfig, CVaRConfig, PGCMDPCodeConfig
from paper_repro.risk import check_alpha

FALLBACK_MAX_EP_LEN = 1000  # SpinningUp's max_ep_len, for envs registered without a time limit


def env_family(env_id: str) -> str:
    """'Hopper-v5' -> 'Hopper'; 'pkg.mod:Thing-v0' -> 'Thing'."""
    return env_id.split(":")[-1].split("/")[-1].rsplit("-v", 1)[0]


def _coerce(name: str, typ: Any, raw: Any) -> Any:
    """Turn a --set value (string from the CLI, or a Python value) into the field's type
    (``typ`` resolved by :func:`typing.get_type_hints`: the annotations are strings)."""
    origin = typing.get_origin(typ)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(typ) if a is not type(None)]
        if raw is None or (isinstance(raw, str) and raw.lower() in ("none", "null")):
            return None
        return _coerce(name, args[0], raw)
    if origin is tuple:
        if isinstance(raw, str):
            raw = [
                p
                for p in raw.replace("(", "")
                .replace(")", "")
                .replace("[", "")
                .replace("]", "")
                .split(",")
                if p.strip()
            ]
        try:
            return tuple(int(v) for v in raw)
        except (TypeError, ValueError) as err:
            raise ValueError(f"{name} must be a list of integers like 64,32; got {raw!r}") from err
    if typ is bool:
        if isinstance(raw, bool):
            return raw
        if str(raw).lower() in ("1", "true", "yes", "on"):
            return True
        if str(raw).lower() in ("0", "false", "no", "off"):
            return False
        raise ValueError(f"{name} must be true or false; got {raw!r}")
    try:
        if typ is int:
            if isinstance(raw, float) and not raw.is_integer():
                raise ValueError
            value = int(float(raw)) if isinstance(raw, str) and "e" in raw.lower() else int(raw)
            return value
        if typ is float:
            value = float(raw)
        elif typ is str:
            return str(raw)
        else:
            return raw
    except (TypeError, ValueError, OverflowError) as err:
        raise ValueError(f"{name} must be of type {typ.__name__}; got {raw!r}") from err
    if not math.isfinite(value):  # NaN or inf: it would also never compare equal on resume
        raise ValueError(f"{name} must be finite; got {raw!r}")
    return value


def did_you_mean(name: str, candidates: Collection[str]) -> str:
    """``" (did you mean 'gamma'?)"`` for the closest of ``candidates``, or ``""``."""
    close = difflib.get_close_matches(name, list(candidates), n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


def check_algorithm(algo: str) -> str:
    """``algo`` if it is one of :data:`CONFIGS`; otherwise a ValueError with the closest name."""
    if algo not in CONFIGS:
        raise ValueError(
            f"unknown algorithm {algo!r}{did_you_mean(str(algo), CONFIGS)}; allowed: "
            f"{', '.join(CONFIGS)}"
        )
    return algo


def _unknown_key_hint(algo: str, key: str, fields: Collection[str]) -> str:
    """``key`` with what it probably is: a typo of a field, or another algorithm's field."""
    owners = [a for a, c in CONFIGS.items() if key in {f.name for f in dataclasses.fields(c)}]
    if owners:
        kind = " (the CVaR algorithms)" if set(owners) == set(cvar_algos()) else ""
        return f"{key} is a setting of {', '.join(owners)}{kind}, not of {algo}"
    return f"{key}{did_you_mean(key, fields)}"


# Fields renamed since runs were first written (old -> new): ``lam`` was both GAE's lambda and,
# in progress.csv, the Lagrange multiplier, and the authors'-code configs named lambda's step
# and start unlike the others. Older config.json files and overrides keep working.
RENAMED_FIELDS = {
    "lam": "gae_lambda",
    "lam_lr": "lambda_lr",
    "lam_start": "lambda_init",
    "lam_min": "lambda_min",
    "lam_max": "lambda_max",
}


def current_names(values: Mapping[str, Any]) -> dict[str, Any]:
    """``values`` (config fields, as in a config.json or overrides) with older field names
    (:data:`RENAMED_FIELDS`) replaced by today's; a ValueError if both names are given."""
    out = {}
    for key, value in values.items():
        new = RENAMED_FIELDS.get(key, key)
        if new != key and new in values:
            raise ValueError(f"{key} is the older name of {new}; give one of them, not both")
        out[new] = value
    return out


def make_config(algo: str, overrides: dict[str, Any] | None = None) -> BaseConfig:
    """Build and validate the config of ``algo`` with ``overrides`` (field name -> value; the
    older names of :data:`RENAMED_FIELDS` are accepted)."""
    check_algorithm(algo)
    cls = CONFIGS[algo]
    overrides = current_names(overrides or {})
    overrides.pop("algo", None)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(overrides) - set(fields))
    if unknown:
        raise ValueError(
            f"unknown config key(s) for {algo}: "
            + "; ".join(_unknown_key_hint(algo, k, fields) for k in unknown)
            + f"; allowed: {', '.join(sorted(fields))}"
        )
    hints = typing.get_type_hints(cls)
    values = {k: _coerce(k, hints[k], v) for k, v in overrides.items()}
    family_defaults = cls.ENV_DEFAULTS.get(env_family(values.get("env_id", cls.env_id)), {})
    values = {**family_defaults, **values}
    values.update(_time_limit(values.get("env_id", cls.env_id), values))
    cfg = cls(**values)
    validate(cfg)
    return cfg


def _time_limit(env_id: str, values: dict[str, Any]) -> dict[str, int | None]:
    """``max_ep_len`` resolved against ``env_id``'s registered time limit, and what is recorded
    beside it (``registered_max_ep_len``): see the fields' comments in :class:`BaseConfig`."""
    from paper_repro.envs import registered_time_limit

    given = values.get("max_ep_len")
    try:
        registered = registered_time_limit(env_id)
    except ValueError:
        if given is None:
            raise
        registered = None  # an explicit limit needs no registry (a stored config elsewhere)
    recorded = values.get("registered_max_ep_len")
    if recorded is not None and registered is not None and recorded != registered:
        raise ValueError(
            f"registered_max_ep_len is recorded, not set: {env_id} is registered with a time "
            f"limit of {registered}, not {recorded}; set max_ep_len instead"
        )
    if given is None:
        limit = registered if registered is not None else FALLBACK_MAX_EP_LEN
        return {"max_ep_len": limit, "registered_max_ep_len": None}
    if registered is None:
        registered = recorded
    return {
        "max_ep_len": given,
        "registered_max_ep_len": registered if registered != given else None,
    }


def validate(cfg: BaseConfig) -> None:
    """Raise ValueError naming the first field that is out of range."""
    positive_ints = [
        "total_steps",
        "steps_per_epoch",
        "num_envs",
        "max_ep_len",
        "train_v_iters",
        "checkpoint_every",
        "torch_threads",
    ]
    for name in positive_ints + [
        n for n in ("train_pi_iters", "cg_iters", "backtrack_iters") if hasattr(cfg, n)
    ]:
        if getattr(cfg, name) <= 0:
            raise ValueError(f"{name} must be a positive integer; got {getattr(cfg, name)}")
    if cfg.steps_per_epoch % cfg.num_envs:
        raise ValueError(
            f"steps_per_epoch ({cfg.steps_per_epoch}) must be divisible by num_envs ({cfg.num_envs})"
        )
    if not 0.0 <= cfg.gamma < 1.0:
        raise ValueError(f"gamma must be in [0, 1); got {cfg.gamma}")
    if not 0.0 <= cfg.gae_lambda <= 1.0:
        raise ValueError(f"gae_lambda must be in [0, 1]; got {cfg.gae_lambda}")
    if not cfg.hidden or any(h <= 0 for h in cfg.hidden):
        raise ValueError(f"hidden must be positive layer sizes; got {cfg.hidden}")
    if cfg.env_backend not in ("auto", "gymnasium", "threaded"):
        raise ValueError(
            f"env_backend must be 'auto', 'gymnasium' or 'threaded'; got {cfg.env_backend!r}"
        )
    if cfg.physics_threads <= 0:
        raise ValueError(f"physics_threads must be a positive integer; got {cfg.physics_threads}")
    if cfg.activation not in ("tanh", "relu"):
        raise ValueError(f"activation must be 'tanh' or 'relu'; got {cfg.activation!r}")
    for name in (
        "vf_lr",
        "pi_lr",
        "clip_ratio",
        "target_kl",
        "delta",
        "backtrack_coeff",
        "eta_lr",
        "lambda_lr",
        "nu_lr",
    ):
        if hasattr(cfg, name) and getattr(cfg, name) <= 0:
            raise ValueError(f"{name} must be > 0; got {getattr(cfg, name)}")
    if hasattr(cfg, "alpha"):
        try:
            check_alpha(cfg.alpha)
        except ValueError as err:
            raise ValueError(f"config alpha: {err}") from None
    if isinstance(cfg, CVaRConfig):
        if not (1.0 - cfg.alpha < cfg.beta_fraction <= 1.0):
            raise ValueError(
                f"beta_fraction (K/N) must be in (1 - alpha, 1] = ({1 - cfg.alpha:g}, 1]; got {cfg.beta_fraction}"
            )
        if cfg.lambda_init < 0:
            raise ValueError(f"lambda_init must be >= 0; got {cfg.lambda_init}")
        if cfg.penalty_normalization not in ("trajectory", "step"):
            raise ValueError(
                f"penalty_normalization must be 'trajectory' or 'step'; got {cfg.penalty_normalization!r}"
            )
        if cfg.eta_rule not in ("gradient", "quantile"):
            raise ValueError(f"eta_rule must be 'gradient' or 'quantile'; got {cfg.eta_rule!r}")
    if isinstance(cfg, PGCMDPCodeConfig) and not 0 < cfg.lambda_min <= cfg.lambda_max:
        raise ValueError(
            f"need 0 < lambda_min <= lambda_max; got lambda_min {cfg.lambda_min}, "
            f"lambda_max {cfg.lambda_max}"
        )


def config_to_dict(cfg: BaseConfig) -> dict[str, Any]:
    d = dataclasses.asdict(cfg)
    d["hidden"] = list(cfg.hidden)
    return d


def config_from_dict(d: dict[str, Any]) -> BaseConfig:
    """The config a ``config.json`` (or a policy file's metadata) holds, validated again.

    ``registered_max_ep_len`` is kept as it was recorded when the run was made (the
    environment's registration may have changed since).
    """
    recorded = d.get("registered_max_ep_len")
    cfg = make_config(
        d["algo"], {k: v for k, v in d.items() if k not in ("algo", "registered_max_ep_len")}
    )
    if recorded is not None:
        cfg.registered_max_ep_len = int(recorded)
    return cfg


# Config fields a run may differ in from its resume or its profile: bookkeeping, not numbers.
RESUMABLE_DIFFERENCES = frozenset({"checkpoint_every"})


def config_differences(
    stored: dict[str, Any], cfg: BaseConfig, ignore: Collection[str] = ()
) -> list[str]:
    """The fields whose value in ``stored`` (a run's ``config.json``) differs from ``cfg``'s.

    A field missing from ``stored`` was written before the field existed and counts as the
    field's default there (so older run folders stay comparable: eta_rule, penalty_normalization,
    registered_max_ep_len). Fields in ``ignore`` are not compared.
    """
    stored = current_names(stored)
    new = config_to_dict(cfg)
    defaults = config_to_dict(type(cfg)())
    return sorted(
        k
        for k in set(stored) | set(new)
        if k not in ignore and stored.get(k, defaults.get(k)) != new.get(k)
    )


def parse_set_args(pairs: list[str]) -> dict[str, str]:
    """``["gamma=0.99", "hidden=64,64"]`` -> dict; values stay strings until ``make_config``."""
    out = {}
    for p in pairs:
        if "=" not in p:
            raise ValueError(f"--set takes key=value; got {p!r}")
        k, v = p.split("=", 1)
        out[k.strip().replace("-", "_")] = v.strip()
    return out
