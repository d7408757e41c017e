"""D4RL normalized scores: 100 * (return - REF_MIN) / (REF_MAX - REF_MIN)."""
from __future__ import annotations

import re

import numpy as np
import torch

__all__ = ["D4RL_REF_SCORES", "env_family", "normalized_score"]

# D4RL's references for the MuJoCo locomotion tasks (the same for v0-v2).
D4RL_REF_SCORES = {
    "halfcheetah": (-280.178953, 12135.0),
    "hopper": (-20.272305, 3234.3),
    "walker2d": (1.629008, 4592.3),
}


def env_family(env_name: str) -> str:
    """'halfcheetah' for 'halfcheetah', 'halfcheetah-medium-replay-v2', 'HalfCheetah-v5', ..."""
    key = re.sub(r"[^a-z0-9]", "", env_name.lower())
    for family in D4RL_REF_SCORES:
        if key.startswith(family):
            return family
    raise ValueError(
        f"no D4RL reference scores for env {env_name!r}; known: {sorted(D4RL_REF_SCORES)}"
    )


def normalized_score(env_name: str, returns):
    """D4RL's normalized score, x100 as in the paper: 0 is random, 100 is expert.

    ``returns`` may be a float, a sequence, a numpy array or a tensor; the result
    has the same kind (floats for a float).
    """
    low, high = D4RL_REF_SCORES[env_family(env_name)]
    if isinstance(returns, torch.Tensor):
        return 100.0 * (returns.double() - low) / (high - low)
    if np.isscalar(returns):
        return 100.0 * (float(returns) - low) / (high - low)
    return 100.0 * (np.asarray(returns, dtype=np.float64) - low) / (high - low)
