"""Every hyperparameter in one typed config per algorithm (CleanRL: nothing hidden).

Defaults are the paper's base, SpinningUp (docs/sources.md, "SpinningUp's defaults"), unless a
field says otherwise. A config class names its algorithm (``algo``) and may carry per-environment
defaults (``ENV_DEFAULTS``); :func:`paper_repro.config.make_config` resolves and validates one,
and the resolved config is written to every run folder as ``config.json``. Plain dataclasses:
importing this module loads nothing else of the package (and no torch).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar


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
    gae_lambda: float = 0.97  # GAE lambda (SpinningUp's lam; older config.json files say lam)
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
    lambda_lr: float = 1e-3  # the multiplier's step (the authors' code: lam_lr)
    nu_start: float = 0.0
    lambda_init: float = 0.5  # (the authors' code: lam_start)
    nu_delay: float = 0.8  # nu <- nu_delay * mean(estimated returns) - ... at each epoch end
    delay: float = 0.8  # scale of the baseline shift (the code's default 1.0; its runs use 0.8)
    # lambda clipped to [lambda_min, lambda_max] at each epoch end (the code's lam_min, lam_max)
    lambda_min: float = 0.001
    lambda_max: float = 0.1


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
    lambda_lr: float = 1e-3  # the multiplier's step (the authors' code: lam_lr)
    nu_start: float = 0.0
    lambda_init: float = 0.5  # (the authors' code: lam_start)
    nu_delay: float = 0.8  # nu = nu_delay * mean(estimated returns) at each epoch end
    delay: float = 1.0  # scale of the per-step penalty
    cvar_clip_ratio: float = 0.05  # penalty capped at |V(s_t)| * cvar_clip_ratio
    whole_buffer_bug: bool = False  # True: re-subtract all earlier penalties at each path end
