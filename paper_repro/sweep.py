"""Sweeps: train and evaluate every (algorithm, env, seed) of a profile, locally or with Ray.

``paper-repro sweep --profile smoke`` does what is missing and nothing else: a complete run is not
retrained, an unfinished one is resumed from its checkpoint, an evaluated run is not re-evaluated
(unless the profile's evaluation settings changed). One results folder per profile::

    results/<profile>/
        manifest.json                     every job and its state, rewritten atomically (only
                                          when it changes; no timestamps or absolute paths)
        sweep-log.jsonl                   what each sweep did and when (untracked, appended)
        runs/<algo>/<env>/seed<k>/        run folders (see paper_repro.runfolder), each with
            eval/<disturbance>.<policy>.csv   that run's rows of the profile's grid (its job's)
            eval/risk.<policy>.csv            its risk statistics
            eval/cache/                       evaluate_runs' resumable tables (every row so far)
            eval/done.json                    the evaluation settings it was done with
        eval/<disturbance>.csv            every run's rows for one disturbance (merged)
        risk.csv                          every run's risk statistics (merged)
        .sweep.lock                       held while a sweep runs (one sweep per folder at once)

Everything tracked in a results folder is portable and stable: paths are relative to the
results folder, and volatile facts (when a sweep started, which stages it ran, tracebacks)
go to the untracked ``sweep-log.jsonl``, so a sweep with nothing to do changes no file.

Each job is two tasks, ``train`` then ``eval``, run by :func:`run_task` in a worker: a process of
a local pool (``executor="local"``) or a Ray task with one CPU (``executor="ray"``). Workers only
write inside their own run folder; the sweep process alone writes the manifest and the merged
tables, always atomically, so parallel jobs never write the same file. A failed task is recorded
in the manifest with its error and the others go on.

With Ray on a cluster (``address=...``), every node needs this package installed and the results
folder on a shared file system.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import dataclasses
import functools
import json
import multiprocessing
import os
import signal
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from paper_repro import runfolder
from paper_repro.config import (
    RESUMABLE_DIFFERENCES,
    config_differences,
    config_to_dict,
    current_names,
)
from paper_repro.io import (
    CorruptFile,
    exclusive_lock,
    portable_path,
    read_json,
    read_table,
    remove_stale_tmp,
    write_json_atomic,
    write_table_atomic,
)
from paper_repro.profiles import PROFILES_DIR, Job, Profile, load_profile

STATES = ("pending", "trained", "evaluated", "failed")
LOG_NAME = "sweep-log.jsonl"
EXECUTORS = ("local", "ray")
# Per state on disk, the timings of earlier sweeps that still describe the files there.
# ("trained" keeps eval_seconds too: the tables on disk that a changed evaluation reuses took it.)
_KEPT_TIMINGS = {
    "trained": ("train_seconds", "eval_seconds"),
    "evaluated": ("train_seconds", "eval_seconds"),
}


# -- what a worker runs -------------------------------------------------------------------------
def _limit_threads() -> None:
    """One core per job: BLAS/OpenMP and torch intra-op threads set to 1."""
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    import torch

    torch.set_num_threads(1)


def run_task(task: dict[str, Any]) -> dict[str, Any]:
    """Run one stage of one job (the function every executor calls); returns what it did.

    ``task["stage"]`` is ``"train"`` (train, or resume, the run in ``task["run_dir"]``) or
    ``"eval"`` (evaluate it under every disturbance of the profile, then its risk statistics).
    Only files inside the run folder are written.
    """
    _limit_threads()
    t0 = time.perf_counter()
    if task["stage"] == "train":
        out = _train_stage(task)
    elif task["stage"] == "eval":
        out = _eval_stage(task)
    else:
        raise ValueError(f"unknown stage {task['stage']!r}")
    out["seconds"] = time.perf_counter() - t0
    return out


def _train_stage(task: dict[str, Any]) -> dict[str, Any]:
    """Train (or resume) the task's runs: one run, or a seed group (``task["members"]``: one
    ``{key, seed, run_dir}`` per seed) in this process. Returns per-member outcomes."""
    from paper_repro.train import train_seeds

    members = task["members"]
    dirs = [Path(m["run_dir"]) for m in members]
    resumed = [
        ((d / runfolder.CHECKPOINT).exists() or (d / runfolder.NEXT_CHECKPOINT).exists())
        and not runfolder.is_finished(d)
        for d in dirs
    ]
    results = train_seeds(
        task["algo"],
        task["env_id"],
        [m["seed"] for m in members],
        total_steps=task["total_steps"],
        outs=dirs,
        resume=True,  # only used when an unfinished run's checkpoint is there
        overrides=task["overrides"],
        progress_bar=False,
        stop_after_epochs=task.get("stop_after_epochs"),
        batched_critic=task.get("batched_critic", False),
        tensorboard=task.get("tensorboard", False),
    )
    out = {}
    for m, d, res, was_resumed in zip(members, dirs, results, resumed, strict=True):
        out[m["key"]] = {
            "state": "trained" if runfolder.is_finished(d) else "pending",
            "epochs": len(res.progress),
            "resumed": was_resumed,
            "already_complete": res.already_complete,
            "finished_from_checkpoint": res.finished_from_checkpoint,
            "failed": None if res.failed is None else f"TrainingDiverged: {res.failed}",
            "train_seconds": _training_clock(d),
        }
    return {"members": out}


def _eval_stage(task: dict[str, Any]) -> dict[str, Any]:
    """Make the run's per-run tables (``task["files"]``: :class:`EvalSpec` records) that are
    not current, then record the evaluation done (``eval/done.json``)."""
    from paper_repro.evaluate import EvalSpec

    run_dir = Path(task["run_dir"])
    rebuilt: list[str] = []  # corrupt caches that were started again
    remove_stale_tmp(run_dir / runfolder.EVAL_DIR)  # killed writes of an earlier eval stage
    made = runfolder.eval_record(run_dir).get("files", {})
    hashes, reused = {}, 0
    for spec in map(EvalSpec.from_record, task["files"]):
        hashes[spec.file] = spec.spec_hash()
        if spec.is_current(run_dir, task["env_id"], made):
            reused += 1
            continue
        rows, restarted = spec.make(run_dir, task["results"])
        rebuilt += restarted
        write_table_atomic(run_dir / runfolder.EVAL_DIR / spec.file, rows)
    runfolder.write_eval_record(run_dir, task["fingerprint"], hashes)
    return {"state": "evaluated", "files": len(task["files"]), "reused": reused, "rebuilt": rebuilt}


# -- executors ------------------------------------------------------------------------------------
class _LocalExecutor:
    """Worker processes on this machine (spawned, so each starts clean)."""

    name = "local"

    def __init__(self, workers: int, workers_lock: Path | None = None):
        self.workers = workers
        self._workers_lock = workers_lock
        self._pool: cf.ProcessPoolExecutor | None = None

    def submit(self, task: dict[str, Any]) -> cf.Future:
        if self._pool is None:
            init, args = (
                (_worker_init, (os.getpid(), str(self._workers_lock)))
                if self._workers_lock is not None
                else (_limit_threads, ())
            )
            self._pool = cf.ProcessPoolExecutor(
                max_workers=self.workers,
                mp_context=multiprocessing.get_context("spawn"),
                initializer=init,
                initargs=args,
            )
        return self._pool.submit(run_task, task)

    def worker_died(self) -> None:
        """A worker was killed: the pool is broken; the next submit starts a new one."""
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None

    def abort(self) -> None:
        """Stop now (interrupted): end this pool's worker processes, by their pids."""
        if self._pool is not None:
            for proc in list(getattr(self._pool, "_processes", {}).values()):
                with contextlib.suppress(Exception):
                    proc.terminate()
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None


