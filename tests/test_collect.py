"""The D4RL-style dataset generator on a tiny budget."""

import pytest
import torch
from omegaconf import OmegaConf

from oscar_torchrl import load_d4rl_hdf5, load_d4rl_metadata
from oscar_torchrl.tools.collect import DATASET_TYPES, CollectConfig, collect


def check_episodes(data, max_len=1000):
    """Terminals and timeouts are consistent and every episode lasts at most ``max_len`` steps."""
    terminated = data["next", "terminated"].squeeze(-1)
    truncated = data["next", "truncated"].squeeze(-1)
    done = data["next", "done"].squeeze(-1)
    assert not (terminated & truncated).any()
    assert torch.equal(done, terminated | truncated)
    ends = done.nonzero().squeeze(-1)
    assert ends.numel() > 0 and ends[-1] == data.shape[0] - 1  # the recording ends an episode
    lengths = torch.diff(torch.cat([torch.tensor([-1]), ends]))
    assert lengths.max() <= max_len
    # within an episode, s' of one step is s of the next
    inside = ~done[:-1]
    assert torch.equal(data["next", "observation"][:-1][inside], data["observation"][1:][inside])
    return lengths


@pytest.fixture(scope="module")
def hopper_files(tmp_path_factory):
    out_dir = tmp_path_factory.mktemp("gen")
    cfg = OmegaConf.structured(
        CollectConfig(
            env="hopper",
            dataset="all",
            sac_steps=750,
            init_random_steps=300,
            rollout_steps=600,
            frames_per_batch=200,
            eval_every=400,
            eval_episodes=1,
            hidden=[32, 32],
            medium_score=1.0,
            out_dir=str(out_dir),
        )
    )
    return collect(cfg)


@pytest.mark.slow
def test_every_type_is_written_in_d4rl_layout(hopper_files):
    assert set(hopper_files) == set(DATASET_TYPES)
    for kind, path in hopper_files.items():
        assert path.name == f"hopper-{kind}-v5.hdf5"
        data = load_d4rl_hdf5(path)
        check_episodes(data)
        metadata = load_d4rl_metadata(path)
        assert metadata["env_id"] == "Hopper-v5" and metadata["dataset_type"] == kind
        assert metadata["transitions"] == data.shape[0]
        assert "not one of D4RL's files" in metadata["note"] and metadata["generator"].startswith(
            "oscar_torchrl "
        )
        assert isinstance(metadata["behaviour_return"], float)
    sizes = {kind: load_d4rl_hdf5(p).shape[0] for kind, p in hopper_files.items()}
    assert sizes["random"] == sizes["medium"] == sizes["expert"] == sizes["medium-expert"] == 600
    # the collector rounds 750 up to whole batches of 200: the buffer holds all 800, in order
    assert sizes["full-replay"] == 800 and sizes["medium-replay"] <= 800
    assert load_d4rl_metadata(hopper_files["expert"])["sac_steps"] == 800
    # a falling hopper terminates: true terminals are recorded
    assert load_d4rl_hdf5(hopper_files["random"])["next", "terminated"].any()


@pytest.mark.slow
def test_timeouts_at_the_1000_step_limit(tmp_path):
    cfg = OmegaConf.structured(
        CollectConfig(
            env="halfcheetah", dataset="random", rollout_steps=2500, hidden=[16], out=str(tmp_path / "r.hdf5")
        )
    )
    data = load_d4rl_hdf5(collect(cfg)["random"])
    lengths = check_episodes(data)
    assert lengths.tolist() == [1000, 1000, 500]
    assert not data["next", "terminated"].any()
    assert data["next", "truncated"].squeeze(-1).nonzero().squeeze(-1).tolist() == [999, 1999, 2499]


def test_unknown_type_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match="unknown dataset type 'mediocre'"):
        collect(OmegaConf.structured(CollectConfig(dataset="mediocre", out_dir=str(tmp_path))))


def test_behaviour_return_counts_complete_episodes_only():
    from tensordict import TensorDict

    from oscar_torchrl.tools.collect import cut_episode, mean_episode_return

    n = 2500  # two 1000-step timeouts, then 500 steps cut by the end of the recording
    truncated = torch.zeros(n, 1, dtype=torch.bool)
    truncated[[999, 1999]] = True
    terminated = torch.zeros(n, 1, dtype=torch.bool)
    states = torch.arange(n + 1.0).unsqueeze(-1)  # each step starts where the last ended
    data = TensorDict(
        {
            "observation": states[:-1],
            "next": {
                "observation": states[1:],
                "reward": torch.ones(n, 1),
                "terminated": terminated,
                "truncated": truncated,
                "done": truncated.clone(),
            },
        },
        [n],
    )
    assert mean_episode_return(cut_episode(data)) == 1000.0
    terminated[2099] = True  # a terminated short episode counts
    data["next", "done"] = terminated | truncated
    assert mean_episode_return(cut_episode(data)) == pytest.approx((1000 + 1000 + 100) / 3)
