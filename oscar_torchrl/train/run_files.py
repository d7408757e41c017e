"""A run dir's schema: the name of every file in it and metrics.csv's columns.

Every module that writes or reads a run dir (the trainer, the report, tools/plot_ood.py,
benchmarks/) takes the names from here.

========================  =============================================================
``config.yaml``           the resolved config, written once the inputs are checked (read
                          back on resume: config.check_resumable)
``metrics.csv``           one row per log interval, evaluation and VAE log (:data:`KINDS`)
``summary.json``          written when the run finishes
``checkpoints/``          ``step_<step, 9 digits>.pt``, each a :class:`~oscar_torchrl.train.checkpoint.Checkpoint`
``diverged.json``         the interval's mean metrics, when a loss became NaN or inf
``error.txt``             a failed multirun job's one-line error
``interrupted.txt``       the line of a run a signal stopped, until it is resumed
``run.lock``              the lock that keeps a second process out (run_lock)
``torchrl_logs/``         torchrl's logger (CSV, TensorBoard or W&B offline)
``ood_embedding.png``     tools/plot_ood.py's figure (its default)
``.hydra/``               Hydra's own: the unresolved config and the overrides
========================  =============================================================
"""

from __future__ import annotations

import csv
import re
from collections.abc import Sequence
from pathlib import Path

from oscar_torchrl.estimation import BIAS_KEYS, Q_BIAS

__all__ = [
    "CONFIG",
    "METRICS",
    "SUMMARY",
    "CHECKPOINTS",
    "DIVERGED",
    "ERROR",
    "INTERRUPTED",
    "LOCK",
    "TORCHRL_LOGS",
    "OOD_EMBEDDING",
    "HYDRA_CONFIG",
    "HYDRA_OVERRIDES",
    "STEERING_KEYS",
    "SUMMARY_KNOBS",
    "SUMMARY_STATISTICS",
    "checkpoint_name",
    "checkpoint_step",
    "CHECKPOINT_NAMES",
    "KINDS",
    "BIAS_COLUMNS",
    "Q_BIAS",
    "metric_columns",
    "read_metrics",
    "current_metric_name",
    "RENAMED_METRICS",
]

CONFIG = "config.yaml"
METRICS = "metrics.csv"
SUMMARY = "summary.json"
CHECKPOINTS = "checkpoints"
DIVERGED = "diverged.json"
ERROR = "error.txt"
INTERRUPTED = "interrupted.txt"
LOCK = "run.lock"  # holds the holder's pid and host
TORCHRL_LOGS = "torchrl_logs"
OOD_EMBEDDING = "ood_embedding.png"
HYDRA_CONFIG = ".hydra/config.yaml"  # a job dir is a dir that holds it
HYDRA_OVERRIDES = ".hydra/overrides.yaml"

# the config keys that steer a run without changing its results: a resume may change them
# (config.check_resumable), and the report never splits jobs on them (report.runs)
STEERING_KEYS = (
    "resume",
    "progress",
    "logger",
    "num_threads",
    "lock_wait_s",
    "checkpoint.every",
    "checkpoint.keep",
)

# ---- checkpoints ---------------------------------------------------------------------------------

CHECKPOINT_NAMES = "step_*.pt"  # every checkpoint's name matches this glob
_CHECKPOINT_NAME = re.compile(r"^step_(\d+)\.pt$")


def checkpoint_name(step: int) -> str:
    """The file name of the checkpoint of ``step``: ``step_000000060.pt``."""
    return f"step_{step:09d}.pt"


def checkpoint_step(name: str) -> int | None:
    """The step of a checkpoint's file name; None for a name that is not a checkpoint's."""
    match = _CHECKPOINT_NAME.match(name)
    return int(match.group(1)) if match else None


# ---- summary.json --------------------------------------------------------------------------------

#: summary.json's fields that say which OOD distance, conservative weight, pairing and direction gave the
#: scores (None where the algorithm has no such knob: Algorithm.summary_fields), which the report
#: splits and labels jobs by; written by trainer.write_summary
SUMMARY_KNOBS = ("ood_alpha", "beta", "ood_pairing", "ood_direction", "with_lagrange", "lagrange_thresh")
#: summary.json's statistics of an algorithm's own phases (None where it has none): D_ood's Table 2
#: statistics, the l2 distance to D (min, mean, median, max) and the VAE's reconstruction error
#: of D and D_ood, which the report prints; every run's summary.json has the same fields
SUMMARY_STATISTICS = ("ood_distance", "ood_reconstruction_error")


# ---- metrics.csv ---------------------------------------------------------------------------------

#: a row's ``kind``, and who writes it: ``train`` the training loop (train/loop.py), once per
#: ``train.log_every`` steps; ``eval`` each evaluation (phases.evaluate); ``vae`` the VAE fit, 20
#: times (algorithms.oscar.fit_vae)
TRAIN, EVAL, VAE = KINDS = ("train", "eval", "vae")
KEY_COLUMNS = ("step", "kind")  # every row's
#: a train row's columns beside the algorithm's own metrics (Algorithm.train_metrics): the knobs
#: of the run (empty where the algorithm has none) and the interval's speed
TRAIN_KNOB_COLUMNS = ("ood_alpha", "beta")
STEPS_PER_S = "steps_per_s"
EVAL_COLUMNS = ("return", "return_std", "normalized_score")
#: an eval row's estimation check, SAC-family runs only (Algorithm.estimation_check): REDQ's normalized
#: bias of Q against the soft return on the stochastic policy's episodes (oscar_torchrl.estimation)
BIAS_COLUMNS = BIAS_KEYS
VAE_PREFIX = "vae_"  # a vae row's columns: the VAE's losses (manifold.vae_loss), prefixed
VAE_COLUMNS = tuple(f"{VAE_PREFIX}{name}" for name in ("loss", "reconstruction", "kl"))


def metric_columns(train_metrics: Sequence[str]) -> list[str]:
    """metrics.csv's header: every algorithm's ``train_metrics`` in one header, so that all runs share it."""
    return [
        *KEY_COLUMNS,
        *train_metrics,
        *TRAIN_KNOB_COLUMNS,
        *EVAL_COLUMNS,
        *BIAS_COLUMNS,
        STEPS_PER_S,
        *VAE_COLUMNS,
    ]


#: metrics.csv's columns as earlier versions named them, and their names now: a run dir written
#: before the rename reads (report, resume) under the new names. CQL(H)'s conservative states are
#: the dataset's own, so "ood" named them wrongly.
RENAMED_METRICS = {"q_ood": "q_conservative", "conservative_gap": "q_gap"}


def current_metric_name(name: str) -> str:
    """A metric's name now, for one an earlier version wrote (:data:`RENAMED_METRICS`)."""
    return RENAMED_METRICS.get(name, name)


def read_metrics(path: Path, kinds: Sequence[str] = KINDS) -> list[dict[str, str]]:
    """metrics.csv's rows of ``kinds``, by column name (renamed columns under their current names);
    [] if the file does not exist."""
    if not path.exists():
        return []
    with path.open(newline="") as handle:
        return [
            {current_metric_name(key): value for key, value in row.items()}
            for row in csv.DictReader(handle)
            if row["kind"] in kinds
        ]