class _RayExecutor:
    """The same :func:`run_task` as Ray tasks with one CPU each (``max_retries=0``)."""

    name = "ray"

    def __init__(self, address: str | None, workers: int | None):
        import ray

        self._ray = ray
        self._started = False
        if not ray.is_initialized():
            kwargs: dict[str, Any] = {
                "include_dashboard": False,
                "log_to_driver": False,
                "configure_logging": True,
                "logging_level": "warning",
            }
            if address is None:
                kwargs["num_cpus"] = workers or _cores()
            ray.init(address=address, **kwargs)
            self._started = True
        self.workers = workers or max(1, int(ray.cluster_resources().get("CPU", 1)))
        self._remote = ray.remote(num_cpus=1, max_retries=0)(run_task)
        self._refs: list[Any] = []

    def submit(self, task: dict[str, Any]) -> cf.Future:
        ref = self._remote.remote(task)
        self._refs.append(ref)
        return ref.future()

    def worker_died(self) -> None:
        pass  # Ray starts new workers itself

    def abort(self) -> None:
        for ref in self._refs:
            with contextlib.suppress(Exception):
                self._ray.cancel(ref, force=True)
        self.close()

    def close(self) -> None:
        if self._started:
            self._ray.shutdown()
            self._started = False


# -- the sweep ------------------------------------------------------------------------------------
@dataclass
class SweepResult:
    """What a sweep did: the results folder, its final manifest, the failed job ids, and the
    stages this sweep ran per job (``[]``: complete already, skipped)."""

    results: Path
    manifest: dict[str, Any]
    failed: list[str]
    ran: dict[str, list[str]]
    # Jobs the sweep was asked for that are neither done nor failed when it returns, with why
    # (a training stopped early, say); a sweep is only ok when there are none.
    incomplete: dict[str, str] = dataclasses.field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not self.failed and not self.incomplete


def default_results_dir(profile: Profile) -> Path:
    """Where a profile's results go unless a folder is named: ``results/<name>`` for a profile
    of ``profiles/`` (relative to the working directory, the clone when run by ``make``), and
    ``<the profile's folder>/results/<name>`` for a profile given as a path elsewhere."""
    if profile.path.resolve().parent == PROFILES_DIR.resolve():
        return Path("results") / profile.name
    return profile.path.parent / "results" / profile.name


def _eval_files(profile: Profile, job: Job) -> list[dict[str, Any]]:
    """The per-run tables the eval stage writes (:class:`~paper_repro.evaluate.EvalSpec`
    records: JSON, as a task carries them)."""
    from paper_repro.evaluate import EvalSpec

    specs = []
    for e in profile.evaluations:
        for pol in e.policies:
            settings = {
                "disturbance": e.disturbance,
                "levels": e.levels_for(job.env_id),
                "episodes": e.episodes,
                "deterministic": e.deterministic,
                "policy": pol,
                "alpha": e.alpha,
                "seed": e.seed,
            }
            specs.append(EvalSpec("eval", settings))
    if profile.risk is not None:
        for pol in profile.risk.policies:
            settings = {
                "episodes": profile.risk.episodes,
                "policy": pol,
                "deterministic": profile.risk.deterministic,
                "alpha": profile.risk.alpha,
                "seed": profile.risk.seed,
            }
            specs.append(EvalSpec("risk", settings))
    return [s.as_record() for s in specs]


def _training_clock(run_dir: Path) -> float | None:
    """A run's training wall time in seconds over all its sittings: the last ``time`` of its
    ``progress.csv``, whose clock a resume carries over from the checkpoint. The runs of a seed
    group share one clock, so each gets its share (``meta.json``'s ``seeds_in_process``).
    None without a readable progress file."""

    try:
        rows = runfolder.read_progress(run_dir / runfolder.PROGRESS)
        sharing = runfolder.seeds_sharing_clock(run_dir)
    except (OSError, ValueError):
        return None
    last = rows[-1].get("time") if rows else None
    if last is None:
        return None
    return round(float(last) / sharing, 2)


def _state_on_disk(run_dir: Path, fingerprint: str, needs_eval: bool) -> str:
    if not runfolder.is_finished(run_dir):
        return "pending"
    if not needs_eval or runfolder.eval_record(run_dir).get("fingerprint") == fingerprint:
        return "evaluated"
    return "trained"


def _swept_by(folder: Path) -> Profile:
    """The profile that swept a results folder (its manifest's ``profile_path``), read once per
    version of that manifest and profile file."""
    path = Path(os.path.normpath(folder / runfolder.read_manifest(folder)["profile_path"]))
    return _load_profile_cached(path.resolve(), path.stat().st_mtime_ns)


@functools.lru_cache(maxsize=16)
def _load_profile_cached(path: Path, mtime_ns: int) -> Profile:
    return load_profile(path)


def job_fingerprint(prof: Profile, job: Job, results: Path) -> str:
    """The evaluation fingerprint a job's run must carry to count as evaluated: the profile's;
    for a referenced run, also that of the profile that swept its folder (its manifest's
    ``profile_path``) when that profile evaluates the run's env exactly as this one does
    (:meth:`Profile.eval_settings`): a profile may read runs of two studies whose grids differ
    on envs it does not take from them."""
    own = prof.eval_fingerprint()
    if job.reference is None:
        return own
    try:
        other = _swept_by(Path(os.path.normpath(results / job.reference)))
        same = other.eval_settings(job.env_id) == prof.eval_settings(job.env_id)
    except (OSError, ValueError, KeyError, TypeError):
        return own  # no profile to ask: the run must carry this profile's fingerprint
    recorded = runfolder.eval_record(job.run_dir(results)).get("fingerprint")
    return other.eval_fingerprint() if same and recorded != own else own


