"""The episodes of a dataset of transitions, and their returns."""

from __future__ import annotations

import numpy as np
import torch
from scipy.signal import lfilter
from tensordict import TensorDict

__all__ = ["discounted_returns", "episode_ends", "episode_index", "episode_returns", "first_episodes"]


def episode_ends(data: TensorDict) -> torch.Tensor:
    """Whether each transition ends an episode: ``("next", "done")`` is set or, as in IQL's own
    code, the next transition does not start from this one's next state (the loader drops a file's
    timeout rows when it stores no next observations, so those episodes end without a done flag)."""
    done = data.get(("next", "done")).reshape(-1).clone()
    observation, next_observation = data.get("observation"), data.get(("next", "observation"))
    done[:-1] |= (next_observation[:-1] != observation[1:]).any(-1)
    return done


def _index_from_ends(ends: torch.Tensor) -> torch.Tensor:
    ends = ends.long()
    return torch.cumsum(ends, 0) - ends


def episode_index(data: TensorDict) -> torch.Tensor:
    """The index of each transition's episode (0, 0, ..., 1, ...), as :func:`episode_ends` ends them."""
    return _index_from_ends(episode_ends(data))


def episode_returns(
    data: TensorDict, *, complete_only: bool = False, max_episode_steps: int = 1000
) -> torch.Tensor:
    """The undiscounted return of each episode in ``data`` (float64), in order.

    A trailing segment counts as an episode. With ``complete_only``, only the episodes that
    terminate or reach ``max_episode_steps`` are kept: those a recording cut short are left out.
    """
    reward = data.get(("next", "reward")).reshape(-1).double()
    ends = episode_ends(data)
    episode = _index_from_ends(ends)
    count = int(episode[-1]) + 1
    returns = torch.zeros(count, dtype=torch.float64).index_add_(0, episode, reward)
    if not complete_only:
        return returns
    lengths = torch.zeros(count, dtype=torch.long).index_add_(0, episode, torch.ones_like(episode))
    terminated = torch.zeros(count, dtype=torch.bool)
    last = ends.nonzero().squeeze(-1)
    terminated[episode[last]] = data.get(("next", "terminated")).reshape(-1)[last]
    return returns[terminated | (lengths >= max_episode_steps)]


def discounted_returns(data: TensorDict, gamma: float) -> torch.Tensor:
    """Each transition's discounted return to its episode's end, sum_k gamma^k r_(t+k) (float64):
    the Monte-Carlo value of the behaviour policy at the dataset's (s, a) pairs, against which the
    critics' Q on the data reads as over- or under-estimation. An episode that a time limit or the
    recording cut is not continued past its last transition, so there it is a lower bound."""
    reward = data.get(("next", "reward")).reshape(-1).double().numpy()
    bounds = np.flatnonzero(episode_ends(data).numpy()) + 1
    if bounds.size == 0 or bounds[-1] != reward.size:  # a trailing segment counts as an episode
        bounds = np.append(bounds, reward.size)
    returns = np.empty_like(reward)
    for start, stop in zip(np.r_[0, bounds[:-1]], bounds):
        # G_t = r_t + gamma G_(t+1), run backwards over the episode
        returns[start:stop] = lfilter([1.0], [1.0, -gamma], reward[start:stop][::-1])[::-1]
    return torch.from_numpy(returns)


def first_episodes(data: TensorDict, max_transitions: int) -> TensorDict:
    """The first ``max_transitions`` transitions of ``data``, cut back to the last episode end among
    them, so that nested subsets of one file differ only in their size. Raises ValueError when they
    hold no episode end."""
    if max_transitions >= data.shape[0]:
        return data
    ends = episode_ends(data)[:max_transitions].nonzero().squeeze(-1)
    if ends.numel() == 0:
        raise ValueError(f"its first {max_transitions:,} transitions hold no episode end")
    return data[: int(ends[-1]) + 1]
