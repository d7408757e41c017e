"""D4RL normalized scores: 100 * (return - REF_MIN) / (REF_MAX - REF_MIN)."""

from __future__ import annotations

import re

import numpy as np
import torch

from oscar_torchrl.tasks import ENVIRONMENTS

__all__ = ["D4RL_REF_SCORES", "env_family", "normalize_return", "normalized_score"]

#: D4RL's (random, expert) returns per env, read from the registry (oscar_torchrl.tasks)
D4RL_REF_SCORES = {env.name: (env.ref_min, env.ref_max) for env in ENVIRONMENTS.values()}


def env_family(env_name: str) -> str:
    """'halfcheetah' for 'halfcheetah', 'halfcheetah-medium-replay-v2', 'HalfCheetah-v5', ..."""
    key = re.sub(r"[^a-z0-9]", "", env_name.lower())
    for family in D4RL_REF_SCORES:
        if key.startswith(family):
            return family
    raise ValueError(f"no D4RL reference scores for env {env_name!r}; known: {sorted(D4RL_REF_SCORES)}")


def normalize_return(returns, ref_min: float, ref_max: float):
    """100 * (returns - ref_min) / (ref_max - ref_min), for any reference pair (D4RL's, Minari's).

    ``returns`` may be a float, a sequence, a numpy array or a tensor; the result
    has the same kind (floats for a float).
    """
    if isinstance(returns, torch.Tensor):
        returns = returns.double()
    elif np.isscalar(returns):
        returns = float(returns)
    else:
        returns = np.asarray(returns, dtype=np.float64)
    return 100.0 * (returns - ref_min) / (ref_max - ref_min)


def normalized_score(env_name: str, returns):
    """D4RL's normalized score, x100 as in the paper: 0 is random, 100 is expert."""
    return normalize_return(returns, *D4RL_REF_SCORES[env_family(env_name)])
