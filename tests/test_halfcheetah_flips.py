"""benchmarks/halfcheetah_flips.py: which episodes turn over, and the copy of a file without them."""

import importlib.util
import json
from pathlib import Path

import pytest
import torch
from conftest import make_ted

from oscar_torchrl.data.hdf5 import load_d4rl_hdf5, load_d4rl_metadata, save_d4rl_hdf5

_SCRIPT = Path(__file__).parents[1] / "benchmarks" / "halfcheetah_flips.py"
_spec = importlib.util.spec_from_file_location("halfcheetah_flips", _SCRIPT)
flips = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(flips)


def three_episodes(pitch=-1.6):
    """Three 16-step episodes; the cheetah's pitch is ``pitch`` at one step of the second (face down
    past pi/2 by default), and within 0.3 elsewhere."""
    data = make_ted(n=48, obs_dim=17, act_dim=6, episode_len=16)
    data["observation"][:, flips.PITCH] = 0.3 * torch.sin(torch.arange(48.0))
    data["observation"][20, flips.PITCH] = pitch
    data["observation"][:, 0] = 5.0  # another observation far above pi/2 does not count
    data["next", "observation"][:-1] = data["observation"][1:]  # contiguous, as a rollout records
    return data


def test_the_episode_whose_pitch_passes_half_pi_is_flagged():
    data = three_episodes()
    episode, flipped, returns = flips.flipped_episodes(data)
    assert flipped.tolist() == [False, True, False]
    assert episode.tolist() == [0] * 16 + [1] * 16 + [2] * 16
    reward = data["next", "reward"].reshape(-1).double()
    torch.testing.assert_close(returns, reward.reshape(3, 16).sum(-1))
    assert flips.flipped_episodes(three_episodes(pitch=-1.5))[1].tolist() == [False, False, False]


def test_the_copy_holds_the_other_episodes_and_says_what_it_dropped(tmp_path, capsys):
    source, out = tmp_path / "source.hdf5", tmp_path / "out.hdf5"
    data = three_episodes()
    save_d4rl_hdf5(data, source, {"note": "the source"})
    flips.drop_flipped(source, out)
    kept = load_d4rl_hdf5(out)
    assert kept.shape[0] == 32
    for key in ("observation", "action", ("next", "reward"), ("next", "observation"), ("next", "truncated")):
        expected = torch.cat([data.get(key)[:16], data.get(key)[32:]])
        assert torch.equal(kept.get(key), expected), key
    metadata = load_d4rl_metadata(out)
    assert metadata["transitions"] == 32
    assert metadata["note"].startswith("the source | source.hdf5") and "episodes [1]" in metadata["note"]
    flips.describe(out, None)
    assert "turned over: 0 episodes" in capsys.readouterr().out


@pytest.mark.slow
def test_a_run_dirs_rollouts_are_its_last_evaluation(tmp_path, capsys):
    """The policy is the checkpoint's and the env's seed the evaluation's: the returns printed are
    those the run's last evaluation recorded."""
    from conftest import run_train

    source, run_dir = tmp_path / "cheetah.hdf5", tmp_path / "run"
    save_d4rl_hdf5(three_episodes(), source)
    overrides = ["env=halfcheetah", "dataset=medium", f"dataset.path={source}", f"hydra.run.dir={run_dir}"]
    tiny = [
        "vae.steps=20",
        "vae.batch_size=16",
        "train.steps=40",
        "eval.every=40",
        "eval.episodes=2",
        "checkpoint.every=40",
    ]
    sizes = ["train.actor_hidden=[16,16]", "train.critic_hidden=[16,16]", "loss.num_random=2"]
    result = run_train(*overrides, *tiny, *sizes, "train.batch_size=16", "num_threads=1")
    assert result.returncode == 0, result.stderr[-3000:]
    summary = json.loads((run_dir / "summary.json").read_text())
    algo, step, rollouts = flips.policy_rollouts(run_dir, episodes=2)
    assert (algo, step, len(rollouts)) == ("oscar", 40, 2)
    assert sum(r for r, _ in rollouts) / 2 == pytest.approx(summary["final_return"], rel=1e-5)
    assert all(0 <= max_pitch < 10 for _, max_pitch in rollouts)
    flips.describe_policy(run_dir, episodes=2)
    assert "(oscar, step 40): " in capsys.readouterr().out
