"""paper-repro: reproduce the CPPO paper (IJCAI-22) from training to figures.

Commands: train (one run, or a seed group), evaluate (returns under a disturbance), risk
(return, CVaR and value function range), dose (how much the CVaR penalty acts), sweep (every run of a profile; --dry-run lists them),
figures (sweep, then run the notebooks), report (the executed notebooks as a static site) and
bench (training throughput). Errors are one line, "paper-repro <command>: error: ...", with
exit code 2.
"""

from __future__ import annotations

import argparse
import sys

from paper_repro.algos import CONFIGS, CVAR_ALGOS


def parse_seeds(spec: str) -> list[int]:
    """'0-9' -> [0..9]; '0,3,5' -> [0, 3, 5]; '1-3,7' -> [1, 2, 3, 7]."""
    seeds: list[int] = []
    for part in str(spec).split(","):
        part = part.strip()
        try:
            if "-" in part:
                lo, hi = (int(x) for x in part.split("-", 1))
                if hi < lo:
                    raise ValueError
                seeds.extend(range(lo, hi + 1))
            elif part:
                seeds.append(int(part))
        except ValueError:
            raise ValueError(
                f"--seeds takes integers and ranges like 0-9 or 0,3,5; got {spec!r}"
            ) from None
    if not seeds or min(seeds) < 0 or len(set(seeds)) != len(seeds):
        raise ValueError(f"--seeds must name distinct seeds >= 0; got {spec!r}")
    return seeds


def _algorithm(name: str) -> str:
    """argparse type of --algo: an algorithm name, or an error with the closest one."""
    from paper_repro.config import check_algorithm

    try:
        return check_algorithm(name)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def _train(args: argparse.Namespace) -> int:
    from paper_repro.config import parse_set_args
    from paper_repro.train import train

    if args.seeds is not None:
        return _train_group(args)
    if args.batched_critic:
        raise ValueError("--batched-critic is for a seed group (--seeds)")
    result = train(
        args.algo,
        env_id=args.env,
        seed=args.seed,
        total_steps=args.total_steps,
        out=args.out,
        resume=args.resume,
        overrides=parse_set_args(args.set),
        progress_bar=not args.no_progress,
        tensorboard=args.tensorboard,
    )
    return _report_run(result)


def _report_run(r, seed: int | None = None) -> int:
    """One line per run; success only for a finished run folder (done.json written)."""
    which = "" if seed is None else f" (seed {seed})"
    if r.failed is not None:
        print(f"{r.out}: stopped: {r.failed}", file=sys.stderr)
        return 1
    if not r.complete:
        print(
            f"{r.out}: not finished{which}: {len(r.progress)} of {r.config.epochs} epochs, no "
            "done.json; run again with --resume",
            file=sys.stderr,
        )
        return 1
    if r.already_complete:
        print(f"{r.out}: already complete, nothing to do")
    elif r.finished_from_checkpoint:
        print(
            f"{r.out}: every epoch was trained but the final files were missing (killed while "
            f"saving them); wrote policy_final and done.json from the last checkpoint{which}"
        )
    else:
        last = r.progress[-1] if r.progress else {}
        print(f"{r.out}: done{which}; last epoch mean return {last.get('ret_mean')}")
    return 0


def _train_group(args: argparse.Namespace) -> int:
    from pathlib import Path

    from paper_repro.config import parse_set_args
    from paper_repro.train import train_seeds

    seeds = parse_seeds(args.seeds)
    out = Path(args.out)
    results = train_seeds(
        args.algo,
        args.env,
        seeds,
        total_steps=args.total_steps,
        outs=[out / f"seed{s}" for s in seeds],
        resume=args.resume,
        overrides=parse_set_args(args.set),
        progress_bar=not args.no_progress,
        batched_critic=args.batched_critic,
        tensorboard=args.tensorboard,
    )
    codes = [_report_run(r, s) for s, r in zip(seeds, results, strict=True)]
    return max(codes)


