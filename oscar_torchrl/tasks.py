"""The D4RL locomotion tasks: each environment's Gymnasium id and reference scores, and the dataset types.

The one registry of these facts: evaluation (:mod:`oscar_torchrl.envs`), normalized
scores (:mod:`oscar_torchrl.data.scores`) and the trainer's ``env`` and ``dataset``
config groups read it.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["DATASET_TYPES", "ENVIRONMENTS", "Environment"]


@dataclass(frozen=True)
class Environment:
    name: str  # D4RL's name: halfcheetah
    gym_id: str  # the Gymnasium MuJoCo env it is evaluated (and its bundled datasets generated) in
    ref_min: float  # D4RL's random and expert returns (the same for v0-v2): normalized 0 and 100
    ref_max: float


ENVIRONMENTS = {
    env.name: env
    for env in (
        Environment("halfcheetah", "HalfCheetah-v5", -280.178953, 12135.0),
        Environment("hopper", "Hopper-v5", -20.272305, 3234.3),
        Environment("walker2d", "Walker2d-v5", 1.629008, 4592.3),
    )
}

#: D4RL's dataset types for the locomotion environments
DATASET_TYPES = ("random", "medium", "medium-replay", "full-replay", "medium-expert", "expert")
