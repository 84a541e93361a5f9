"""TensorBoard logging of a run's progress rows (``train --tensorboard``, off by default).

Each epoch's row of ``progress.csv`` becomes scalars ``progress/<column>`` at the run's
environment steps, in ``<run>/tensorboard/``; view them with ``tensorboard --logdir runs``.
The package does not require TensorBoard: the option needs the ``tensorboard`` package
(``pip install tensorboard``, or this package's ``[tensorboard]`` extra) and says so if it is
missing. A resumed run drops the events past its checkpoint (``purge_step``), so the curves show
each epoch once.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

TENSORBOARD_DIR = "tensorboard"
#: Columns that index a row rather than measure it.
_INDEX_COLUMNS = ("epoch", "total_steps")


def _summary_writer() -> Any:
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError as err:  # torch raises this when the tensorboard package is missing
        raise ValueError(
            "--tensorboard needs the tensorboard package, which this package does not require: "
            "pip install tensorboard (or pip install 'paper-repro-cppo[tensorboard]')"
        ) from err
    return SummaryWriter


def check_available() -> None:
    """ValueError (naming the install command) if TensorBoard logging cannot work here."""
    _summary_writer()


class TensorBoardLog:
    """Scalars of one run folder's progress rows. ``first_step``: the ``total_steps`` of the
    first row this writer logs; events of an earlier writer at or past it are dropped (a resumed
    run trains those epochs again)."""

    def __init__(self, run_dir: str | Path, first_step: int = 0) -> None:
        writer = _summary_writer()
        self.log_dir = Path(run_dir) / TENSORBOARD_DIR
        earlier = self.log_dir.is_dir() and any(self.log_dir.iterdir())
        self._writer = writer(
            log_dir=str(self.log_dir), purge_step=int(first_step) if earlier else None
        )

    def log(self, row: dict[str, Any]) -> None:
        """One epoch's row: every finite numeric column at ``row['total_steps']``."""
        step = int(row["total_steps"])
        for name, value in row.items():
            if name in _INDEX_COLUMNS or isinstance(value, bool) or value is None:
                continue
            if isinstance(value, int | float) and math.isfinite(value):
                self._writer.add_scalar(f"progress/{name}", float(value), global_step=step)
        self._writer.flush()

    def close(self) -> None:
        self._writer.close()
