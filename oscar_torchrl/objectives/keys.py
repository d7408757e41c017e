"""The loss family's tensordict keys: SACNLoss's accepted keys (TorchRL's ``_AcceptedKeys``, which
OSCARLoss extends with its OOD states), the keys read off the actor, and what SAC's terms read."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from tensordict.nn import composite_lp_aggregate
from tensordict.utils import NestedKey

from oscar_torchrl.data.buffers import PRIORITY_KEY

__all__ = ["SACNKeys", "actor_in_keys", "keys_from_actor", "sac_in_keys"]


@dataclass
class SACNKeys:
    """Configurable tensordict keys, set with ``loss.set_keys(name=key)``.

    The observation, action and log-prob keys default to the actor's, as in TorchRL's SACLoss:
    its one input key that the critic reads too, its sample key and its log-prob key
    (:func:`keys_from_actor`).

    Attributes:
        observation: dataset states s (and, under "next", s'). Defaults to ``"observation"``.
        action: dataset actions a. Defaults to ``"action"``.
        reward, done, terminated: read under "next". ``terminated`` stops bootstrapping; a
            truncation does not.
        value: the next-state value written for the value estimator.
        state_action_value: the critic's output key.
        log_prob: where ``actor_loss``'s metadata carries log pi(a|s) for ``alpha_loss``.
            Defaults to SACLoss's (``"sample_log_prob"`` or ``"action_log_prob"``).
        priority: where the per-sample TD error is written (for prioritized replay).
        priority_weight: importance weights read for prioritized replay.
    """

    observation: NestedKey = "observation"
    action: NestedKey = "action"
    reward: NestedKey = "reward"
    done: NestedKey = "done"
    terminated: NestedKey = "terminated"
    value: NestedKey = "state_value"
    state_action_value: NestedKey = "state_action_value"
    log_prob: NestedKey | None = None
    priority: NestedKey = PRIORITY_KEY
    priority_weight: NestedKey = "priority_weight"

    def __post_init__(self):
        if self.log_prob is None:
            self.log_prob = "sample_log_prob" if composite_lp_aggregate(nowarn=True) else "action_log_prob"


def keys_from_actor(
    actor_network, critic_in_keys: Sequence[NestedKey], observation: NestedKey
) -> dict[str, NestedKey]:
    """The ``set_keys`` an actor implies: the action and log-prob keys from its own, as TorchRL's
    SACLoss takes them, and the observation from an actor with one input (other than
    ``observation``, the current key) that the critic reads too."""
    keys = {}
    samples = list(getattr(actor_network, "dist_sample_keys", None) or [])
    log_probs = list(getattr(actor_network, "log_prob_keys", None) or [])
    if len(samples) == 1:
        keys["action"] = samples[0]
    if len(log_probs) == 1:
        keys["log_prob"] = log_probs[0]
    inputs = list(actor_network.in_keys)
    if len(inputs) == 1 and inputs[0] in critic_in_keys and observation not in inputs:
        keys["observation"] = inputs[0]  # an actor of the observation alone: that is its one input
    return keys


def sac_in_keys(tensor_keys: SACNKeys, context_keys: Sequence[NestedKey]) -> list[NestedKey]:
    """What SAC's TD target, critics and actor read: the states and the context, the action, and
    under "next" the states, the context, the reward and the done flags."""
    inputs = [tensor_keys.observation, *context_keys]
    done = (tensor_keys.reward, tensor_keys.done, tensor_keys.terminated)
    return list(dict.fromkeys([*inputs, tensor_keys.action, *[("next", key) for key in (*inputs, *done)]]))


def actor_in_keys(tensor_keys: SACNKeys, context_keys: Sequence[NestedKey]) -> list[NestedKey]:
    """What the actor's losses read: the states, the actions and the context."""
    return list(dict.fromkeys([tensor_keys.observation, tensor_keys.action, *context_keys]))
