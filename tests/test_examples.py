"""examples/torchrl_offline_recipe.py: OSCAR in a TorchRL-style offline recipe, run for a few hundred steps."""

import csv
import os
import subprocess
import sys

import pytest
from conftest import ROOT


@pytest.mark.slow
def test_the_torchrl_offline_recipe_trains_with_prioritized_replay_and_the_self_tuning_weight(tmp_path):
    result = subprocess.run(
        [
            sys.executable,
            str(ROOT / "examples" / "torchrl_offline_recipe.py"),
            "optim.gradient_steps=300",
            "model.hidden=[32,32]",
            "model.vae_steps=50",
            "replay_buffer.batch_size=64",
            "replay_buffer.prioritized=true",
            "loss.with_lagrange=true",
            "loss.lagrange_thresh=1",
            "loss.num_random=4",
            "optim.bc_steps=100",
            "logger.log_every=100",
            "logger.eval_every=300",
            "logger.eval_episodes=1",
            f"hydra.run.dir={tmp_path}",
        ],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=600,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    assert result.returncode == 0, result.stderr[-3000:]
    assert "step 300: normalized score" in result.stdout
    scalars = next(tmp_path.glob("OSCAR_*")) / "scalars"
    with open(scalars / "alpha_prime.csv") as handle:
        alpha_prime = [float(row[1]) for row in csv.reader(handle)]
    assert len(alpha_prime) == 3 and alpha_prime[-1] != 1.0  # logged every 100 steps, and tuned
    assert (scalars / "eval" / "normalized_score.csv").exists()