def _figures(args: argparse.Namespace) -> int:
    """The README's main job: make sure the profile's results exist, then run the notebooks."""
    from paper_repro.notebooks import notebook_runs, run_all

    runs = notebook_runs(args.only)
    needs_results = any(not r.name.startswith("theory") for r in runs)
    results = args.results
    if needs_results and not args.no_sweep:
        from paper_repro.profiles import load_profile
        from paper_repro.sweep import default_results_dir, sweep

        profile = load_profile(args.profile)
        results = results or default_results_dir(profile)
        print(f"sweep of profile {profile.name!r} into {results} (complete runs are skipped)")
        outcome = sweep(profile, jobs=args.jobs, results=results)
        if not outcome.ok:
            return _report_sweep("figures", outcome)
    run_all(
        profile=args.profile,
        figures_dir=args.figures_dir,
        out_dir=args.notebooks_dir,
        quick=args.quick,
        only=args.only,
        results_dir=results,
        envs=args.envs,
        algos=args.algos,
    )
    if needs_results and args.no_sweep:  # the results as they are: say what they lack
        from paper_repro.profiles import load_profile
        from paper_repro.sweep import default_results_dir, unfinished_jobs

        folder = results or default_results_dir(load_profile(args.profile))
        missing = unfinished_jobs(folder, args.envs, args.algos)
        for key, why in missing.items():
            print(f"paper-repro figures: incomplete: {key}: {why}", file=sys.stderr)
        return 1 if missing else 0
    return 0


def _sweep(args: argparse.Namespace) -> int:
    from paper_repro.sweep import sweep

    if args.dry_run:
        return _sweep_dry_run(args)
    try:
        result = sweep(
            args.profile,
            executor=args.executor,
            jobs=args.jobs,
            address=args.address,
            results=args.results,
            progress=not args.no_progress,
            log=print if args.no_progress else None,
            seeds_per_process=args.seeds_per_process,
            tensorboard=args.tensorboard,
        )
    except RuntimeError as err:  # the results folder is in use by another sweep
        print(f"paper-repro sweep: error: {err}", file=sys.stderr)
        return 2
    return _report_sweep("sweep", result)


def _report_sweep(command: str, result) -> int:
    """Exit 1, listing them, when a job the sweep was asked for failed or is incomplete."""
    if result.failed:
        print(
            f"paper-repro {command}: {len(result.failed)} job(s) failed: "
            f"{', '.join(result.failed)} (errors in {result.results / 'manifest.json'})",
            file=sys.stderr,
        )
    for key, why in result.incomplete.items():
        print(f"paper-repro {command}: incomplete: {key}: {why}", file=sys.stderr)
    return 0 if result.ok else 1


def _sweep_dry_run(args: argparse.Namespace) -> int:
    """List the profile's jobs and their state; run and write nothing."""
    from collections import Counter

    from paper_repro.sweep import STATES, sweep_plan

    results, plan = sweep_plan(args.profile, args.results)
    width = max(len(e["id"]) for e in plan)
    for e in plan:
        note = " (read from another results folder)" if e["reference"] else ""
        error = f"  {e['error']}" if e["error"] else ""
        print(f"{e['state']:<9}  {e['id']:<{width}}  {e['run_dir']}{note}{error}")
    counts = Counter(e["state"] for e in plan)
    own = [e for e in plan if not e["reference"]]
    to_train = sum(e["on_disk"] == "pending" for e in own)
    to_evaluate = sum(e["on_disk"] == "trained" for e in own)
    print(
        f"{len(plan)} jobs in {results}: "
        + ", ".join(f"{counts[s]} {s}" for s in STATES if counts[s])
        + f"; a sweep would train {to_train} and evaluate {to_evaluate} (dry run: nothing was "
        "run or written)"
    )
    return 0


def _report(args: argparse.Namespace) -> int:
    from paper_repro.report import build_report

    pages = build_report(
        args.notebooks_dir,
        args.out,
        figures_dir=args.figures_dir,
        show_inputs=args.show_inputs,
        api=not args.no_api,
    )
    errors = [p.name for p in pages if p.errors]
    print(f"{args.out}/index.html: {len(pages)} notebooks; open it in a browser")
    if errors:
        print(
            f"paper-repro report: {len(errors)} notebook(s) have error outputs: "
            f"{', '.join(errors)}",
            file=sys.stderr,
        )
        return 1
    return 0


