import os
import subprocess
import sys
from pathlib import Path

import h5py
import pytest
import torch
from tensordict import TensorDict

ROOT = Path(__file__).resolve().parents[1]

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


def run_train(*overrides, env=None, timeout=300):
    """train.py as a user runs it: a subprocess in the repository root; ``env`` adds variables."""
    return subprocess.run(
        [sys.executable, str(ROOT / "train.py"), *overrides], cwd=ROOT, capture_output=True, text=True,
        timeout=timeout, env={**os.environ, **(env or {})},
    )


def write_raw(path, **arrays):
    """An HDF5 file holding exactly ``arrays``, valid or not."""
    with h5py.File(path, "w") as f:
        for key, value in arrays.items():
            f.create_dataset(key, data=value)
    return path
