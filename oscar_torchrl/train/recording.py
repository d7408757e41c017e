"""A run's metrics: metrics.csv (one row per log interval and per evaluation) plus a torchrl logger."""

from __future__ import annotations

import csv
import io
import math
import os
from collections.abc import Mapping
from pathlib import Path

from oscar_torchrl.atomic import atomic_path
from oscar_torchrl.train import run_files
from oscar_torchrl.train.algorithms import train_metric_names
from oscar_torchrl.train.config import ConfigError

__all__ = ["METRIC_FIELDS", "MetricsRecorder", "make_torchrl_logger"]

# metrics.csv's header (run_files.metric_columns), with every algorithm's training metrics (the
# algorithms declare them), so that all runs share it
METRIC_FIELDS = run_files.metric_columns(train_metric_names())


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
    """Writes each record to ``metrics.csv`` and to a torchrl logger as ``<kind>/<name>`` scalars.

    On resume, :meth:`truncate_after` drops the rows past the checkpoint's step,
    so the file reads as if the run had never stopped.
    """

    def __init__(self, path: Path, logger=None) -> None:
        self.path = path
        self.logger = logger
        if not path.exists():
            with path.open("w", newline="") as handle:
                csv.DictWriter(handle, METRIC_FIELDS).writeheader()

    def record(self, step: int, kind: str, values: Mapping[str, float]) -> None:
        row = {"step": step, "kind": kind}
        for name, value in values.items():
            if name not in METRIC_FIELDS:
                raise KeyError(f"unknown metric {name!r}")
            row[name] = f"{float(value):.6g}"
        line = io.StringIO()
        csv.DictWriter(line, METRIC_FIELDS).writerow(row)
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
        self._rewrite([])

    def truncate_after(self, step: int, kinds: tuple[str, ...] = (run_files.TRAIN, run_files.EVAL)) -> None:
        self._rewrite([row for row in self.rows() if row["kind"] not in kinds or int(row["step"]) <= step])

    def _rewrite(self, kept: list[dict[str, str]]) -> None:
        with atomic_path(self.path) as tmp, tmp.open("w", newline="") as handle:
            writer = csv.DictWriter(handle, METRIC_FIELDS)
            writer.writeheader()
            writer.writerows(kept)