def _bench(args: argparse.Namespace) -> int:
    import importlib
    from pathlib import Path

    bench_dir = Path(__file__).resolve().parent.parent / "benchmarks"
    if not (bench_dir / "throughput.py").exists():
        raise FileNotFoundError(
            f"{bench_dir} not found: `paper-repro bench` runs from a source checkout"
        )
    sys.path.insert(
        0, str(bench_dir)
    )  # importable by name, also in the spawned measurement processes
    module = importlib.import_module("throughput")
    module.run(
        args.env,
        steps=args.steps,
        out=args.out,
        include_sb3=not args.no_sb3,
        group=args.group,
        group_algos=tuple(args.group_algos),
    )
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    import torch

    from paper_repro.disturbances import authors_protocol, is_mass
    from paper_repro.evaluate import evaluate_runs, load_agent

    torch.set_num_threads(1)
    levels, episodes = args.levels, args.episodes
    if args.protocol == "authors":
        env_ids = sorted({load_agent(r, args.policy)[2].env_id for r in args.run_dirs})
        if levels is None and len(env_ids) > 1 and is_mass(args.disturbance):
            raise ValueError(
                f"--protocol authors with --disturbance {args.disturbance} needs run folders of one env "
                f"(got {', '.join(env_ids)}); evaluate each env separately"
            )
        preset_levels, preset_episodes = authors_protocol(env_ids[0], args.disturbance)
        levels = [float(x) for x in preset_levels] if levels is None else levels
        episodes = preset_episodes if episodes is None else episodes
    df = evaluate_runs(
        args.run_dirs,
        args.disturbance,
        levels=levels,
        episodes=10 if episodes is None else episodes,
        deterministic=args.deterministic,
        policy=args.policy,
        alpha=args.alpha,
        seed=args.seed,
        out=args.out,
        progress=not args.no_progress,
    )
    from paper_repro.disturbances import levels_text

    shown = sorted(set(df["level"])) if len(df) else []
    envs = set(df["env_id"]) if len(df) else set()
    env = next(iter(envs)) if len(envs) == 1 else None  # one env: its units; else k as it is
    span = ""
    if shown:
        ends = [shown[0], shown[-1]] if len(shown) > 1 else shown
        span = f"; {len(shown)} level{'s' if len(shown) > 1 else ''}: " + levels_text(
            args.disturbance, env, ends, sep=" to "
        )
    print(f"{args.out}: {len(df)} rows ({args.disturbance}{span})")
    return 0


def _risk(args: argparse.Namespace) -> int:
    import torch

    from paper_repro.evaluate import policy_risk_stats

    torch.set_num_threads(1)
    df = policy_risk_stats(
        args.run_dirs,
        episodes=args.episodes,
        policy=args.policy,
        alpha=args.alpha,
        seed=args.seed,
        out=args.out,
        deterministic=args.deterministic,
        progress=not args.no_progress,
    )
    print(f"{args.out}: {len(df)} rows")
    return 0


def _dose(args: argparse.Namespace) -> int:
    import torch

    from paper_repro.analysis.dose import DOSE_FILE, write_dose_table

    torch.set_num_threads(1)
    if args.epochs < 1:
        raise ValueError(f"--epochs must be a positive integer; got {args.epochs}")
    df = write_dose_table(args.results, epochs=args.epochs, progress=not args.no_progress)
    print(f"{args.results}/{DOSE_FILE}: {len(df)} runs")
    return 0


