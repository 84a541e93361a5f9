"""Every hyperparameter in one typed config per algorithm (CleanRL: nothing hidden).

Defaults are the paper's base, SpinningUp (docs/sources.md, "SpinningUp's defaults"), unless a
field says otherwise.
The resolved config is written to every run folder as ``config.json``.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import types
import typing
from collections.abc import Collection
from dataclasses import dataclass
from typing import Any, ClassVar

from paper_repro.risk import check_alpha


@dataclass
class BaseConfig:
    """Fields shared by all algorithms (rollout, critic, network, bookkeeping)."""

    #: Per-environment-family defaults that replace the class defaults (explicit values win).
    ENV_DEFAULTS: ClassVar[dict[str, dict[str, Any]]] = {}

    algo: str = ""
    env_id: str = "Hopper-v5"
    seed: int = 0
    total_steps: int = 3_000_000  # environment steps; epochs = ceil(total_steps / steps_per_epoch)
    steps_per_epoch: int = 4000  # summed over all env copies
    num_envs: int = 4  # env copies stepped together; each runs steps_per_epoch / num_envs steps
    # Time limit: episodes are truncated after it and V bootstrapped. None (the default): the
    # environment's registered limit (1000 for the MuJoCo tasks, 200 for Pendulum-v1), or
    # FALLBACK_MAX_EP_LEN for an environment registered without one; make_config resolves it.
    max_ep_len: int | None = None
    # Recorded, never set: the environment's registered limit, when max_ep_len was set to
    # another value (None: max_ep_len is the registered limit, or the env has none).
    registered_max_ep_len: int | None = None
    gamma: float = 0.99  # discount
    lam: float = 0.97  # GAE lambda
    vf_lr: float = 1e-3  # critic Adam learning rate
    train_v_iters: int = 80  # full-batch critic steps per epoch (always all of them)
    hidden: tuple[int, ...] = (64, 32)  # hidden layer sizes of actor and critic (separate nets)
    activation: str = "tanh"
    log_std_init: float = -0.5  # state-independent log-std of the Gaussian policy
    torch_threads: int = 1  # intra-op threads; 1 keeps runs deterministic and cores free
    checkpoint_every: int = 10  # epochs between checkpoints (and at the end)
    # "auto": the threaded MuJoCo backend (paper_repro.fastenv) for Hopper, Walker2d, HalfCheetah
    # and Swimmer -v5, the lean one (Gymnasium's numbers bit for bit) for Ant-v5, Gymnasium for
    # everything else; or force "gymnasium" / "threaded".
    env_backend: str = "auto"
    physics_threads: int = 2  # threads of the threaded backend
    # Fit the critic of epoch k while epoch k+1 is collected: the next actions depend only on the
    # policy, so the arithmetic is unchanged (tests check identical runs either way).
    pipeline_value_fit: bool = True

    @property
    def epochs(self) -> int:
        return math.ceil(self.total_steps / self.steps_per_epoch)

    @property
    def steps_per_env(self) -> int:
        return self.steps_per_epoch // self.num_envs


@dataclass
class VPGConfig(BaseConfig):
    algo: str = "vpg"
    pi_lr: float = 3e-4  # one Adam policy step per epoch


@dataclass
class PPOConfig(BaseConfig):
    algo: str = "ppo"
    pi_lr: float = 3e-4
    clip_ratio: float = 0.2  # epsilon of the clipped surrogate; usually 0.1 to 0.3
    train_pi_iters: int = 80  # max full-batch policy steps per epoch
    target_kl: float = 0.01  # stop policy steps once mean KL > 1.5 * target_kl


@dataclass
class TRPOConfig(BaseConfig):
    algo: str = "trpo"
    delta: float = 0.01  # KL trust region radius
    damping: float = 0.1  # added to the Fisher matrix in the CG solve
    cg_iters: int = 10
    backtrack_iters: int = 10
    backtrack_coeff: float = 0.8


@dataclass
class CVaRConfig:
    """The CVaR Lagrangian of the paper's problem (4) and Appendix A (shared by CPPO and PG-CMDP).

    Learning rates and initial values of eta and lambda are not given in the paper; ours are
    documented choices (README, "Deviations").
    """

    alpha: float = 0.9  # confidence level of the constraint -CVaR_alpha(-D) >= beta
    # "gradient": Appendix A's eta step with eta_lr; "quantile" (our option, not the paper's):
    # eta = the (1 - alpha) lower quantile of each epoch's complete returns, the exact minimiser
    # over eta of the epoch's empirical Lagrangian for any lambda > 0 (Rockafellar-Uryasev).
    eta_rule: str = "gradient"
    eta_lr: float = 10.0  # eta step of the "gradient" rule; eta has the units of a return
    eta_init: float | None = None  # None: the (1 - alpha) quantile of the first epoch's returns
    lambda_lr: float = 1e-3  # lambda ascent step (the authors' code: lam_lr 1e-3)
    lambda_init: float = 0.5  # (the authors' code: lam_start 0.5)
    beta_fraction: float = 0.2  # K/N: beta = mean of the worst K of N returns; must exceed 1-alpha
    beta_init: float | None = None  # None: beta of the first epoch from its own returns
    # "trajectory": (1/N) sum_i c_i grad log P(xi_i), Appendix A literally;
    # "step": divided by the number of samples instead, the scale of the PPO surrogate.
    penalty_normalization: str = "trajectory"


@dataclass
class CPPOConfig(PPOConfig, CVaRConfig):
    algo: str = "cppo"


@dataclass
class PGCMDPConfig(VPGConfig, CVaRConfig):
    algo: str = "pg-cmdp"


@dataclass
class PGCMDPCodeConfig(VPGConfig):
    """PG-CMDP as the authors' public code runs it (docs/sources.md, "Their PG-CMDP"): a VPG whose stored
    baseline is shifted down on steps whose estimated return falls below nu.

    Defaults are that code's, with the README's run settings (delay 0.8, nu_delay 0.8).
    """

    algo: str = "pg-cmdp-code"
    alpha: float = 0.9
    beta: float = 0.0  # target of nu
    nu_lr: float = 1e-3
    lam_lr: float = 1e-3
    nu_start: float = 0.0
    lam_start: float = 0.5
    nu_delay: float = 0.8  # nu <- nu_delay * mean(estimated returns) - ... at each epoch end
    delay: float = 0.8  # scale of the baseline shift (the code's default 1.0; its runs use 0.8)
    lam_min: float = 0.001  # lambda clipped to [lam_min, lam_max] at each epoch end
    lam_max: float = 0.1


# The authors' per-environment settings for their CPPO code (docs/sources.md, "Per-environment
# settings").
CPPO_CODE_ENV_DEFAULTS: dict[str, dict[str, float]] = {
    "Ant": dict(
        beta=2800, nu_start=10, gamma=0.99, nu_delay=0.2, delay=0.0024, cvar_clip_ratio=0.018
    ),
    "HalfCheetah": dict(
        beta=2500, nu_start=10, gamma=0.99, nu_delay=0.3, delay=0.0002, cvar_clip_ratio=0.01
    ),
    "Hopper": dict(
        beta=2500, nu_start=10, gamma=0.999, nu_delay=0.3, delay=0.002, cvar_clip_ratio=0.027
    ),
    "Swimmer": dict(
        beta=122, nu_start=-20, gamma=0.999, nu_delay=0.3, delay=0.002, cvar_clip_ratio=0.03
    ),
    "Walker2d": dict(
        beta=2500, nu_start=10, gamma=0.99, nu_delay=0.3, delay=0.0018, cvar_clip_ratio=0.01
    ),
}


@dataclass
class CPPOCodeConfig(PPOConfig):
    """CPPO as the authors' public code does it: a per-step penalty on the advantages.

    Defaults are that code's global defaults; for the paper's five tasks its per-environment
    settings (``CPPO_CODE_ENV_DEFAULTS``, including gamma 0.999 on Hopper and Swimmer) replace them.
    """

    ENV_DEFAULTS: ClassVar[dict[str, dict[str, Any]]] = CPPO_CODE_ENV_DEFAULTS

    algo: str = "cppo-code"
    alpha: float = 0.9
    beta: float = 2800.0  # target of nu
    lam_lr: float = 1e-3
    nu_start: float = 0.0
    lam_start: float = 0.5
    nu_delay: float = 0.8  # nu = nu_delay * mean(estimated returns) at each epoch end
    delay: float = 1.0  # scale of the per-step penalty
    cvar_clip_ratio: float = 0.05  # penalty capped at |V(s_t)| * cvar_clip_ratio
    whole_buffer_bug: bool = False  # True: re-subtract all earlier penalties at each path end


CONFIGS: dict[str, type[BaseConfig]] = {
    "vpg": VPGConfig,
    "trpo": TRPOConfig,
    "ppo": PPOConfig,
    "pg-cmdp": PGCMDPConfig,
    "cppo": CPPOConfig,
    "cppo-code": CPPOCodeConfig,
    "pg-cmdp-code": PGCMDPCodeConfig,
}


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


# The algorithms with a CVaR constraint (their configs have alpha): the CVaR settings are theirs.
CVAR_ALGOS = tuple(
    a for a, c in CONFIGS.items() if "alpha" in {f.name for f in dataclasses.fields(c)}
)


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
        kind = " (the CVaR algorithms)" if set(owners) == set(CVAR_ALGOS) else ""
        return f"{key} is a setting of {', '.join(owners)}{kind}, not of {algo}"
    return f"{key}{did_you_mean(key, fields)}"


def make_config(algo: str, overrides: dict[str, Any] | None = None) -> BaseConfig:
    """Build and validate the config of ``algo`` with ``overrides`` (field name -> value)."""
    check_algorithm(algo)
    cls = CONFIGS[algo]
    overrides = dict(overrides or {})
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
    if not 0.0 <= cfg.lam <= 1.0:
        raise ValueError(f"lam must be in [0, 1]; got {cfg.lam}")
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
        "lam_lr",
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
    if isinstance(cfg, PGCMDPCodeConfig) and not 0 < cfg.lam_min <= cfg.lam_max:
        raise ValueError(
            f"need 0 < lam_min <= lam_max; got lam_min {cfg.lam_min}, lam_max {cfg.lam_max}"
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


def config_differences(
    stored: dict[str, Any], cfg: BaseConfig, ignore: Collection[str] = ()
) -> list[str]:
    """The fields whose value in ``stored`` (a run's ``config.json``) differs from ``cfg``'s.

    A field missing from ``stored`` was written before the field existed and counts as the
    field's default there (so older run folders stay comparable: eta_rule, penalty_normalization,
    registered_max_ep_len). Fields in ``ignore`` are not compared.
    """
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
