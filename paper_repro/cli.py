"""``paper-repro`` command line: train, figures (and, as they land, evaluate, sweep, bench)."""

from __future__ import annotations

import argparse
import sys

from paper_repro.config import CONFIGS


def _train(args: argparse.Namespace) -> int:
    from paper_repro.config import parse_set_args
    from paper_repro.train import train

    result = train(
        args.algo,
        env_id=args.env,
        seed=args.seed,
        total_steps=args.total_steps,
        out=args.out,
        resume=args.resume,
        overrides=parse_set_args(args.set),
        progress_bar=not args.no_progress,
    )
    if result.already_complete:
        print(f"{result.out}: already complete, nothing to do")
    else:
        last = result.progress[-1] if result.progress else {}
        print(f"{result.out}: done; last epoch mean return {last.get('ret_mean')}")
    return 0


def _figures(args: argparse.Namespace) -> int:
    from paper_repro.notebooks import run_all

    run_all(profile=args.profile, figures_dir=args.figures_dir, quick=args.quick, only=args.only)
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="paper-repro", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)

    t = sub.add_parser("train", help="train one (algorithm, env, seed)")
    t.add_argument("--algo", required=True, choices=list(CONFIGS))
    t.add_argument(
        "--env", default="Hopper-v5", help="Gymnasium id, e.g. Hopper-v5 or module:Env-v0"
    )
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--total-steps", type=int, default=None, help="environment steps (default 3M)")
    t.add_argument("--out", required=True, help="run folder")
    t.add_argument("--resume", action="store_true", help="continue an unfinished run in --out")
    t.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", help="override a config field"
    )
    t.add_argument("--no-progress", action="store_true", help="no progress bar")
    t.set_defaults(func=_train)

    f = sub.add_parser("figures", help="run the notebooks with papermill, writing figures/")
    f.add_argument("--profile", default="smoke")
    f.add_argument("--figures-dir", default="figures")
    f.add_argument("--quick", action="store_true", help="small parameters (seconds per notebook)")
    f.add_argument("--only", nargs="*", default=None, help="notebook names to run")
    f.set_defaults(func=_figures)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, FileNotFoundError) as err:
        print(f"paper-repro {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