def _play(args: argparse.Namespace) -> int:
    import torch

    from paper_repro.disturbances import UNDISTURBED, levels_text
    from paper_repro.io import read_json
    from paper_repro.play import play

    torch.set_num_threads(1)
    df = play(
        args.run_dir,
        policy=args.policy,
        disturbance=args.disturbance,
        levels=args.levels,
        episodes=args.episodes,
        seed=args.seed,
        deterministic=args.deterministic,
        video=args.video,
        size=args.size,
        video_seconds=args.video_seconds,
    )
    env_id = read_json(f"{args.run_dir}/config.json").get("env_id")
    for level, g in df.groupby("level", sort=False):
        where = (
            ""
            if args.disturbance == UNDISTURBED
            else f"{args.disturbance} {levels_text(args.disturbance, env_id, level)}: "
        )
        rets = ", ".join(f"{r:.1f}" for r in g["return"])
        print(
            f"{where}returns {rets} (mean {g['return'].mean():.1f}; lengths "
            f"{', '.join(str(n) for n in g['length'])})"
        )
    if args.video:
        print(f"{args.video}: episode 0 of each level")
    return 0


TENSORBOARD_HELP = (
    "also log each epoch's progress.csv row to RUN/tensorboard (view: tensorboard --logdir "
    "...); needs the tensorboard package (pip install tensorboard); no number changes"
)


def _add_tensorboard_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--tensorboard", action="store_true", help=TENSORBOARD_HELP)


def _add_deterministic_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--deterministic", action="store_true", help="act with the mean action")


def _add_progress_bar_option(parser: argparse.ArgumentParser) -> None:
    # dose and sweep declare their own --no-progress: there it also changes what is printed
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def _add_debug_option(parser: argparse.ArgumentParser, *, after_command: bool) -> None:
    # Given after the command's name, an absent --debug must not reset one given before it.
    unset = {"default": argparse.SUPPRESS} if after_command else {}
    parser.add_argument(
        "--debug", action="store_true", help="on an error, show the full traceback", **unset
    )


def _add_eval_options(parser: argparse.ArgumentParser, episodes_default: int | None) -> None:
    parser.add_argument(
        "run_dirs", nargs="+", metavar="RUN_DIR", help="run folders (paper-repro train)"
    )
    parser.add_argument(
        "--episodes",
        type=int,
        default=episodes_default,
        help="episodes per row, played in parallel env copies (default 10)",
    )
    _add_deterministic_option(parser)
    parser.add_argument(
        "--policy",
        default="final",
        choices=["final", "best"],
        help="policy_final (default) or policy_best (the best epoch's) of each run",
    )
    parser.add_argument("--seed", type=int, default=0, help="evaluation seed")
    parser.add_argument("--alpha", type=float, default=0.9, help="CVaR level of ret_cvar")
    parser.add_argument("--out", required=True, help="CSV file")
    _add_progress_bar_option(parser)


# argparse does not export the type add_subparsers returns: its private name, once
Subcommands = argparse._SubParsersAction


def _add_train_parser(subcommands: Subcommands) -> None:
    parser = subcommands.add_parser(
        "train",
        help="train one (algorithm, env, seed), or several seeds in one process (--seeds)",
    )
    parser.add_argument(
        "--algo",
        required=True,
        type=_algorithm,
        metavar="ALGO",
        help=f"the algorithm: {', '.join(CONFIGS)}",
    )
    parser.add_argument(
        "--env", default="Hopper-v5", help="Gymnasium id, e.g. Hopper-v5 or module:Env-v0"
    )
    parser.add_argument("--seed", type=int, default=0, help="the run's seed (default 0)")
    parser.add_argument(
        "--seeds",
        default=None,
        help="a seed group in one process, e.g. 0-9: --out DIR gets DIR/seed<k>, each an "
        "ordinary run folder, bit for bit the run of that seed alone",
    )
    parser.add_argument(
        "--batched-critic",
        action="store_true",
        help="with --seeds: fit the critics of all seeds as one batched computation (faster; "
        "equal to the single-seed runs to float rounding only)",
    )
    parser.add_argument(
        "--total-steps", type=int, default=None, help="environment steps (default 3M)"
    )
    parser.add_argument(
        "--out", required=True, help="run folder (with --seeds: the group's folder)"
    )
    parser.add_argument("--resume", action="store_true", help="continue an unfinished run in --out")
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a config field (repeatable), e.g. gamma=0.995 or hidden=64,64; alpha and "
        f"the other CVaR settings belong to {', '.join(CVAR_ALGOS)}",
    )
    _add_progress_bar_option(parser)
    _add_tensorboard_option(parser)
    parser.set_defaults(func=_train)


