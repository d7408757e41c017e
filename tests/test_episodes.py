"""The episodes of a dataset: their returns (IQL's reward scale, the generator's behaviour return)
and the nested subsets of dataset.max_transitions."""

import pytest
import torch
from conftest import make_ted

from oscar_torchrl.data.episodes import episode_ends, episode_returns, first_episodes


def contiguous(n, episode_len):
    """make_ted's layout with each transition starting where the last one ended."""
    data = make_ted(n=n, episode_len=episode_len)
    data["observation"][1:] = data["next", "observation"][:-1]
    return data


def test_first_episodes_cut_back_to_the_last_episode_end_and_nest():
    data = contiguous(100, 20)
    assert episode_ends(data).nonzero().squeeze(-1).tolist() == [19, 39, 59, 79, 99]
    for limit, kept in ((20, 20), (39, 20), (40, 40), (99, 80), (100, 100), (1000, 100)):
        subset = first_episodes(data, limit)
        assert subset.shape[0] == kept, limit
        assert (subset["observation"] == data["observation"][:kept]).all()  # a prefix: nested subsets
        assert subset["next", "done"][-1].item()  # whole episodes only
    with pytest.raises(ValueError, match="first 19 transitions hold no episode end"):
        first_episodes(data, 19)


def test_complete_episodes_are_those_that_terminate_or_reach_the_time_limit():
    data = contiguous(50, 20)  # two 20-step episodes cut short of a 25-step limit, and a trailing 10
    data["next", "terminated"][19] = True
    data["next", "done"] = data["next", "terminated"] | data["next", "truncated"]
    reward = data["next", "reward"].reshape(-1).double()
    all_returns = torch.stack([reward[:20].sum(), reward[20:40].sum(), reward[40:].sum()])
    torch.testing.assert_close(episode_returns(data), all_returns)
    torch.testing.assert_close(
        episode_returns(data, complete_only=True, max_episode_steps=25), all_returns[:1]
    )
    torch.testing.assert_close(
        episode_returns(data, complete_only=True, max_episode_steps=20), all_returns[:2]
    )
