"""A training run's state beside its networks, and its round trip through a checkpoint.

A checkpoint (:class:`~oscar_torchrl.train.run_files.Checkpoint`) holds everything a resume
needs: the loss module (actor, critics, targets, temperature), the optimiser, the VAE and
D_ood's generator seed (D_ood is rebuilt bit for bit from them), a prioritized sampler's
priorities, the RNG states, the step, the evaluation scalars and the logging accumulators of
the interval in progress. On CPU a resumed run ends with the same metrics as an uninterrupted one.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import torch

from oscar_torchrl.manifold import StateVAE
from oscar_torchrl.train.checkpoint import IncompatibleCheckpoint
from oscar_torchrl.train.run_files import Checkpoint

__all__ = ["RunState"]


@dataclass
class RunState:
    ref_scores: tuple[float, float]  # the normalized score's (min, max) references
    start_time: float = field(default_factory=time.time)  # this process's start
    vae: StateVAE | None = None  # None for the algorithms that build no D_ood
    ood_seed: int = 0
    step: int = 0
    last_return: float = math.nan
    last_score: float = math.nan
    best_score: float = -math.inf
    last_log_step: int = 0
    sums: dict[str, float] = field(default_factory=dict)  # the log interval's metric sums
    counts: dict[str, int] = field(default_factory=dict)  # and how many steps computed each
    wall_time_base: float = 0.0  # the wall time of the attempts before this one

    @classmethod
    def start(
        cls, ref_scores, start_time: float, ood_seed: int, resumed: Checkpoint | None, device
    ) -> RunState:
        """A fresh run's state, or a resumed one's VAE and D_ood seed (its other fields come with
        :meth:`restore`, once the agent exists)."""
        if resumed is None:
            return cls(ref_scores, start_time, ood_seed=ood_seed)
        return cls(ref_scores, start_time, vae=resumed.rebuild_vae(device), ood_seed=resumed.ood_seed)

    def wall_time(self) -> float:
        return self.wall_time_base + time.time() - self.start_time

    def record_evaluation(self, mean_return: float, score: float) -> None:
        self.last_return, self.last_score = mean_return, score
        self.best_score = max(self.best_score, score)

    def checkpoint(self, agent, batches) -> Checkpoint:
        """The checkpoint of ``agent`` and the batch source ``batches`` at this state."""
        return Checkpoint(
            step=self.step,
            loss=agent.loss.state_dict(),
            optimizer=agent.optimizer.state_dict(),
            **Checkpoint.vae_fields(self.vae),
            ood_seed=self.ood_seed,
            sampler=batches.sampler_state(),
            rng_torch=torch.get_rng_state(),
            rng_cuda=torch.cuda.get_rng_state_all() if torch.cuda.is_available() else None,
            last_return=self.last_return,
            last_score=self.last_score,
            best_score=self.best_score,
            last_log_step=self.last_log_step,
            sums={key: float(value) for key, value in self.sums.items()},
            counts=dict(self.counts),
            elapsed_s=self.wall_time(),
        )

    def restore(self, agent, batches, checkpoint: Checkpoint) -> None:
        """Loads ``agent``, the sampler's priorities, the RNG states and this state's fields from
        ``checkpoint``; one that does not fit the agent raises IncompatibleCheckpoint."""
        try:
            agent.loss.load_state_dict(checkpoint.loss)
            agent.optimizer.load_state_dict(checkpoint.optimizer)
        except (RuntimeError, ValueError, KeyError) as err:
            details = [line.strip() for line in str(err).splitlines() if line.strip()]
            raise IncompatibleCheckpoint(
                f"the step-{checkpoint.step} checkpoint does not fit this run's {type(agent.loss).__name__} "
                f"({details[-1] if details else type(err).__name__}): it was written by another version or "
                "another run; move the checkpoints away to start again, or choose another hydra.run.dir"
            ) from None
        batches.load_sampler_state(checkpoint.sampler)
        # map_location moved the RNG states to the device; the setters take CPU byte tensors
        torch.set_rng_state(checkpoint.rng_torch.cpu())
        if checkpoint.rng_cuda is not None and torch.cuda.is_available():
            torch.cuda.set_rng_state_all([rng.cpu() for rng in checkpoint.rng_cuda])
        self.step = checkpoint.step
        self.last_return = checkpoint.last_return
        self.last_score = checkpoint.last_score
        self.best_score = checkpoint.best_score
        self.last_log_step = checkpoint.last_log_step
        self.sums = dict(checkpoint.sums)
        self.counts = dict(checkpoint.counts)
        self.wall_time_base = checkpoint.elapsed_s
