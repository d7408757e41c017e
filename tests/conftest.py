import os

import pytest
import torch
from tensordict import TensorDict

os.environ.setdefault("RL_WARNINGS", "False")
torch.set_num_threads(min(2, torch.get_num_threads()))


def make_ted(n=64, obs_dim=5, act_dim=2, seed=0, episode_len=16):
    """A small TED-layout dataset with episodes of ``episode_len`` steps ending in timeouts."""
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(n, obs_dim, generator=g)
    truncated = torch.zeros(n, 1, dtype=torch.bool)
    truncated[episode_len - 1 :: episode_len] = True
    terminated = torch.zeros(n, 1, dtype=torch.bool)
    return TensorDict(
        {
            "observation": obs,
            "action": torch.rand(n, act_dim, generator=g) * 2 - 1,
            "next": {
                "observation": torch.randn(n, obs_dim, generator=g),
                "reward": torch.randn(n, 1, generator=g),
                "done": terminated | truncated,
                "terminated": terminated,
                "truncated": truncated,
            },
        },
        batch_size=[n],
    )


@pytest.fixture
def ted():
    return make_ted()
