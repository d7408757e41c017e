"""A run dir's schema: the name of every file in it, the checkpoint payload and metrics.csv's columns.

Every module that writes or reads a run dir (the trainer, the report, tools/plot_ood.py,
benchmarks/) takes the names from here.

========================  =============================================================
``config.yaml``           the resolved config, written once the inputs are checked (read
                          back on resume: config.check_resumable)
``metrics.csv``           one row per log interval, evaluation and VAE log (:data:`KINDS`)
``summary.json``          written when the run finishes
``checkpoints/``          ``step_<step, 9 digits>.pt``, each a :class:`Checkpoint`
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
from dataclasses import dataclass
from pathlib import Path

import torch

from oscar_torchrl.manifold import StateVAE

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
    "Checkpoint",
    "checkpoint_name",
    "checkpoint_step",
    "CHECKPOINT_NAMES",
    "KINDS",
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


@dataclass
class Checkpoint:
    """A checkpoint's payload: everything a resume needs, written and read by this class only.

    On disk it is the plain dict of :meth:`to_payload` (tensors, numbers, strings: what
    ``torch.load(weights_only=True)`` restores), with the keys of every earlier version, so
    that older checkpoints still resume. D_ood is not stored: it is rebuilt bit for bit from
    the VAE and ``ood_seed``.
    """

    step: int
    loss: dict  # the loss module's state_dict: actor, critics, targets, temperature (and multiplier)
    optimizer: dict  # the optimiser's state_dict
    vae: dict | None  # the state VAE's state_dict; None for the algorithms that build no D_ood
    vae_config: dict | None  # StateVAE's arguments: state_dim, latent_dim, hidden
    ood_seed: int  # D_ood's generator seed
    sampler: dict | None  # a prioritized sampler's priorities and generator (None: uniform)
    rng_torch: torch.Tensor  # torch's CPU RNG state
    rng_cuda: list[torch.Tensor] | None  # every CUDA device's RNG state (None without CUDA)
    last_return: float  # the last evaluation's mean return
    last_score: float  # and its normalized score
    best_score: float  # the best normalized score so far
    last_log_step: int  # the step of the last metrics.csv train row
    sums: dict[str, float]  # the log interval in progress: the metric sums
    counts: dict[str, int]  # and how many steps computed each
    elapsed_s: float  # the wall time of the attempts so far

    @staticmethod
    def vae_fields(vae: StateVAE | None) -> dict:
        """The ``vae`` and ``vae_config`` fields that hold ``vae``."""
        if vae is None:
            return {"vae": None, "vae_config": None}
        config = {"state_dim": vae.state_dim, "latent_dim": vae.latent_dim, "hidden": list(vae.hidden)}
        return {"vae": vae.state_dict(), "vae_config": config}

    def rebuild_vae(self, device) -> StateVAE | None:
        """The checkpoint's VAE on ``device``, in eval mode (None if it holds none)."""
        if self.vae is None:
            return None
        vae = StateVAE(**self.vae_config).to(device)
        vae.load_state_dict(self.vae)
        return vae.eval()

    def to_payload(self) -> dict:
        """The dict that is written to disk."""
        return {
            "step": self.step,
            "loss": self.loss,
            "optimizer": self.optimizer,
            "vae": self.vae,
            "vae_config": self.vae_config,
            "ood_seed": self.ood_seed,
            "sampler": self.sampler,
            "rng_torch": self.rng_torch,
            "rng_cuda": self.rng_cuda,
            "scalars": {
                "last_return": self.last_return,
                "last_score": self.last_score,
                "best_score": self.best_score,
                "last_log_step": self.last_log_step,
            },
            "sums": self.sums,
            "counts": self.counts,
            "elapsed_s": self.elapsed_s,
        }

    @classmethod
    def from_payload(cls, payload: dict) -> Checkpoint:
        """The record of a dict read from disk (a checkpoint written before the prioritized sampler
        holds no ``sampler``)."""
        scalars = payload["scalars"]
        return cls(
            step=payload["step"],
            loss=payload["loss"],
            optimizer=payload["optimizer"],
            vae=payload.get("vae"),
            vae_config=payload.get("vae_config"),
            ood_seed=payload["ood_seed"],
            sampler=payload.get("sampler"),
            rng_torch=payload["rng_torch"],
            rng_cuda=payload["rng_cuda"],
            last_return=scalars["last_return"],
            last_score=scalars["last_score"],
            best_score=scalars["best_score"],
            last_log_step=scalars["last_log_step"],
            sums={current_metric_name(k): v for k, v in payload["sums"].items()},
            counts={current_metric_name(k): v for k, v in payload["counts"].items()},
            elapsed_s=payload["elapsed_s"],
        )


# ---- summary.json --------------------------------------------------------------------------------

#: summary.json's fields that say which OOD distance, conservative weight and pairing gave the
#: scores (None where the algorithm has no such knob: Algorithm.summary_fields), which the report
#: splits and labels jobs by; written by trainer.write_summary
SUMMARY_KNOBS = ("ood_alpha", "beta", "ood_pairing", "with_lagrange", "lagrange_thresh")


# ---- metrics.csv ---------------------------------------------------------------------------------

#: a row's ``kind``, and who writes it: ``train`` the training loop (train/loop.py), once per
#: ``train.log_every`` steps; ``eval`` each evaluation (phases.evaluate); ``vae`` the VAE fit, 20
#: times (phases.fit_vae)
TRAIN, EVAL, VAE = KINDS = ("train", "eval", "vae")
KEY_COLUMNS = ("step", "kind")  # every row's
#: a train row's columns beside the algorithm's own metrics (Algorithm.train_metrics): the knobs
#: of the run (empty where the algorithm has none) and the interval's speed
TRAIN_KNOB_COLUMNS = ("ood_alpha", "beta")
STEPS_PER_S = "steps_per_s"
EVAL_COLUMNS = ("return", "return_std", "normalized_score")
VAE_PREFIX = "vae_"  # a vae row's columns: the VAE's losses (manifold.vae_loss), prefixed
VAE_COLUMNS = tuple(f"{VAE_PREFIX}{name}" for name in ("loss", "reconstruction", "kl"))


def metric_columns(train_metrics: Sequence[str]) -> list[str]:
    """metrics.csv's header: every algorithm's ``train_metrics`` in one header, so that all runs share it."""
    return [
        *KEY_COLUMNS,
        *train_metrics,
        *TRAIN_KNOB_COLUMNS,
        *EVAL_COLUMNS,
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