def _add_bench_parser(subcommands: Subcommands) -> None:
    parser = subcommands.add_parser(
        "bench", help="training throughput side by side (benchmarks/throughput.py)"
    )
    parser.add_argument(
        "--env",
        nargs="+",
        default=["Hopper-v5"],
        help="environments to measure (default Hopper-v5)",
    )
    parser.add_argument("--steps", type=int, default=40_000, help="training steps per measurement")
    parser.add_argument(
        "--out",
        default="benchmarks/results/throughput.json",
        help="JSON file of the measurements (default benchmarks/results/throughput.json)",
    )
    parser.add_argument(
        "--no-sb3", action="store_true", help="skip Stable-Baselines3 even if installed"
    )
    parser.add_argument(
        "--group",
        type=int,
        default=0,
        help="also measure seed groups of this many seeds in one process (e.g. 10) against two "
        "single-seed jobs in parallel",
    )
    parser.add_argument(
        "--group-algos",
        nargs="+",
        default=["cppo", "ppo", "trpo", "vpg"],
        help="algorithms of the --group measurement (default cppo ppo trpo vpg)",
    )
    parser.set_defaults(func=_bench)


def _add_evaluate_parser(subcommands: Subcommands) -> None:
    parser = subcommands.add_parser(
        "evaluate",
        help="returns under a mass change, observation noise or an observation attack",
        description="One CSV row per (run, level); resumable: rows already in --out are kept.",
    )
    _add_eval_options(parser, None)
    parser.add_argument(
        "--disturbance",
        required=True,
        help="none, mass (mass and inertia, constants recomputed), mass-authors (masses only, "
        "as the authors' test_mass.py), noise, fgsm, critic, mad or uniform",
    )
    parser.add_argument(
        "--levels",
        type=float,
        nargs="+",
        default=None,
        help="mass scales k (mass) or eps in raw observation units (others); default per env",
    )
    parser.add_argument(
        "--protocol",
        choices=["authors"],
        default=None,
        help="the authors' preset: torso mass linspace(1.0, 7.5, 100) (paper units), noise eps "
        "linspace(0, 0.4, 100), attack eps linspace(0, 0.2, 100), 5 episodes (explicit "
        "--levels/--episodes win)",
    )
    parser.set_defaults(func=_evaluate)


def _add_risk_parser(subcommands: Subcommands) -> None:
    parser = subcommands.add_parser(
        "risk", help="return, CVaR and value function range (critic and Monte Carlo) per run"
    )
    _add_eval_options(parser, 10)
    parser.set_defaults(func=_risk)


def _add_play_parser(subcommands: Subcommands) -> None:
    parser = subcommands.add_parser(
        "play",
        help="watch a trained policy: a few episodes' returns, and a GIF or MP4 (--video)",
        description="Play the evaluation protocol's episodes of one run's policy (the same seeds: "
        "the returns equal `paper-repro evaluate`'s rows), at one or several disturbance levels. "
        "--video renders episode 0 of each level off-screen, side by side (MUJOCO_GL=egl by "
        "default; osmesa also works).",
    )
    parser.add_argument("run_dir", metavar="RUN_DIR", help="a run folder (paper-repro train)")
    parser.add_argument("--episodes", type=int, default=3, help="episodes per level (default 3)")
    parser.add_argument("--disturbance", default="none", help="as in evaluate (default none)")
    parser.add_argument(
        "--levels", type=float, nargs="+", default=None, help="mass scales k or eps, as evaluate"
    )
    parser.add_argument(
        "--policy",
        default="final",
        choices=["final", "best"],
        help="policy_final (default) or policy_best of the run",
    )
    _add_deterministic_option(parser)
    parser.add_argument("--seed", type=int, default=0, help="evaluation seed (default 0)")
    parser.add_argument("--video", default=None, metavar="FILE", help="write FILE.gif or FILE.mp4")
    parser.add_argument("--size", type=int, default=240, help="pixels per panel side (default 240)")
    parser.add_argument(
        "--video-seconds",
        type=float,
        default=None,
        help="cut the video after this many simulated seconds (default: whole episodes)",
    )
    parser.set_defaults(func=_play)


