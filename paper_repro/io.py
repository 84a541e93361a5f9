"""Writing and reading results files: atomically, idempotently, and exactly.

* Atomic: a crash or kill never leaves a half-written file behind (write a temporary file in
  the same folder, then rename it onto the target).
* Idempotent: a file whose new content equals what is on disk is left untouched, so
  regenerating unchanged results changes nothing (not even a modification time).
* Exact: tables are read back with a float parser that round-trips (pandas' default C parser
  may change the last digit of a 17-digit float), so a table read and written again keeps its
  finished rows byte for byte.
* Portable: paths stored in tracked files are relative (:func:`portable_path`).
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import signal
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import pandas as pd

_UMASK = os.umask(0)
os.umask(_UMASK)


class CorruptFile(ValueError):
    """A file of a run or results folder is unreadable or malformed (truncated, cut by a kill,
    edited by hand). The message names the file, what is wrong with it and what to do."""

    def __init__(self, path: str | os.PathLike, problem: str, fix: str):
        self.path, self.problem, self.fix = Path(path), problem, fix
        super().__init__(f"{path}: {problem}; {fix}")


# -- fault injection ----------------------------------------------------------------------------
# FOR THE TEST SUITE ONLY. The fault-injection tests (tests/test_faults.py) set
# PAPER_REPRO_FAULT=<log file>[:<n>] together with PAPER_REPRO_FAULT_ARMED=<FAULT_ARM_TOKEN>:
# every file-write boundary of every process then appends one line to the log, and the n-th
# boundary SIGKILLs the whole process group there. Without the arming variable (always, outside
# those tests) the hook does nothing but say once that it is ignored, so a stray
# PAPER_REPRO_FAULT in a user's environment can neither write a file nor kill a process.
FAULT_ENV = "PAPER_REPRO_FAULT"
FAULT_ARM_ENV = "PAPER_REPRO_FAULT_ARMED"
FAULT_ARM_TOKEN = "tests-only: kill my process group at a write boundary"
_fault_warned = False


def fault_point(label: str) -> None:
    """A file-write boundary (``label``: what is about to happen or has just happened)."""
    global _fault_warned
    spec = os.environ.get(FAULT_ENV)
    if not spec:
        return
    if os.environ.get(FAULT_ARM_ENV) != FAULT_ARM_TOKEN:
        if not _fault_warned:
            _fault_warned = True
            print(
                f"paper-repro: warning: {FAULT_ENV} is set but not armed; it is for the test "
                "suite's fault injection only and is ignored",
                file=sys.stderr,
            )
        return
    import fcntl

    log, _, at = spec.partition(":")
    with open(log, "a+") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        fh.seek(0)
        n = sum(1 for _ in fh) + 1
        fh.write(f"{label}\n")
        fh.flush()
    if at and n == int(at):
        os.killpg(os.getpgid(0), signal.SIGKILL)


def atomic_write(path: str | os.PathLike, write: Callable[[Path], None]) -> Path:
    """Call ``write(tmp_path)`` and then rename the temporary file onto ``path``.

    The temporary file lives in the same folder, so the rename is atomic on POSIX. If ``path``
    already holds exactly the bytes written, it is left as it is (the temporary file is dropped).
    A temporary file left by a killed write is named ``.<name>.<random>.tmp``
    (:func:`remove_stale_tmp` cleans them up).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600 files; give results the usual mode
    tmp_path = Path(tmp)
    try:
        fault_point(f"tmp {path.name}")
        write(tmp_path)
        fault_point(f"written {path.name}")
        if _same_bytes(tmp_path, path):
            tmp_path.unlink()
        else:
            os.replace(tmp_path, path)
            fault_point(f"renamed {path.name}")
    except OSError as err:
        tmp_path.unlink(missing_ok=True)
        if err.filename is None:  # a full disk says so without naming the file it was writing
            raise OSError(err.errno, f"{err.strerror} (writing {path})", str(path)) from err
        raise
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise
    return path


def remove_stale_tmp(
    folder: str | os.PathLike, recursive: bool = False, target: str | None = None
) -> list[Path]:
    """Delete the temporary files of killed atomic writes in ``folder`` (or below it), or only
    those of the file named ``target``.

    Only call it while holding the lock of whatever writes there (a live writer's temporary file
    looks the same). Returns the files removed.
    """
    folder = Path(folder)
    if not folder.is_dir():
        return []
    pattern = f".{target}.*.tmp" if target else ".*.tmp"
    found = folder.rglob(pattern) if recursive else folder.glob(pattern)
    removed = []
    for p in sorted(found):
        if p.is_file():
            p.unlink(missing_ok=True)
            removed.append(p)
    return removed