def _group_signature(job: Job) -> str:
    """Jobs that may train in one seed group: the same label, algorithm, env, budget and config."""
    return json.dumps(
        [job.label, job.algo, job.env_id, job.total_steps, job.overrides],
        sort_keys=True,
        default=str,
    )


def _check_reference(entry: dict[str, Any], job: Job, run_dir: Path, prof: Profile) -> None:
    """A referenced run is only read: it must be finished, evaluated with this profile's
    settings and trained for its total_steps; otherwise its entry is failed, saying why."""
    where = f"referenced run {entry['run_dir']}"
    if not (run_dir / runfolder.CONFIG).exists():
        problem = f"{where} does not exist; sweep its profile first"
    elif entry["state"] == "pending":
        problem = f"{where} is not finished; sweep its profile first"
    elif entry["state"] == "trained":
        problem = (
            f"{where} was not evaluated with this profile's evaluation settings (fingerprint "
            f"{prof.eval_fingerprint()}) or by a profile that evaluates {job.env_id} as this one"
            " does; make the [evaluate] and [risk] tables equal to its profile's for that env,"
            " or evaluate it there"
        )
    else:
        cfg = read_json(run_dir / runfolder.CONFIG)
        entry["algo"] = cfg.get("algo", entry["algo"])
        problem = None
        if int(cfg.get("total_steps", -1)) != prof.total_steps:
            problem = (
                f"{where} was trained for {cfg.get('total_steps')} steps, this profile's runs "
                f"for {prof.total_steps}: not comparable"
            )
    if problem:
        entry["state"], entry["error"] = "failed", problem


def _check_own_config(entry: dict[str, Any], job: Job, run_dir: Path) -> bool:
    """Fail a finished run of the profile's own whose config is not its job's (it is left on
    disk, neither evaluated nor trained over); whether it failed."""
    if entry["state"] not in ("trained", "evaluated"):
        return False  # an unfinished run resumes only with its own config (train refuses)
    problem = config_drift(job, run_dir, f"run {entry['run_dir']}")
    if problem:
        entry["state"], entry["error"] = "failed", problem
    return problem is not None


def config_drift(job: Job, run_dir: Path, where: str) -> str | None:
    """Why the run in ``run_dir`` (named ``where`` in the message) is not the run ``job``
    trains: its ``config.json`` differs from :meth:`Job.config` beyond bookkeeping fields. None
    when it is that run. A finished run of a profile's own counts as its job's only then: a
    profile edited after its runs must not be credited with runs trained under its old
    settings. (A referenced run is its own study's: that study's sweep checks it.)"""
    try:
        stored = current_names(read_json(run_dir / runfolder.CONFIG))
    except (OSError, ValueError):
        return None  # a damaged file is named by the check of finished runs (_damaged_run)
    cfg = job.config()
    fields = config_differences(stored, cfg, ignore=RESUMABLE_DIFFERENCES)
    if not fields:
        return None
    new = config_to_dict(cfg)
    shown = "; ".join(f"{k}: {stored.get(k)!r} in the run, {new.get(k)!r} now" for k in fields[:6])
    more = f"; and {len(fields) - 6} more" if len(fields) > 6 else ""
    return (
        f"{where} was trained with another config than the profile now gives {job.key} "
        f"({shown}{more}). Restore the profile's settings, or move the run folder away to "
        "train it again"
    )


def _incomplete_reason(entry: dict[str, Any], job: Job, results: Path) -> str:
    """Why a job the sweep was asked for is not done (it is not failed either)."""
    if entry["state"] == "trained":
        return "trained but not evaluated" + (f" ({entry['error']})" if entry.get("error") else "")
    run = job.run_dir(results)
    try:
        progress = run / runfolder.PROGRESS
        epochs = len(runfolder.read_progress(progress)) if progress.exists() else 0
    except ValueError:
        epochs = 0
    return (
        f"training stopped after {epochs} epochs, before its last (no done.json); "
        "run the sweep again to resume it"
    )


def unfinished_jobs(
    results: str | Path,
    envs: list[str] | None = None,
    algos: list[str] | None = None,
) -> dict[str, str]:
    """``{job id: state and error}`` of the jobs of ``results``' manifest that are not
    evaluated (restricted to ``envs`` and algorithm labels ``algos`` if given); a results
    folder without a readable manifest gives one entry saying so."""
    path = Path(results) / runfolder.MANIFEST
    if not path.is_file():
        return {str(path): "no manifest: run the sweep of this profile"}
    jobs = runfolder.read_manifest(results).get("jobs", [])
    out = {}
    for j in jobs:
        label = j.get("variant") or j.get("algo")
        if (envs and j.get("env_id") not in envs) or (algos and label not in algos):
            continue
        if j.get("state") != "evaluated":
            out[j["id"]] = j.get("state", "?") + (f": {j['error']}" if j.get("error") else "")
    return out


def _error_text(err: BaseException) -> str:
    """The error's own type and message (Ray wraps task errors; unwrap them)."""
    cause = getattr(err, "cause", None)
    if isinstance(cause, BaseException):
        err = cause
    died = isinstance(err, BrokenProcessPool) or type(err).__name__ in RAY_WORKER_DIED
    if died:
        return (
            "the worker process died (killed, or out of memory) while running this job; "
            "run the sweep again to resume it"
        )
    return f"{type(err).__name__}: {err}"


def _damaged_run(run_dir: Path) -> str | None:
    """One line naming the damaged or missing file of a finished run, or None if sound
    (:func:`paper_repro.runfolder.check_finished_run`)."""

    try:
        runfolder.check_finished_run(run_dir)
    except (CorruptFile, FileNotFoundError, ValueError) as err:
        return str(err)
    return None


# Ray's errors for a task whose worker process died (ray.exceptions; named, so that this module
# needs no Ray to import).
RAY_WORKER_DIED = ("WorkerCrashedError", "NodeDiedError", "LocalRayletDiedError")


WORKERS_LOCK = ".sweep-workers.lock"  # held (shared) by every live worker of a sweep


