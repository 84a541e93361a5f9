"""Does a speed change leave learning statistically the same? Train short runs, compare curves.

Usage (from the repo root; ``--code`` points at another checkout of the package to compare):

    python benchmarks/curve_check.py run --label after --out benchmarks/results/curves
    PYTHONPATH=/path/to/old/checkout python benchmarks/curve_check.py run --label before ...
    python benchmarks/curve_check.py compare benchmarks/results/curves/before.csv \
        benchmarks/results/curves/after.csv

``compare`` reports, per algorithm, the mean final return (last 5 epochs) of each label and a
two-sided Mann-Whitney U test over seeds, plus the largest per-epoch gap of the seed means.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd

from paper_repro.io import read_table


def run(label: str, out: Path, algos: list[str], seeds: list[int], steps: int, env_id: str) -> Path:
    import paper_repro
    from paper_repro.runfolder import read_progress
    from paper_repro.train import train

    rows = []
    for algo in algos:
        for seed in seeds:
            with tempfile.TemporaryDirectory() as d:
                train(algo, env_id=env_id, seed=seed, total_steps=steps, out=d, progress_bar=False)
                for r in read_progress(Path(d) / "progress.csv"):
                    rows.append(
                        {
                            "label": label,
                            "algo": algo,
                            "seed": seed,
                            "total_steps": r["total_steps"],
                            "ret_mean": r["ret_mean"],
                        }
                    )
            print(f"{label} {algo} seed {seed} done", flush=True)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{label}.csv"
    pd.DataFrame(rows).to_csv(path, index=False)
    print(f"wrote {path} (package at {Path(paper_repro.__file__).parent})")
    return path


def compare(a_path: Path, b_path: Path) -> dict:
    from scipy.stats import mannwhitneyu

    a, b = read_table(a_path), read_table(b_path)
    report = {}
    for algo in sorted(set(a.algo) & set(b.algo)):
        fa, fb = (
            df[df.algo == algo]
            .sort_values("total_steps")
            .groupby("seed")["ret_mean"]
            .agg(lambda x: x.tail(5).mean())
            for df in (a, b)
        )
        ca, cb = (df[df.algo == algo].groupby("total_steps").ret_mean.mean() for df in (a, b))
        test = mannwhitneyu(fa, fb, alternative="two-sided")
        report[algo] = {
            "final_mean": {a.label.iloc[0]: float(fa.mean()), b.label.iloc[0]: float(fb.mean())},
            "final_std": {a.label.iloc[0]: float(fa.std()), b.label.iloc[0]: float(fb.std())},
            "mann_whitney_p": float(test.pvalue),
            "seeds": int(len(fa)),
            "max_gap_of_seed_means": float(np.max(np.abs(ca.values - cb.values))),
        }
    print(json.dumps(report, indent=2))
    return report


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run")
    r.add_argument("--label", required=True)
    r.add_argument("--out", default="benchmarks/results/curves")
    r.add_argument("--algos", nargs="+", default=["ppo", "cppo"])
    r.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3])
    r.add_argument("--steps", type=int, default=100_000)
    r.add_argument("--env", default="Hopper-v5")
    c = sub.add_parser("compare")
    c.add_argument("a")
    c.add_argument("b")
    c.add_argument("--out", default=None, help="write the report as JSON")
    args = p.parse_args(argv)
    if args.cmd == "run":
        run(args.label, Path(args.out), args.algos, args.seeds, args.steps, args.env)
    else:
        rep = compare(Path(args.a), Path(args.b))
        if args.out:
            Path(args.out).write_text(json.dumps(rep, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