@contextlib.contextmanager
def exclusive_lock(
    path: str | os.PathLike, other: str, target: str | os.PathLike | None = None, wait: float = 0.0
) -> Iterator[None]:
    """Hold an exclusive lock on the file ``path`` (created if missing) while writing ``target``
    (default: the lock's folder).

    The lock is released when the holder ends, however it ends (kill included). If another
    process holds it, wait up to ``wait`` seconds, then raise RuntimeError: "<target> is in use
    by <other> (<its pid and start>)".
    """
    import fcntl

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a+") as fh:
        deadline = time.monotonic() + wait
        while True:
            try:
                fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() >= deadline:
                    fh.seek(0)
                    holder = fh.read().strip() or "pid unknown"
                    raise RuntimeError(
                        f"{target or path.parent} is in use by {other} ({holder}); wait for it to "
                        "end (or stop it), then run again"
                    ) from None
                time.sleep(0.2)
        fh.seek(0)
        fh.truncate()
        fh.write(f"pid {os.getpid()} since {time.strftime('%Y-%m-%dT%H:%M:%S')}\n")
        fh.flush()
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def os_error_hint(err: OSError) -> str:
    """What to do about a failed file operation, by its cause."""
    if err.errno == errno.ENOSPC:
        return "the disk is full: free some space and run again (finished work is kept)"
    if err.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
        return "the folder is not writable: fix its permissions or write somewhere else"
    return "check the path and run again"


def _same_bytes(a: Path, b: Path) -> bool:
    try:
        if a.stat().st_size != b.stat().st_size:
            return False
        return a.read_bytes() == b.read_bytes()
    except FileNotFoundError:
        return False


def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    return atomic_write(path, lambda p: p.write_text(text))


def write_json_atomic(path: str | os.PathLike, obj: Any) -> Path:
    return write_text_atomic(
        path, json.dumps(obj, indent=2, sort_keys=True, default=_json_default) + "\n"
    )


def read_json(path: str | os.PathLike, fix: str = "delete it and run again") -> Any:
    """The JSON in ``path``; a file that does not parse raises :class:`CorruptFile` naming it."""
    try:
        return json.loads(Path(path).read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise CorruptFile(path, f"not valid JSON ({err})", fix) from None


def _json_default(obj: Any) -> Any:
    import numpy as np

    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"cannot serialise {type(obj).__name__} to JSON")


# -- tensors ----------------------------------------------------------------------------------
def safetensors_bytes(tensors: dict[str, Any], metadata: dict[str, str] | None = None) -> bytes:
    """A safetensors file's bytes with a canonical header: the same tensors and metadata give
    the same bytes in every process (``safetensors`` itself writes the metadata map in hash
    order, which differs between processes)."""
    from safetensors.torch import save

    raw = save(tensors, metadata=metadata)
    n = int.from_bytes(raw[:8], "little")
    header = json.loads(raw[8 : 8 + n])
    text = json.dumps(header, sort_keys=True, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 8)  # the format pads the header to 8 bytes with spaces
    return len(text).to_bytes(8, "little") + text + raw[8 + n :]


def write_safetensors_atomic(
    path: str | os.PathLike, tensors: dict[str, Any], metadata: dict[str, str] | None = None
) -> Path:
    """Write tensors (and string metadata) atomically, byte-stable (:func:`safetensors_bytes`)."""
    data = safetensors_bytes(tensors, metadata)
    return atomic_write(path, lambda p: p.write_bytes(data))


# -- tables -----------------------------------------------------------------------------------
def read_table(path: str | os.PathLike | Any, **kwargs: Any) -> pd.DataFrame:
    """``pandas.read_csv`` with a float parser that round-trips what ``to_csv`` wrote.

    pandas' default parser is fast but not exact: ``3.9464643459753725`` comes back as
    ``3.946464345975373``. Every table this package reads back goes through here.
    """
    import pandas as pd

    return pd.read_csv(path, float_precision="round_trip", **kwargs)


def table_text(df: pd.DataFrame) -> str:
    """The CSV text of ``df`` (no index); floats in their shortest round-tripping form."""
    return df.to_csv(index=False)


def write_table_atomic(path: str | os.PathLike, df: pd.DataFrame) -> Path:
    return write_text_atomic(path, table_text(df))


# -- paths ------------------------------------------------------------------------------------
def portable_path(path: str | os.PathLike, start: str | os.PathLike) -> str:
    """``path`` relative to ``start`` (POSIX separators), for files that are tracked in git.

    Tracked files hold no absolute path: a results or figures folder made in one checkout must
    read the same in a clone elsewhere. Read such a path back with ``Path(start) / stored``.
    """
    rel = os.path.relpath(os.path.abspath(path), os.path.abspath(start))
    return Path(rel).as_posix()
