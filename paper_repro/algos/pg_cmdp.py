"""PG-CMDP (Chow & Ghavamzadeh 2014): the CVaR-constrained likelihood-ratio policy gradient,
i.e. the same Lagrangian as CPPO on a VPG base (one policy-gradient step per epoch)."""

from __future__ import annotations

from paper_repro.algos.configs import PGCMDPConfig
from paper_repro.algos.cppo import CVaRPenaltyMixin
from paper_repro.algos.vpg import VPG
from paper_repro.envs import EnvSpec


class PGCMDP(CVaRPenaltyMixin, VPG):
    cfg: PGCMDPConfig

    def __init__(self, cfg: PGCMDPConfig, spec: EnvSpec):
        VPG.__init__(self, cfg, spec)
        self.init_cvar(cfg)
