"""How far a soft critic's Q lies from the soft return of the policy it values: REDQ's normalized
estimation bias (Chen et al. 2021), on episodes of the stochastic policy.

A SAC-family critic learns the soft Q of Eq. 3's target, y = r + gamma (Q'(s', a') - tau log pi(a'|s')),
a' ~ pi. Unrolled along an episode of the stochastic policy, its Monte Carlo estimate at (s_t, a_t) is

    G_t = r_t + gamma (G_{t+1} - tau log pi(a_{t+1} | s_{t+1})),

with no bonus at the first step (a_t is given) and G = 0 after a termination. Comparing Q with G, not
with the data's return, keeps the temperature out of the comparison: both carry the same entropy part.
A truncated episode (the time limit) of T steps lacks its tail, gamma^(T-t) V(s_T) in G_t, so only
its states with gamma^(T-t) <= ``tolerance`` (t <= T - :func:`truncation_margin`) are kept: their
returns miss at most ``tolerance`` times a state's value.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from torch import Tensor
from torchrl.objectives.value.functional import reward2go

__all__ = ["BIAS_KEYS", "Q_BIAS", "soft_returns", "truncation_margin", "estimation_bias"]

#: :func:`estimation_bias`'s results: the mean normalized bias, its spread over the states, the mean
#: soft return and the number of states kept
Q_BIAS, Q_BIAS_STD, SOFT_RETURN, BIAS_STATES = BIAS_KEYS = (
    "q_bias",
    "q_bias_std",
    "soft_return",
    "bias_states",
)


def soft_returns(rewards: Tensor, log_probs: Tensor, temperature: float, gamma: float) -> Tensor:
    """G_t of one episode (the module's docstring), for each step t.

    Args:
        rewards: (T,) the rewards r_t.
        log_probs: (T,) log pi(a_t | s_t) of the episode's own actions (the first is not used).
        temperature: tau (0 for a target without the entropy term).
        gamma: the discount.

    Returns:
        (T,) the soft returns, as if the episode ended after its last step.
    """
    bonus = torch.zeros_like(rewards)
    bonus[:-1] = -gamma * temperature * log_probs[1:]  # the next action's, discounted once more
    soft = (rewards + bonus).unsqueeze(-1)
    done = torch.zeros_like(soft, dtype=torch.bool)
    done[-1] = True
    return reward2go(soft, done, gamma).squeeze(-1)


def truncation_margin(gamma: float, tolerance: float = 0.01) -> int:
    """The fewest steps k between a state and a truncation for which its return's missing tail is
    discounted by gamma^k <= ``tolerance``: 459 at gamma 0.99."""
    return math.ceil(math.log(tolerance) / math.log(gamma))


@torch.no_grad()
def estimation_bias(loss, episodes: Sequence[TensorDictBase], *, tolerance: float = 0.01) -> dict[str, float]:
    """REDQ's normalized bias of ``loss``'s critics on ``episodes`` of its stochastic policy.

    At each kept (s_t, a_t), (Q(s_t, a_t) - G_t) / mean |G| with Q the mean over the critics (as REDQ
    reports an ensemble) and G from :func:`soft_returns` at the temperature and discount of the
    loss's target (``target_temperature``: 0 with ``deterministic_backup``, or with ``max_q_backup``,
    whose max over actions makes the critic no estimate of Q^pi: its bias then holds the max's
    optimism). A terminated episode keeps every state; a truncated one of T steps its first
    T - :func:`truncation_margin` + 1. The episodes may be on another device than the loss (an
    evaluation env on the CPU): each is moved to the loss's.

    Args:
        loss: a :class:`~oscar_torchrl.objectives.SACNLoss` (or subclass) with its value estimator made.
        episodes: rollouts of its actor, one TensorDict of shape (T,) each, holding the actor's
            log-prob key and ("next", reward / terminated).

    Returns:
        :data:`BIAS_KEYS`: ``q_bias`` (the mean), ``q_bias_std`` (its spread over the states),
        ``soft_return`` (mean G) and ``bias_states`` (how many were kept); ``bias_states`` alone
        when none was (every episode truncated within the margin).
    """
    keys = loss.tensor_keys
    gamma = float(loss.value_estimator.gamma)
    temperature = loss.target_temperature.item()
    margin = truncation_margin(gamma, tolerance)
    device = loss.log_alpha.device
    q_values, returns = [], []
    for episode in episodes:
        rewards = episode.get(("next", keys.reward)).reshape(-1).double()
        log_probs = episode.get(keys.log_prob).reshape(-1).double()
        terminated = episode.get(("next", keys.terminated))[-1].item()
        kept = len(rewards) if terminated else len(rewards) - margin + 1
        if kept <= 0:
            continue
        returns.append(soft_returns(rewards, log_probs, temperature, gamma)[:kept])
        head = episode[:kept].to(device)
        q = loss.critic_values(loss.state_inputs(head), head.get(keys.action))
        q_values.append(q.mean(0).reshape(-1).double().cpu())
    if not returns:
        return {"bias_states": 0}
    q, g = torch.cat(q_values), torch.cat(returns)
    bias = (q - g) / g.abs().mean().clamp_min(torch.finfo(torch.float64).tiny)
    return {
        "q_bias": bias.mean().item(),
        "q_bias_std": bias.std().item() if bias.numel() > 1 else 0.0,
        "soft_return": g.mean().item(),
        "bias_states": int(bias.numel()),
    }
