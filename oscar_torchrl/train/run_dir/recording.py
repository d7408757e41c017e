"""A run's metrics: metrics.csv (one row per log interval and per evaluation) plus a torchrl logger."""

from __future__ import annotations

import csv
import io
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

from oscar_torchrl import run_files
from oscar_torchrl.atomic import atomic_path
from oscar_torchrl.train.config import ConfigError

__all__ = ["MetricsRecorder", "make_torchrl_logger"]


def make_torchrl_logger(kind: str, run_dir: Path, exp_name: str):
    """torchrl's CSVLogger, TensorboardLogger or WandbLogger (offline) under ``run_dir``.

    ``kind`` is one of config.LOGGERS (check_config has checked it).
    """
    from torchrl.record import loggers

    log_dir = str(run_dir / run_files.TORCHRL_LOGS)
    try:
        if kind == "tensorboard":
            return loggers.TensorboardLogger(exp_name=exp_name, log_dir=log_dir)
        if kind == "wandb":
            return loggers.WandbLogger(
                exp_name=exp_name, offline=True, save_dir=log_dir, project="oscar_torchrl"
            )
    except ImportError as err:
        raise ConfigError(f"logger={kind} needs the {kind} package: pip install {kind} ({err})") from None
    return loggers.CSVLogger(exp_name=exp_name, log_dir=log_dir)


class MetricsRecorder:
    """Writes each record to ``metrics.csv``, under the run's ``columns`` (its algorithm's:
    ``Algorithm.metric_columns``), and to a torchrl logger as ``<kind>/<name>`` scalars.

    An existing file keeps the columns it has beyond ``columns`` (a run dir an earlier version
    wrote), so that no value in it is lost. On resume, :meth:`truncate_after` drops the rows past
    the checkpoint's step, so the file reads as if the run had never stopped.
    """

    def __init__(self, path: Path, columns: Sequence[str], logger=None) -> None:
        self.path = path
        self.logger = logger
        self.run_columns = list(columns)
        self.columns = list(columns)
        if not path.exists():
            with path.open("w", newline="") as handle:
                csv.DictWriter(handle, self.columns).writeheader()
            return
        with path.open(newline="") as handle:
            header = next(csv.reader(handle), [])
        kept = [run_files.current_metric_name(name) for name in header]
        self.columns += [name for name in kept if name not in self.columns]
        if header != self.columns:  # each row appended from here on is read under the file's header
            self._rewrite(self.rows())

    def record(self, step: int, kind: str, values: Mapping[str, float]) -> None:
        row = {"step": step, "kind": kind}
        for name, value in values.items():
            if name not in self.columns:
                raise KeyError(f"unknown metric {name!r}")
            row[name] = f"{float(value):.6g}"
        line = io.StringIO()
        csv.DictWriter(line, self.columns).writerow(row)
        size = self.path.stat().st_size
        try:
            with self.path.open("a", newline="") as handle:
                handle.write(line.getvalue())
        except OSError as err:
            os.truncate(self.path, size)  # a part-written row must not be read back on resume
            raise OSError(err.errno, err.strerror, str(self.path)) from None
        if self.logger is not None:
            for name, value in values.items():
                if math.isfinite(float(value)):
                    self.logger.log_scalar(f"{kind}/{name}", float(value), step=step)

    def rows(self) -> list[dict[str, str]]:
        return run_files.read_metrics(self.path)

    def clear(self) -> None:
        self.columns = list(self.run_columns)
        self._rewrite([])

    def truncate_after(self, step: int, kinds: tuple[str, ...] = (run_files.TRAIN, run_files.EVAL)) -> None:
        self._rewrite([row for row in self.rows() if row["kind"] not in kinds or int(row["step"]) <= step])

    def _rewrite(self, kept: list[dict[str, str]]) -> None:
        with atomic_path(self.path) as tmp, tmp.open("w", newline="") as handle:
            writer = csv.DictWriter(handle, self.columns)
            writer.writeheader()
            writer.writerows(kept)
