"""A training run's state beside its networks, and its checkpoint round trip.

A checkpoint holds everything a resume needs: the loss module (actor, critics,
targets, temperature), the optimiser, the VAE and D_ood's generator seed (D_ood is
rebuilt bit for bit from them), a prioritized sampler's priorities, the RNG states, the step, the evaluation scalars
and the logging accumulators of the interval in progress. On CPU a resumed run
ends with the same metrics as an uninterrupted one.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import torch

from oscar_torchrl.manifold import StateVAE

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
    def start(cls, ref_scores, start_time: float, ood_seed: int, resumed: dict | None, device) -> RunState:
        """A fresh run's state, or a resumed one's VAE and D_ood seed (its other fields come with
        :meth:`restore`, once the agent exists)."""
        if resumed is None:
            return cls(ref_scores, start_time, ood_seed=ood_seed)
        return cls(
            ref_scores, start_time, vae=cls.vae_from_checkpoint(resumed, device), ood_seed=resumed["ood_seed"]
        )

    def wall_time(self) -> float:
        return self.wall_time_base + time.time() - self.start_time

    def record_evaluation(self, mean_return: float, score: float) -> None:
        self.last_return, self.last_score = mean_return, score
        self.best_score = max(self.best_score, score)

    def checkpoint(self, agent, batches) -> dict:
        """The checkpoint payload of ``agent`` and the batch source ``batches`` at this state."""
        vae = self.vae
        return {
            "step": self.step,
            "loss": agent.loss.state_dict(),
            "optimizer": agent.optimizer.state_dict(),
            "vae": vae.state_dict() if vae is not None else None,
            "vae_config": (
                {"state_dim": vae.state_dim, "latent_dim": vae.latent_dim, "hidden": list(vae.hidden)}
                if vae is not None
                else None
            ),
            "ood_seed": self.ood_seed,
            "sampler": batches.sampler_state(),  # a prioritized sampler's priorities
            "rng_torch": torch.get_rng_state(),
            "rng_cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else None,
            "scalars": {
                "last_return": self.last_return,
                "last_score": self.last_score,
                "best_score": self.best_score,
                "last_log_step": self.last_log_step,
            },
            "sums": {key: float(value) for key, value in self.sums.items()},
            "counts": dict(self.counts),
            "elapsed_s": self.wall_time(),
        }

    @staticmethod
    def vae_from_checkpoint(payload: dict, device) -> StateVAE | None:
        if payload.get("vae") is None:
            return None
        vae = StateVAE(**payload["vae_config"]).to(device)
        vae.load_state_dict(payload["vae"])
        return vae.eval()

    def restore(self, agent, batches, payload: dict) -> None:
        """Loads ``agent``, the sampler's priorities, the RNG states and this state's fields from a
        checkpoint payload."""
        agent.loss.load_state_dict(payload["loss"])
        agent.optimizer.load_state_dict(payload["optimizer"])
        batches.load_sampler_state(payload.get("sampler"))
        # map_location moved the RNG states to the device; the setters take CPU byte tensors
        torch.set_rng_state(payload["rng_torch"].cpu())
        if payload["rng_cuda"] is not None and torch.cuda.is_available():
            torch.cuda.set_rng_state_all([rng.cpu() for rng in payload["rng_cuda"]])
        scalars = payload["scalars"]
        self.step = payload["step"]
        self.last_return = scalars["last_return"]
        self.last_score = scalars["last_score"]
        self.best_score = scalars["best_score"]
        self.last_log_step = scalars["last_log_step"]
        self.sums = dict(payload["sums"])
        self.counts = dict(payload["counts"])
        self.wall_time_base = payload["elapsed_s"]
