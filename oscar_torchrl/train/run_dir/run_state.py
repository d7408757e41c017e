"""A training run's state beside its networks: the step, the evaluation scalars and the logging
accumulators of the interval in progress.

Its round trip through a checkpoint is :func:`~oscar_torchrl.train.run_dir.checkpoint.capture` and
:func:`~oscar_torchrl.train.run_dir.checkpoint.restore`; on CPU a resumed run ends with the same
metrics as an uninterrupted one.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

__all__ = ["RunState"]


@dataclass
class RunState:
    ref_scores: tuple[float, float]  # the normalized score's (min, max) references
    start_time: float = field(default_factory=time.time)  # this process's start
    step: int = 0
    last_return: float = math.nan
    last_score: float = math.nan
    best_score: float = -math.inf
    last_log_step: int = 0
    sums: dict[str, float] = field(default_factory=dict)  # the log interval's metric sums
    counts: dict[str, int] = field(default_factory=dict)  # and how many steps computed each
    wall_time_base: float = 0.0  # the wall time of the attempts before this one

    def wall_time(self) -> float:
        return self.wall_time_base + time.time() - self.start_time

    def record_evaluation(self, mean_return: float, score: float) -> None:
        self.last_return, self.last_score = mean_return, score
        self.best_score = max(self.best_score, score)