def _add_dose_parser(subcommands: Subcommands) -> None:
    parser = subcommands.add_parser(
        "dose",
        help="how much each run's CVaR penalty acts on its final policy: RESULTS/dose.csv",
        description="For every finished run of a results folder, the share of steps the "
        "authors' CVaR penalty lowers on fresh epochs of its final actor and critic (0 for runs "
        "without the penalty), with the share held at its cap and its size against the "
        "advantages' spread. Resumable; a row is redone when its run's final policy changed.",
    )
    parser.add_argument("results", metavar="RESULTS", help="a results folder (results/<profile>)")
    parser.add_argument("--epochs", type=int, default=5, help="fresh epochs per run (default 5)")
    parser.add_argument("--no-progress", action="store_true", help="print nothing per run")
    parser.set_defaults(func=_dose)


def _add_figures_parser(subcommands: Subcommands) -> None:
    # --profile, --results and --jobs are also sweep's, but with other defaults and help
    # (figures has a default profile, sweep requires one), so each command declares its own.
    parser = subcommands.add_parser(
        "figures",
        help="sweep a profile, then run the notebooks with papermill, writing figures/",
        description="Sweep the profile (complete runs are skipped), run every notebook and write "
        "its figures, tables and summary. Into the shipped figures/ only without --quick and "
        "--figures-dir; then the README's findings block is rewritten from them.",
    )
    parser.add_argument(
        "--profile",
        default="smoke",
        help="profile whose results the experiment notebooks read: a name in profiles/ or a "
        "path (default smoke; `make figures` passes lite)",
    )
    parser.add_argument(
        "--figures-dir",
        default=None,
        help="where figures go (default: figures/, or build/quick-figures/ with --quick)",
    )
    parser.add_argument(
        "--notebooks-dir",
        default=None,
        help="where the executed notebooks go (default: build/notebooks/ for figures/, else "
        "<figures-dir>/notebooks)",
    )
    parser.add_argument(
        "--quick",
        action="store_true",
        help="small parameters (seconds per notebook); figures say QUICK RUN and go to "
        "build/quick-figures/ unless --figures-dir names a folder",
    )
    parser.add_argument(
        "--only", nargs="*", default=None, help="notebooks or figures to run, by name"
    )
    parser.add_argument(
        "--results", default=None, help="results folder (default results/<profile>)"
    )
    parser.add_argument(
        "--jobs", type=int, default=None, help="parallel sweep jobs (default: cores)"
    )
    parser.add_argument("--no-sweep", action="store_true", help="use the results as they are")
    parser.add_argument(
        "--envs",
        nargs="+",
        default=None,
        help="experiment figures of these tasks only (e.g. Hopper-v5)",
    )
    parser.add_argument(
        "--algos", nargs="+", default=None, help="experiment figures of these algorithms only"
    )
    parser.set_defaults(func=_figures)


def _add_sweep_parser(subcommands: Subcommands) -> None:
    parser = subcommands.add_parser(
        "sweep",
        help="train and evaluate every missing (algorithm, env, seed) of a profile",
        description="Train and evaluate every (algorithm, env, seed) of a profile that is not "
        "done yet: complete runs are skipped, unfinished ones resumed. Exits 1 if a job failed.",
    )
    parser.add_argument(
        "--profile", required=True, help="profiles/<name>.toml (smoke, lite, paper) or a path"
    )
    parser.add_argument(
        "--executor",
        choices=["local", "ray"],
        default="local",
        help="local worker processes (default) or Ray tasks",
    )
    parser.add_argument(
        "--jobs", type=int, default=None, help="tasks at once (default: the number of cores)"
    )
    parser.add_argument(
        "--address", default=None, help="Ray cluster address (default: start a local Ray instance)"
    )
    parser.add_argument(
        "--results",
        default=None,
        help="results folder (default results/<profile>; for a profile given as a path, "
        "results/<name> beside the profile file)",
    )
    parser.add_argument(
        "--dry-run",
        action="store_true",
        help="list the jobs and their state (pending, trained, evaluated, failed) and stop",
    )
    parser.add_argument(
        "--seeds-per-process",
        type=int,
        default=None,
        help="train up to this many seeds of one (algorithm, env, config) in one process "
        "(default: the profile's seeds_per_process, 1)",
    )
    parser.add_argument(
        "--no-progress", action="store_true", help="log lines only, no progress bar"
    )
    _add_tensorboard_option(parser)
    parser.set_defaults(func=_sweep)


