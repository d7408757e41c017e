"""The jobs of Hydra multirun dirs, read from their files only, and how they are grouped.

A job dir is one holding .hydra/config.yaml; its config is the resolved config.yaml the run
wrote once its inputs were checked (Hydra's own, unresolved, for a job that failed before),
its outcome summary.json, error.txt or interrupted.txt, its learning curve and (SAC family) its
estimation check's bias metrics.csv
(file names in :mod:`oscar_torchrl.run_files`). Jobs are grouped by task (env, dataset), algorithm
and any swept key (an override whose value differs between jobs).
"""

from __future__ import annotations

import json
import math
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from omegaconf import OmegaConf

from oscar_torchrl import run_files

__all__ = [
    "Job",
    "collect_jobs",
    "swept_keys",
    "label",
    "group_jobs",
    "FINAL_WINDOW",
    "REFERENCE_ALGO",
    "BETA_ZERO_ALGO",
]

REFERENCE_ALGO = "oscar"
#: the algorithm that is Eq. 8 at beta = 0, OSCAR with no conservative term (Table 3's ablation): SAC-N
BETA_ZERO_ALGO = "sac-n"
FINAL_WINDOW = 3  # the evaluations a run's final window averages: its last three
# overrides that name the task, the algorithm or the seed, or the device: never a "swept key"; nor
# are run_files.STEERING_KEYS (a requeued job gets resume=auto; checkpoint.every may differ)
_IDENTITY = ("seed", "algo", "env", "dataset", "task", "hydra", "device")
# a key under those nodes that changes the data, not which task it is: it splits (nested subsets,
# another file of the same task)
_SPLITTING = ("dataset.max_transitions", "dataset.path")
# keys whose value is a file: a label names the file, not where this machine keeps it
_FILE_KEYS = ("dataset.path",)


@dataclass
class Job:
    directory: Path
    config: dict
    overrides: dict[str, str]
    summary: dict | None = None
    error: str | None = None
    curve: list[tuple[int, float]] = field(default_factory=list)
    interrupted: str | None = None  # the line of a job stopped by a signal and not yet resumed
    #: (step, q_bias) of each evaluation with an estimation check (none before the check existed)
    bias_curve: list[tuple[int, float]] = field(default_factory=list)

    @property
    def failed(self) -> bool:
        return self.summary is None and self.interrupted is None

    @property
    def done(self) -> bool:
        return self.summary is not None

    @property
    def algo(self) -> str:
        return self.config["algo"]["name"]

    @property
    def task(self) -> str:
        return f"{self.config['env']['name']}-{self.config['dataset']['name']}"

    @property
    def seed(self) -> int:
        return int(self.config["seed"])

    @property
    def ood_alpha(self) -> float | None:
        """The OOD distance (None for an algorithm without D_ood, whose config has no ood node)."""
        alpha = self.config.get("ood", {}).get("alpha")
        return None if alpha is None else float(alpha)

    @property
    def beta(self) -> float | None:
        """The conservative weight of Eq. 8 (None for an algorithm whose loss has none)."""
        beta = self.config.get("loss", {}).get("beta")
        return None if beta is None else float(beta)

    @property
    def last_score(self) -> float:
        return float(self.summary["final_normalized_score"])

    @property
    def final_window(self) -> float:
        """The mean normalized score of the run's last :data:`FINAL_WINDOW` evaluations (of all
        its evaluations where it has fewer); nan where metrics.csv holds none."""
        scores = [score for _, score in sorted(dict(self.curve).items())[-FINAL_WINDOW:]]
        return float(np.mean(scores)) if scores else math.nan

    @property
    def best_score(self) -> float:
        return float(self.summary["best_normalized_score"])

    @property
    def last_bias(self) -> float:
        """The normalized Q bias of the last evaluation's estimation check; nan where that evaluation
        has none (no check, or no state kept)."""
        if not (self.bias_curve and self.curve) or self.bias_curve[-1][0] != self.curve[-1][0]:
            return math.nan
        return self.bias_curve[-1][1]


def _read_curves(path: Path) -> tuple[list[tuple[int, float]], list[tuple[int, float]]]:
    """The eval rows' (step, normalized score) and (step, q_bias), the latter where the row has one."""
    rows = run_files.read_metrics(path, kinds=(run_files.EVAL,))
    scores = [(int(r["step"]), float(r["normalized_score"])) for r in rows]
    return scores, [(int(r["step"]), float(r[run_files.Q_BIAS])) for r in rows if r.get(run_files.Q_BIAS)]


def _read_overrides(path: Path) -> dict[str, str]:
    if not path.exists():
        return {}
    pairs = (item.split("=", 1) for item in OmegaConf.to_container(OmegaConf.load(path)) if "=" in item)
    return {key.lstrip("+~"): value for key, value in pairs}


def collect_jobs(*directories: Path) -> list[Job]:
    """Every job directory (one holding .hydra/config.yaml) under ``directories``."""
    jobs = []
    for directory in directories:
        for config_path in sorted(Path(directory).glob(f"**/{run_files.HYDRA_CONFIG}")):
            job_dir = config_path.parent.parent  # HYDRA_CONFIG is .hydra/config.yaml
            summary_path, error_path = job_dir / run_files.SUMMARY, job_dir / run_files.ERROR
            interrupted_path = job_dir / run_files.INTERRUPTED
            resolved = job_dir / run_files.CONFIG
            summary = json.loads(summary_path.read_text()) if summary_path.exists() else None
            interrupted = error = None
            if summary is None:
                if interrupted_path.exists():
                    interrupted = interrupted_path.read_text().strip().splitlines()[0]
                elif error_path.exists():
                    error = error_path.read_text().strip().splitlines()[0]
                else:
                    error = f"no {run_files.SUMMARY} (the job did not finish)"
            curve, bias_curve = _read_curves(job_dir / run_files.METRICS)
            jobs.append(
                Job(
                    directory=job_dir,
                    config=OmegaConf.to_container(
                        OmegaConf.load(resolved if resolved.exists() else config_path)
                    ),
                    overrides=_read_overrides(job_dir / run_files.HYDRA_OVERRIDES),
                    summary=summary,
                    error=error,
                    interrupted=interrupted,
                    curve=curve,
                    bias_curve=bias_curve,
                )
            )
    return jobs


def swept_keys(jobs: Sequence[Job]) -> list[str]:
    """Overridden keys whose value differs between jobs (or that only some jobs override)."""
    keys = sorted(
        {
            key
            for job in jobs
            for key in job.overrides
            if (key.split(".")[0].split("/")[0] not in _IDENTITY or key in _SPLITTING)
            and key not in run_files.STEERING_KEYS
        }
    )
    return [key for key in keys if len({job.overrides.get(key) for job in jobs}) > 1]


def label(job: Job, keys: Sequence[str]) -> str:
    """The algorithm and the job's values of the swept keys: 'oscar', 'oscar loss.beta=5',
    'oscar dataset.path=halfcheetah-medium-1m-v5.hdf5' (a file key shows the file's name)."""

    def value(key: str) -> str:
        return Path(job.overrides[key]).name if key in _FILE_KEYS else job.overrides[key]

    return " ".join([job.algo] + [f"{key}={value(key)}" for key in keys if key in job.overrides])


def group_jobs(jobs: Sequence[Job]) -> dict[tuple[str, str], list[Job]]:
    """(task, label) -> jobs, sorted by task then label."""
    keys = swept_keys(jobs)
    groups: dict[tuple[str, str], list[Job]] = defaultdict(list)
    for job in jobs:
        groups[(job.task, label(job, keys))].append(job)
    return dict(sorted(groups.items()))
