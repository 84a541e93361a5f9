"""Does this checkout still train a shipped run bit for bit? The one-trainer check.

Retrains the first epochs of finished run folders with the code this script imports (the repo
checkout, or another one on PYTHONPATH) from each run's own config.json, and compares every
progress.csv column the shipped run has, clock columns aside, row by row. A study that reuses
another study's runs, or a main branch that moved on while a study's sweep ran from a frozen
checkout, is one trainer only if this says "identical" for its cells.

Usage (from the repo root):

    python benchmarks/same_trainer.py results/paper-hopper/runs/cppo-code/Hopper-v5/seed3 \
        results/paper-hopper/runs/ppo-gamma0.999/Hopper-v5/seed3 --epochs 5

Exit code 0 when every run is identical over the epochs compared, 1 otherwise; one line per run.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

from paper_repro.io import read_json

NOT_CONFIG = {"algo", "env_id", "seed", "total_steps"}  # given to train() by name


def check_run(run_dir: Path, epochs: int) -> tuple[bool, str]:
    """Retrain ``epochs`` epochs of ``run_dir`` from its config; (identical?, what differs)."""
    from paper_repro.runfolder import TIMING_COLUMNS, nu_from_eta, read_progress
    from paper_repro.train import train

    cfg = read_json(run_dir / "config.json")
    # Multipliers under today's names on both sides (older runs logged the authors' nu as eta).
    shipped = nu_from_eta(read_progress(run_dir / "progress.csv")[:epochs], cfg["algo"])
    overrides = {k: v for k, v in cfg.items() if k not in NOT_CONFIG}
    with tempfile.TemporaryDirectory() as d:
        train(
            cfg["algo"],
            env_id=cfg["env_id"],
            seed=int(cfg["seed"]),
            total_steps=epochs * int(cfg["steps_per_epoch"]),
            out=d,
            overrides=overrides,
            progress_bar=False,
        )
        fresh = nu_from_eta(read_progress(Path(d) / "progress.csv"), cfg["algo"])
    for i, (a, b) in enumerate(zip(shipped, fresh, strict=True)):
        for k, v in a.items():
            if k in TIMING_COLUMNS:
                continue
            if k not in b:
                return False, f"epoch {i}: column {k!r} is no longer logged"
            if not (v == b[k] or (v != v and b[k] != b[k])):  # NaN equals NaN here
                return False, f"epoch {i}: {k} = {v!r} shipped, {b[k]!r} now"
    return True, f"{len(shipped)} epochs identical ({len(shipped[0])} columns)"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path, help="finished run folders")
    ap.add_argument("--epochs", type=int, default=5, help="epochs to retrain (default 5)")
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    ok = True
    for run in args.runs:
        same, why = check_run(run, args.epochs)
        ok &= same
        print(f"{'identical' if same else 'DIFFERENT'}  {run}: {why}", flush=True)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