@contextlib.contextmanager
def _results_lock(results: Path):
    """Hold ``results/.sweep.lock`` (released when the process ends, however it ends), and
    make sure no worker of an earlier sweep of this folder still runs: a hard-killed sweep's
    workers notice their parent is gone and exit within seconds, and until then they hold
    ``.sweep-workers.lock``, so a new sweep never trains beside them."""
    with exclusive_lock(results / ".sweep.lock", "another sweep"):
        # Free once no worker holds it shared; they exit within a second of their parent.
        with exclusive_lock(
            results / WORKERS_LOCK,
            "another sweep (worker processes of an earlier sweep whose parent was killed; they "
            "exit by themselves, or end them)",
            results,
            wait=15.0,
        ):
            pass
        yield


def _watch_parent(parent: int, workers_lock: str) -> None:
    """In a worker: hold the shared workers lock, and exit as soon as the sweep process that
    started it is gone (killed with SIGKILL, say), instead of training on as an orphan."""
    import fcntl

    fh = open(workers_lock, "a+")  # noqa: SIM115 - held for the worker's whole life
    fcntl.flock(fh, fcntl.LOCK_SH)
    _watch_parent.lock = fh  # type: ignore[attr-defined]

    def poll() -> None:
        while True:
            if os.getppid() != parent:
                os._exit(1)
            time.sleep(0.5)

    threading.Thread(target=poll, name="watch-parent", daemon=True).start()


def _worker_init(parent: int, workers_lock: str) -> None:
    _limit_threads()
    _watch_parent(parent, workers_lock)