def _add_report_parser(subcommands: Subcommands) -> None:
    from paper_repro.notebooks import BUILD
    from paper_repro.report import REPORT

    parser = subcommands.add_parser(
        "report",
        help="the executed notebooks of the last `figures` as a static site (index.html)",
        description="Render the executed notebooks into one HTML page each, with an index of "
        "their headline figures and one-line verdicts. Exits 1 if a notebook has error outputs.",
    )
    parser.add_argument(
        "--notebooks-dir",
        default=str(BUILD),
        help="the executed notebooks (default build/notebooks/, what `make figures` ran)",
    )
    parser.add_argument(
        "--out", default=str(REPORT), help="the report folder (default build/report/)"
    )
    parser.add_argument(
        "--figures-dir",
        default=None,
        help="summaries and figures of notebooks that do not name their figures folder",
    )
    parser.add_argument(
        "--show-inputs", action="store_true", help="show the code cells (hidden by default)"
    )
    parser.add_argument("--no-api", action="store_true", help="leave out the API reference (pdoc)")
    parser.set_defaults(func=_report)


# In this order in `paper-repro --help`.
SUBCOMMAND_PARSERS = (
    _add_train_parser,
    _add_bench_parser,
    _add_evaluate_parser,
    _add_risk_parser,
    _add_play_parser,
    _add_dose_parser,
    _add_figures_parser,
    _add_sweep_parser,
    _add_report_parser,
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="paper-repro", description=__doc__)
    _add_debug_option(parser, after_command=False)
    subcommands = parser.add_subparsers(
        dest="command", required=True, metavar="COMMAND", help="one of the commands below"
    )
    for add_subcommand_parser in SUBCOMMAND_PARSERS:
        add_subcommand_parser(subcommands)
    for command in subcommands.choices.values():  # --debug also after the command's name
        _add_debug_option(command, after_command=True)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run a command. Every error is one line on stderr (what went wrong, the file it concerns
    and what to do), exit code 2; ``--debug`` lets the traceback through instead."""
    import os
    import warnings

    # An env of one's own ("my_tasks:PointOnALine-v0") is imported from the working directory,
    # as `python -m` would find it (the console script's path holds only its bin folder).
    if os.getcwd() not in sys.path and "" not in sys.path:
        sys.path.insert(0, os.getcwd())
    args = build_parser().parse_args(argv)
    if getattr(args, "debug", False):
        return args.func(args)
    where = f"paper-repro {args.command}"

    def one_line(message, category, *rest, **kw) -> str:
        return f"{where}: warning: {message}\n"

    formatwarning, warnings.formatwarning = warnings.formatwarning, one_line
    try:
        return args.func(args)
    except KeyboardInterrupt:
        print(f"{where}: interrupted; run it again to resume", file=sys.stderr)
        return 130
    except OSError as err:
        from paper_repro.io import os_error_hint

        print(f"{where}: error: {err} ({os_error_hint(err)})", file=sys.stderr)
        return 2
    except Exception as err:  # one line, never a traceback (--debug shows it)
        kind = "" if isinstance(err, ValueError | RuntimeError) else f"{type(err).__name__}: "
        print(f"{where}: error: {kind}{err} (--debug shows the traceback)", file=sys.stderr)
        return 2
    finally:
        warnings.formatwarning = formatwarning


if __name__ == "__main__":
    sys.exit(main())
