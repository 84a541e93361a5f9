"""Does this checkout still evaluate a shipped run bit for bit? The evaluation's one-trainer check.

For each run folder, re-evaluates a few levels of every disturbance table in its ``eval/``
folder with the code this script imports, at the table's own settings (episodes, seed,
policy, alpha, deterministic), and compares the return columns exactly.

Usage (from the repo root):

    python benchmarks/same_evaluator.py results/dose-hopper/runs/cppo-code/Hopper-v5/seed0 --levels 2

Exit code 0 when every row compared is identical, 1 otherwise; one line per table.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

COMPARED = ("ret_mean", "ret_std", "ret_min", "ret_max", "ret_cvar", "len_mean")


def check_table(run: Path, table: Path, n_levels: int) -> tuple[bool, str]:
    import pandas as pd

    from paper_repro.evaluate import evaluate_runs

    rows = pd.read_csv(
        table, float_precision="round_trip"
    )  # any version's table: only the compared columns are read
    # The first, a middle and the last level: the undisturbed end and the strongest one.
    picks = np.unique(np.linspace(0, len(rows) - 1, max(1, n_levels)).round().astype(int))
    sub = rows.iloc[picks]
    first = sub.iloc[0]
    with tempfile.TemporaryDirectory() as d:
        again = evaluate_runs(
            [run],
            str(first["disturbance"]),
            levels=[float(x) for x in sub["level"]],
            episodes=int(first["episodes"]),
            deterministic=str(first["deterministic"]).lower() in ("true", "1"),
            policy=str(first["policy"]),
            alpha=float(first["alpha"]),
            seed=int(first["eval_seed"]),
            out=Path(d) / "again.csv",
            progress=False,
        )
    cols = [c for c in COMPARED if c in sub.columns]
    a, b = sub[cols].to_numpy(float), again[cols].to_numpy(float)
    same = a.shape == b.shape and bool(np.array_equal(a, b, equal_nan=True))
    return same, f"{len(sub)} levels, {len(cols)} columns" + ("" if same else f": {a} != {b}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path, help="evaluated run folders")
    ap.add_argument("--levels", type=int, default=2, help="levels per table (default 2)")
    args = ap.parse_args(argv)
    ok = True
    for run in args.runs:
        for table in sorted((run / "eval").glob("*.csv")):
            if table.stem.startswith("risk"):
                continue  # not a disturbance table
            same, what = check_table(run, table, args.levels)
            ok &= same
            print(f"{'identical' if same else 'DIFFERENT'}  {run} {table.stem}: {what}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