@contextlib.contextmanager
def _sigterm_as_exit():
    """SIGTERM raises SystemExit in the sweep process, so workers are stopped and the manifest
    written on the way out (only possible from the main thread)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        raise SystemExit(128 + signum)

    old = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def _merged_path(results: Path, f: dict[str, Any]) -> Path:
    """The merged table a per-run table ``f`` (of :func:`_eval_files`) goes into."""
    if f["kind"] == "eval":
        return results / "eval" / f"{f['spec']['disturbance']}.csv"
    return results / "risk.csv"


def _per_run_tables(results: Path, profile: Profile, job: Job) -> list[tuple[Path, Any, Path]]:
    """``(merged table, table, file)`` for each per-run table of an evaluated ``job``, each
    validated (``evaluate.read_eval_table`` and its number of rows). Raises
    :class:`~paper_repro.io.CorruptFile` for the first one that is missing, cut, malformed or
    of an earlier version: the sweep evaluates that job again."""
    from paper_repro.evaluate import EvalSpec, read_eval_table

    redo = "the sweep evaluates the run again"
    ev_dir = job.run_dir(results) / runfolder.EVAL_DIR
    frames = []
    for f in _eval_files(profile, job):
        path = ev_dir / f["file"]
        if not path.is_file():
            raise CorruptFile(path, "missing", redo)
        try:
            table = read_eval_table(path, f["kind"])
        except CorruptFile as err:
            raise CorruptFile(err.path, err.problem, redo) from None
        want = EvalSpec.from_record(f).expected_rows(job.env_id)
        if len(table) != want:
            raise CorruptFile(path, f"{len(table)} rows for {want}", redo)
        frames.append((_merged_path(results, f), table, path))
    return frames


def _merge_tables(
    results: Path, profile: Profile, jobs: list[Job], states: dict[str, str]
) -> dict[str, str]:
    """Concatenate the per-run tables of evaluated jobs into eval/<disturbance>.csv and risk.csv.

    ``run_dir`` is the run's folder relative to the results folder (a per-run table lives in
    ``<run>/eval/``, so that is known whatever the table says), so a results folder can be
    moved; ``algo`` is the run's label (a variant's name, or the algorithm). Referenced runs
    (another folder's) are merged like the profile's own. Rows are copied exactly (floats parsed
    so that they round-trip) and a merged table whose content is unchanged is not rewritten.

    Every per-run table is validated first (``evaluate.read_eval_table``, and its number of
    rows): a missing, cut or malformed one is left out of every merged table, and its job is
    returned, ``{job id: what is wrong}``, to be evaluated again.
    """
    import pandas as pd

    groups: dict[Path, list[tuple[pd.DataFrame, Path, Job]]] = {}
    bad: dict[str, str] = {}
    for j in (j for j in jobs if states[j.key] == "evaluated"):
        try:
            frames = _per_run_tables(results, profile, j)
        except CorruptFile as err:
            bad[j.key] = str(err)
            continue
        for target, table, path in frames:
            groups.setdefault(target, []).append((table, path, j))
    for target, tables in groups.items():
        out = []
        for f, p, job in tables:
            if not len(f.columns):
                continue
            if "run_dir" in f.columns:
                f["run_dir"] = portable_path(p.parent.parent, results)
            if "algo" in f.columns:
                f["algo"] = job.label  # a variant's rows carry its name, not its algorithm's
            out.append(f)
        if not out:
            continue
        write_table_atomic(target, pd.concat(out, ignore_index=True))
    return bad


def _timings_from_log(results: Path) -> dict[str, dict[str, float]]:
    """``{job id: {"train_seconds": s, "eval_seconds": s}}`` from the last successful train and
    eval event of each job in ``results``' sweep log (the manifest's timing fields)."""
    out: dict[str, dict[str, float]] = {}
    try:
        events = sweep_log(results, last=False)
    except (OSError, ValueError):
        return out
    done = {"train": "trained", "eval": "evaluated"}
    for ev in events:
        stage = ev.get("event")
        if stage in done and ev.get("state") == done[stage] and "seconds" in ev:
            total = ev.get("seconds_total", ev["seconds"])
            out.setdefault(str(ev.get("id")), {})[f"{stage}_seconds"] = total
    return out


def sweep_log(results: str | Path, last: bool = True) -> list[dict[str, Any]]:
    """The events of ``<results>/sweep-log.jsonl`` (only the last sweep's, by default).

    Each is a dict with ``time`` and ``event`` (``start``, ``train``, ``eval``, ``failed``,
    ``interrupted``, ``finished``); a ``train`` event has ``epochs``, ``resumed`` and ``state``.
    """
    path = Path(results) / LOG_NAME
    if not path.exists():
        return []
    events = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    if last:
        starts = [i for i, e in enumerate(events) if e["event"] == "start"]
        events = events[starts[-1] :] if starts else events
    return events


def stages_run(results: str | Path) -> dict[str, list[str]]:
    """Job id -> the stages the last sweep ran for it (from the log; missing: none ran)."""
    out: dict[str, list[str]] = {}
    for e in sweep_log(results):
        if e["event"] in ("train", "eval", "failed"):
            out.setdefault(e["id"], []).append(e.get("stage", e["event"]))
    return out


def make_portable(results: str | Path) -> list[Path]:
    """Rewrite a results folder made by an older version so that it holds no absolute path
    and no clock time.

    Older versions wrote each run's absolute folder into the ``run_dir`` column of its
    evaluation tables, and clock times into ``eval/done.json``, the run's ``done.json``
    (``finished``) and ``meta.json`` (``started``). This rewrites that column as the run's
    folder relative to ``results`` (a table in ``<run>/eval/`` or ``<run>/eval/cache/`` belongs
    to ``<run>``) and drops the times; every other byte of every row stays as it is. The merged
    tables and the manifest are rebuilt by the next sweep. Returns the files it changed.
    """
    results = Path(results)
    changed = []
    for table in sorted(results.glob("runs/**/eval/*.csv")) + sorted(
        results.glob("runs/**/eval/cache/*.csv")
    ):
        run = table.parent.parent if table.parent.name == "eval" else table.parent.parent.parent
        df = read_table(table)
        if "run_dir" not in df.columns:
            continue
        before = table.read_bytes()
        df["run_dir"] = portable_path(run, results)
        write_table_atomic(table, df)
        if table.read_bytes() != before:
            changed.append(table)
    # Clock times: when a training or its evaluation finished (runs/**/done.json matches both
    # done.json files), when a training started. The durations stay, in progress.csv and the
    # manifest; the times are in the sweep log.
    for name, key in ((runfolder.DONE, "finished"), (runfolder.META, "started")):
        for marker in sorted(results.glob(f"runs/**/{name}")):
            d = read_json(marker)
            if key in d:
                d.pop(key)
                write_json_atomic(marker, d)
                changed.append(marker)
    return changed


def stamp_identity(results: str | Path) -> list[Path]:
    """Give the tables of a results folder made before rows carried what they were computed
    from (:data:`paper_repro.evaluate.IDENTITY_COLUMNS`) those columns, from the config and
    policy files each row's run folder holds now; every other value stays as it is. Only for
    tables known to match their folders (the shipped results, or a study's runs copied in from
    the checkout that made them); a sweep never calls it. Returns the files it changed."""
    from paper_repro.evaluate import IDENTITY_COLUMNS, run_identity

    results = Path(results)
    changed = []
    tables = _tables_of(results)
    known: dict[tuple[str, str], dict[str, Any]] = {}
    for table in tables:
        df = read_table(table)
        if "run_dir" not in df.columns or set(IDENTITY_COLUMNS) <= set(df.columns):
            continue
        idents = []
        for run_dir, policy in zip(df["run_dir"], df["policy"], strict=True):
            key = (str(run_dir), str(policy))
            if key not in known:
                known[key] = run_identity(results / str(run_dir), str(policy))
            idents.append(known[key])
        for c in IDENTITY_COLUMNS:
            df[c] = [i[c] for i in idents]
        write_table_atomic(table, df)
        changed.append(table)
    return changed


def _tables_of(results: Path) -> list[Path]:
    """Every evaluation and risk table of a results folder: per run, cached, merged."""
    return (
        sorted(results.glob("runs/**/eval/*.csv"))
        + sorted(results.glob("runs/**/eval/cache/*.csv"))
        + sorted(results.glob("eval/*.csv"))
        + ([results / "risk.csv"] if (results / "risk.csv").is_file() else [])
    )


def strip_identity(results: str | Path) -> list[Path]:
    """Undo :func:`stamp_identity`: drop the identity columns from every table of ``results``,
    every other value staying as it is. For a frozen checkout of a study older than those
    columns, which counts a stamped table as not evaluated: seeding its results folder from
    main's copy of the study's runs (then this) lets its sweep go on where the study stands
    instead of evaluating the finished runs again. Returns the files it changed."""
    from paper_repro.evaluate import IDENTITY_COLUMNS

    changed = []
    for table in _tables_of(Path(results)):
        df = read_table(table)
        if set(IDENTITY_COLUMNS) <= set(df.columns):
            write_table_atomic(table, df.drop(columns=list(IDENTITY_COLUMNS)))
            changed.append(table)
    return changed


# What a study's run folder holds that is not copied out of the checkout that made it: the
# resume state (gitignored, megabytes per run), caches, locks and half-written files.
NOT_COPIED = ("checkpoint*.safetensors", "cache", ".*.lock", ".*.tmp", "sweep-log.jsonl")


def copy_study_runs(src: str | Path, dst: str | Path) -> list[str]:
    """Bring a study's finished runs from the results folder of the (frozen) checkout that
    trained them, ``src``, into ``dst`` (main's ``results/<profile>``).

    Copies every run folder that is trained and evaluated in ``src`` and absent from ``dst``
    (without :data:`NOT_COPIED`), then ``src``'s merged tables (``eval/``, ``risk.csv``) and
    manifest, then makes ``dst`` portable and stamps its tables (:func:`make_portable`,
    :func:`stamp_identity`). A run already in ``dst`` is left as it is, unless ``src``
    evaluated it again (its ``eval/done.json`` differs, for instance a new evaluation
    fingerprint): then its ``eval/`` folder is brought over. Returns the copied or refreshed
    runs' folders relative to ``dst``."""
    import shutil

    src, dst = Path(src), Path(dst)
    if not (src / runfolder.MANIFEST).is_file():
        raise FileNotFoundError(f"{src}: no {runfolder.MANIFEST}, so not a swept results folder")
    copied = []
    for done in sorted(src.glob(f"runs/*/*/seed*/eval/{runfolder.DONE}")):
        run = done.parent.parent
        rel = portable_path(run, src)
        if not (run / runfolder.DONE).is_file():
            continue
        ignore = shutil.ignore_patterns(*NOT_COPIED)
        theirs = dst / rel / "eval" / runfolder.DONE
        if not (dst / rel).exists():
            shutil.copytree(run, dst / rel, ignore=ignore)
            copied.append(rel)
        elif not theirs.is_file() or read_json(done) != read_json(theirs):
            # Evaluated again (the eval tables may be unchanged: their hashes say so).
            shutil.copytree(done.parent, theirs.parent, ignore=ignore, dirs_exist_ok=True)
            copied.append(rel)
    for table in [*sorted(src.glob("eval/*.csv")), src / "risk.csv", src / runfolder.MANIFEST]:
        if table.is_file():
            (dst / portable_path(table, src)).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(table, dst / portable_path(table, src))
    make_portable(dst)
    stamp_identity(dst)
    return copied


def sweep_plan(
    profile: str | Path | Profile, results: str | Path | None = None
) -> tuple[Path, list[dict[str, Any]]]:
    """What :func:`sweep` would do, without doing or writing anything: the results folder and
    one entry per job (``id``, ``state``, ``on_disk``, ``run_dir``, ``reference``, ``error``).

    ``state`` is what the run folder says (pending, trained or evaluated, as the sweep sees
    it), or ``failed`` where the manifest records a failure the folder does not contradict
    (the run is not evaluated); a referenced run that is missing, unfinished or evaluated
    otherwise is failed with the reason. ``on_disk`` is the folder's own state, which decides
    what a sweep does: it trains the jobs pending on disk and evaluates the trained ones
    (failed ones are tried again); referenced runs are only read.
    """
    prof = profile if isinstance(profile, Profile) else load_profile(profile)
    results = Path(results if results is not None else default_results_dir(prof))
    needs_eval = bool(prof.evaluations) or prof.risk is not None
    try:
        recorded = {e["id"]: e for e in runfolder.read_manifest(results).get("jobs", [])}
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        recorded = {}
    plan = []
    for j in prof.jobs() + prof.reference_jobs():
        run_dir = j.run_dir(results)
        entry = {
            "id": j.key,
            "algo": j.algo,
            "run_dir": portable_path(run_dir, results),
            "state": _state_on_disk(run_dir, job_fingerprint(prof, j, results), needs_eval),
            "reference": bool(j.reference),
            "error": None,
        }
        if entry["state"] == "evaluated" and needs_eval:
            try:
                _per_run_tables(results, prof, j)
            except CorruptFile as err:  # the sweep evaluates it again (see _merge_tables)
                entry["state"], entry["error"] = "trained", str(err)
        entry["on_disk"] = entry["state"]
        if j.reference:
            _check_reference(entry, j, run_dir, prof)
        elif (
            not _check_own_config(entry, j, run_dir)
            and recorded.get(j.key, {}).get("state") == "failed"
            and entry["state"] != "evaluated"
        ):
            entry["state"], entry["error"] = "failed", recorded[j.key].get("error")
        plan.append(entry)
    return results, plan


def sweep(
    profile: str | Path | Profile,
    executor: str = "local",
    jobs: int | None = None,
    address: str | None = None,
    results: str | Path | None = None,
    progress: bool = True,
    stop_after_epochs: int | None = None,
    log: Callable[[str], None] | None = None,
    seeds_per_process: int | None = None,
    tensorboard: bool = False,
) -> SweepResult:
    """Train and evaluate every missing (algorithm, env, seed) of ``profile``.

    Args:
        profile: a name (``profiles/<name>.toml``), a path, or a loaded :class:`Profile`.
        executor: ``"local"`` (worker processes here) or ``"ray"`` (Ray tasks, 1 CPU each).
        jobs: tasks run at once (default: the cores of this machine; on a Ray cluster, its CPUs).
        address: Ray cluster address (``ray.init(address=...)``); None starts a local instance.
        results: the results folder (default: :func:`default_results_dir`).
        progress: show a progress bar over the tasks and a line per finished task.
        stop_after_epochs: stop each training after this many epochs (as if killed; for tests).
        log: where the per-task lines go (default: printed above the progress bar).
        seeds_per_process: train up to this many seeds of one (algorithm or variant, env,
            config) in one process, a seed group (``paper_repro.train.train_seeds``); default
            the profile's ``seeds_per_process`` (1: every run in its own task).
        tensorboard: log the runs trained now to TensorBoard, each in ``<run>/tensorboard``
            (:mod:`paper_repro.tblog`); ``tensorboard --logdir <results>/runs`` shows them all.

    Returns:
        A :class:`SweepResult`; ``failed`` lists the jobs whose train or eval task raised.
        What the sweep did, with times, is appended to ``<results>/sweep-log.jsonl``.
    """
    prof = profile if isinstance(profile, Profile) else load_profile(profile)
    if executor not in EXECUTORS:
        raise ValueError(f"unknown executor {executor!r}; allowed: {', '.join(EXECUTORS)}")
    if jobs is not None and jobs < 1:
        raise ValueError(f"jobs must be >= 1; got {jobs}")
    if address is not None and executor != "ray":
        raise ValueError("address is for the ray executor (use --executor ray)")
    if seeds_per_process is not None and seeds_per_process < 1:
        raise ValueError(f"seeds_per_process must be >= 1; got {seeds_per_process}")
    if tensorboard:
        from paper_repro.tblog import check_available

        check_available()
    results = Path(results if results is not None else default_results_dir(prof)).resolve()
    results.mkdir(parents=True, exist_ok=True)
    with _results_lock(results), _sigterm_as_exit():
        return _run_sweep(
            prof,
            executor,
            jobs,
            address,
            results,
            progress,
            stop_after_epochs,
            log,
            seeds_per_process,
            tensorboard,
        )


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def _run_sweep(
    prof: Profile,
    executor: str,
    jobs: int | None,
    address: str | None,
    results: Path,
    progress: bool,
    stop_after_epochs: int | None,
    log: Callable[[str], None] | None,
    seeds_per_process: int | None = None,
    tensorboard: bool = False,
) -> SweepResult:
    group_size = seeds_per_process or prof.seeds_per_process
    state = _Sweep(prof, results, progress, log, stop_after_epochs, tensorboard, group_size)
    state.start(executor)
    state.schedule(executor, jobs, address)
    return state.finish()


class _Sweep:
    """One sweep of a profile: the manifest's entries and the queues of tasks (the state), the
    stages that fill them (:meth:`start`, :meth:`schedule`, :meth:`finish`), and the bookkeeping
    every stage shares (the manifest, the untracked log, the merged tables, the progress bar).

    Only stable facts go into the (tracked) manifest; the rest goes to the untracked log.
    """

    def __init__(
        self,
        prof: Profile,
        results: Path,
        progress: bool,
        log: Callable[[str], None] | None,
        stop_after_epochs: int | None,
        tensorboard: bool,
        group_size: int,
    ) -> None:
        self.prof, self.results = prof, results
        self.own_jobs, self.reference_jobs = prof.jobs(), prof.reference_jobs()
        self.by_key = {j.key: j for j in self.own_jobs + self.reference_jobs}
        self.fingerprint = prof.eval_fingerprint()
        self.needs_eval = bool(prof.evaluations) or prof.risk is not None
        self.manifest_path = results / runfolder.MANIFEST
        self.log_path = results / LOG_NAME
        self.stop_after_epochs, self.tensorboard = stop_after_epochs, tensorboard
        self.group_size = group_size  # seeds trained in one process
        self.progress, self.log = progress, log
        self.say = log or (print if progress else (lambda s: None))
        self.bar: Any = None
        self.entries = self._entries_on_disk()
        self.states = {k: e["state"] for k, e in self.entries.items()}
        self.ran: dict[str, list[str]] = {k: [] for k in self.entries}  # stages run, per job
        self.manifest: dict[str, Any] = {
            "profile": prof.name,
            "profile_path": portable_path(prof.path, results),
            "eval_fingerprint": self.fingerprint,
            "counts": {},
            "jobs": list(self.entries.values()),
        }
        self.train_queue: deque[str] = deque()
        self.eval_queue: deque[str] = deque()

    # -- the state --------------------------------------------------------------------------
    def _entries_on_disk(self) -> dict[str, dict[str, Any]]:
        """Every job's entry, its state read from its run folder. Timings of stages run by
        earlier sweeps stay while their output does; a manifest that was lost or rebuilt
        elsewhere gets them back from the sweep log."""
        try:
            earlier = {e["id"]: e for e in read_json(self.manifest_path).get("jobs", [])}
        except (OSError, ValueError, KeyError, TypeError):
            earlier = {}
        logged = _timings_from_log(self.results)
        entries: dict[str, dict[str, Any]] = {}
        for j in self.own_jobs + self.reference_jobs:
            run_dir = j.run_dir(self.results)
            e = entries[j.key] = {
                "id": j.key,
                "algo": j.algo,
                **({"variant": j.name} if j.name else {}),
                **({"reference": True} if j.reference else {}),
                "env_id": j.env_id,
                "seed": j.seed,
                "run_dir": portable_path(run_dir, self.results),
                "state": _state_on_disk(
                    run_dir, job_fingerprint(self.prof, j, self.results), self.needs_eval
                ),
                "error": None,
            }
            if j.reference:
                _check_reference(e, j, run_dir, self.prof)
                continue
            if _check_own_config(e, j, run_dir):
                self.say(f"FAILED check {j.key}: {e['error']}")
            before = {**logged.get(j.key, {}), **earlier.get(j.key, {})}
            for k in _KEPT_TIMINGS.get(e["state"], ()):
                if k in before:
                    e[k] = before[k]
            if e["state"] in _KEPT_TIMINGS and (clock := _training_clock(run_dir)) is not None:
                e["train_seconds"] = clock  # not a sitting's time, all of them
        return entries

    def log_event(self, event: str, **fields: Any) -> None:
        line = {"time": time.strftime("%Y-%m-%dT%H:%M:%S"), "event": event, **fields}
        with open(self.log_path, "a") as fh:
            fh.write(json.dumps(line, sort_keys=True, default=str) + "\n")

    def save_manifest(self) -> None:
        for k, e in self.entries.items():
            self.states[k] = e["state"]
        entries = self.entries.values()
        self.manifest["counts"] = {s: sum(e["state"] == s for e in entries) for s in STATES}
        write_json_atomic(self.manifest_path, self.manifest)  # untouched when nothing changed

    def merge(self) -> None:
        """The merged tables; a job whose per-run tables are cut or malformed is left out of
        them and evaluated again (a referenced job, only read here, fails instead)."""
        jobs = self.own_jobs + self.reference_jobs
        for key, why in _merge_tables(self.results, self.prof, jobs, self.states).items():
            e = self.entries[key]
            if e.get("reference") or "eval" in self.ran.get(key, []):
                e["state"], e["error"] = "failed", why
            else:
                e["state"], e["error"] = "trained", why
                self.eval_queue.append(key)
            self.states[key] = e["state"]
            self.log_event("corrupt", id=key, error=why)
            self.say(f"{key}: {why}")

    # -- stage 1: what is to do --------------------------------------------------------------
    def start(self, executor: str) -> None:
        # Killed writes of an earlier sweep process (run folders are cleaned by their writers).
        for folder in (self.results, self.results / runfolder.EVAL_DIR):
            remove_stale_tmp(folder)
        self.train_queue = deque(k for k, e in self.entries.items() if e["state"] == "pending")
        self.eval_queue = deque(k for k, e in self.entries.items() if e["state"] == "trained")
        self.merge()
        n_train, n_eval = len(self.train_queue), len(self.eval_queue)
        self.save_manifest()
        if self.progress:
            from tqdm.auto import tqdm

            n_tasks = 2 * n_train + n_eval if self.needs_eval else n_train
            self.bar = tqdm(total=n_tasks, unit="task", desc=f"sweep {self.prof.name}")
        self.say = self.log or (self.bar.write if self.bar is not None else (lambda s: None))
        n_jobs = len(self.own_jobs)
        skipped = n_jobs - n_train - n_eval
        self.log_event("start", profile=self.prof.name, executor=executor, jobs=n_jobs,
                       complete=skipped, to_train=n_train, to_evaluate=n_eval)  # fmt: skip
        self.say(
            f"sweep {self.prof.name}: {n_jobs} jobs, {skipped} complete, {n_train} to "
            f"train, {n_eval} to evaluate; results in {self.results}"
        )

    # -- stage 2: the tasks, as workers free up -----------------------------------------------
    def schedule(self, executor: str, jobs: int | None, address: str | None) -> None:
        ex: _LocalExecutor | _RayExecutor | None = None
        running: dict[cf.Future, tuple[list[str], str]] = {}
        try:
            if self.train_queue or self.eval_queue:
                if executor == "ray":
                    ex = _RayExecutor(address, jobs)
                else:
                    ex = _LocalExecutor(jobs or _cores(), self.results / WORKERS_LOCK)
            while self.train_queue or self.eval_queue or running:
                while ex is not None and len(running) < ex.workers and self._queued():
                    keys, stage = self._next_task()
                    task = self._task_for([self.by_key[k] for k in keys], stage)
                    running[ex.submit(task)] = (keys, stage)
                finished, _ = cf.wait(running, return_when=cf.FIRST_COMPLETED)
                broken = False
                for fut in finished:
                    keys, stage = running.pop(fut)
                    broken |= self._collect(fut, keys, stage)
                self._after_tasks(ex if broken else None)
        except BaseException:
            # Interrupted (Ctrl-C, SIGTERM) or a bug in the sweep itself: stop the workers and
            # record where things stand; the next sweep resumes from the checkpoints.
            if ex is not None:
                ex.abort()
                ex = None
            self.save_manifest()
            self.log_event("interrupted")
            self.say(
                f"sweep {self.prof.name}: interrupted; run it again to resume "
                f"(manifest {self.manifest_path})"
            )
            raise
        finally:
            if self.bar is not None:
                self.bar.close()
            if ex is not None:
                ex.close()

    def _queued(self) -> bool:
        return bool(self.eval_queue or self.train_queue)

    def _next_task(self) -> tuple[list[str], str]:
        """Evaluations first (finished jobs reach the merged tables early), then the next
        pending job with up to group_size - 1 more of the same (label, env, config), in
        profile order: they train as one seed group."""
        if self.eval_queue:
            return [self.eval_queue.popleft()], "eval"
        first = self.train_queue.popleft()
        group, sig = [first], _group_signature(self.by_key[first])
        for k in list(self.train_queue):
            if len(group) >= self.group_size:
                break
            if _group_signature(self.by_key[k]) == sig:
                self.train_queue.remove(k)
                group.append(k)
        return group, "train"

    def _task_for(self, group: list[Job], stage: str) -> dict[str, Any]:
        job, results = group[0], self.results
        t = {
            "stage": stage,
            "algo": job.algo,
            "env_id": job.env_id,
            "seed": job.seed,
            "run_dir": str(job.run_dir(results)),
            "results": str(results),
        }
        if stage == "train":
            t.update(
                members=[
                    {"key": j.key, "seed": j.seed, "run_dir": str(j.run_dir(results))}
                    for j in group
                ],
                total_steps=job.total_steps,
                overrides=job.overrides,
                stop_after_epochs=self.stop_after_epochs,
                batched_critic=self.prof.batched_critic,
                tensorboard=self.tensorboard,
            )
        else:
            t.update(files=_eval_files(self.prof, job), fingerprint=self.fingerprint)
        return t

    def _collect(self, fut: cf.Future, keys: list[str], stage: str) -> bool:
        """Record a finished task's outcome for each of its jobs; whether its worker died."""
        try:
            result, error = fut.result(), None
        except Exception as err:  # recorded; the other jobs go on
            result, error = None, err
        if error is None and stage == "train":
            per_key = result["members"]
        else:
            per_key = {k: (result if error is None else None) for k in keys}
        for key in keys:
            out = per_key[key]
            self.ran[key].append(stage)
            if error is not None or out.get("failed"):
                self._failed(key, stage, error, out)
            else:
                # A group's wall time is shared by its runs.
                out = {**out, "seconds": result["seconds"] / len(keys)}
                self._record_stage(key, stage, out)
                if stage == "train":
                    self._trained(key, out, len(keys), result["seconds"])
                else:
                    self._evaluated(key, out)
                if self.bar is not None:
                    self.bar.update(1)
        return isinstance(error, BrokenProcessPool)

    def _failed(self, key: str, stage: str, error: BaseException | None, out: Any) -> None:
        e = self.entries[key]
        e["state"] = "failed"
        e["error"] = _error_text(error) if error is not None else out["failed"]
        trace = "" if error is None else "".join(traceback.format_exception(error))[-4000:]
        self.log_event("failed", id=key, stage=stage, error=e["error"], traceback=trace)
        self.say(f"FAILED {stage} {key}: {e['error']}")
        if self.bar is not None:
            self.bar.update(2 if stage == "train" and self.needs_eval else 1)

    def _record_stage(self, key: str, stage: str, out: dict[str, Any]) -> None:
        # An eval stage that reused tables made earlier adds its time to theirs: the job's
        # eval_seconds stays what all of its tables cost.
        # A training's time is its run's clock over all sittings, where the run has one.
        e = self.entries[key]
        before = e.get("eval_seconds", 0.0) if stage == "eval" and out.get("reused") else 0.0
        clock = out.get("train_seconds") if stage == "train" else None
        e[f"{stage}_seconds"] = clock if clock is not None else round(before + out["seconds"], 2)
        e["error"] = None
        self.log_event(
            stage,
            id=key,
            seconds=round(out["seconds"], 2),
            seconds_total=e[f"{stage}_seconds"],
            **{k: out[k] for k in ("epochs", "resumed", "state", "reused") if k in out},
        )

    def _trained(self, key: str, out: dict[str, Any], group: int, group_seconds: float) -> None:
        e = self.entries[key]
        e["state"] = out["state"]
        verb = "resumed and trained" if out["resumed"] else "trained"
        if out.get("finished_from_checkpoint"):
            verb = "finished from its last checkpoint (killed while saving)"
        if out["state"] == "pending":
            verb = f"stopped after {out['epochs']} epochs"
        share = f" (its share of a {group}-seed group's {group_seconds:.0f} s)" if group > 1 else ""
        self.say(f"{verb} {key} in {out['seconds']:.1f} s{share}")
        if out["state"] == "trained":
            if self.needs_eval:
                self.eval_queue.append(key)
            else:
                e["state"] = "evaluated"
        elif self.bar is not None and self.needs_eval:
            self.bar.update(1)  # its eval task will not run

    def _evaluated(self, key: str, out: dict[str, Any]) -> None:
        self.entries[key]["state"] = "evaluated"
        note = "; ".join(out.get("rebuilt") or [])
        self.say(
            f"evaluated {key} in {out['seconds']:.1f} s"
            + (f" (a corrupt cache was started again: {note})" if note else "")
        )

    def _after_tasks(self, broken: _LocalExecutor | _RayExecutor | None) -> None:
        self.save_manifest()
        if self.bar is not None:
            c = self.manifest["counts"]
            self.bar.set_postfix_str(f"{c['evaluated']} done, {c['failed']} failed", refresh=False)
        if broken is not None:
            # The pool is unusable; its other running tasks fail the same way (reported on
            # the next wait). New tasks go to a fresh pool.
            broken.worker_died()
        self.merge()
        self.save_manifest()

    # -- stage 3: the merged tables, the check of every evaluated run, the summary -----------------
    def finish(self) -> SweepResult:
        self.merge()
        for key, e in self.entries.items():  # the summary counts only runs whose files are sound
            if e["state"] == "evaluated" and not self.by_key[key].reference:
                problem = _damaged_run(self.results / e["run_dir"])
                if problem:
                    e["state"], e["error"] = "failed", problem
                    self.log_event("failed", id=key, stage="check", error=problem)
                    self.say(f"FAILED check {key}: {problem}")
        self.save_manifest()
        failed = [k for k, e in self.entries.items() if e["state"] == "failed"]
        incomplete = {
            k: _incomplete_reason(e, self.by_key[k], self.results)
            for k, e in self.entries.items()
            if e["state"] in ("pending", "trained")
        }
        counts = self.manifest["counts"]
        self.log_event("finished", counts=counts, incomplete=sorted(incomplete))
        self.say(
            f"sweep {self.prof.name}: "
            + ", ".join(f"{counts[s]} {s}" for s in STATES if counts[s])
            + f"; manifest {self.manifest_path}"
        )
        return SweepResult(self.results, self.manifest, failed, self.ran, incomplete)
