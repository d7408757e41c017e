"""The episodes of a dataset: their returns (IQL's reward scale, the generator's behaviour return)
and the nested subsets of dataset.max_transitions."""

import pytest
import torch
from conftest import make_ted

from oscar_torchrl.data.episodes import discounted_returns, episode_ends, episode_returns, first_episodes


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


def test_discounted_returns_run_to_each_episodes_end():
    data = contiguous(5, 3)  # an episode of 3 steps, then a trailing segment of 2
    data["next", "reward"] = torch.tensor([[1.0], [1.0], [1.0], [2.0], [4.0]])
    returns = discounted_returns(data, gamma=0.5)
    # 1 + 0.5 + 0.25, 1 + 0.5, 1; then 2 + 0.5 * 4, 4: the first episode's sum stops at its end
    torch.testing.assert_close(returns, torch.tensor([1.75, 1.5, 1.0, 4.0, 4.0], dtype=torch.float64))
    # against the sum written out, on episodes of 20 with random rewards
    data = contiguous(60, 20)
    reward = data["next", "reward"].reshape(-1).double()
    slow = [sum(0.9**k * reward[t + k] for k in range(20 - t % 20)) for t in range(60)]
    torch.testing.assert_close(discounted_returns(data, gamma=0.9), torch.stack(slow))
