"""CQLHLoss: CQL(H) on OSCARLoss's machinery, Eq. 8 at the dataset's states (``algo=cql``)."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torch import Tensor

from oscar_torchrl.objectives.oscar import OSCARLoss

__all__ = ["CQLHLoss"]


class CQLHLoss(OSCARLoss):
    r"""CQL(H) on OSCARLoss's machinery: Eq. 8 taken at the dataset's states instead of D_ood's.

    For each critic k the conservative term is

    .. math::

        \mathbb{E}_{s\sim D}\Big[\log \tfrac{1}{M}\sum_{j=1}^{M} e^{Q_k(s,a_j) - \log w(a_j|s)}\Big]
        - \mathbb{E}_{D} Q_k(s,a),

    with the same M = 2N importance-weighted samples as OSCAR (N uniform, N
    current-policy actions at s), the same critics, TD target, actor and
    temperature. Only the states differ, which isolates what OSCAR changes.
    ``beta`` is CQL's conservative weight (d3rlpy's and CORL's locomotion setting: 5).

    With ``next_state_actions=True`` the logsumexp also runs over N current-policy
    actions drawn at the next state s', evaluated at s and weighted by
    pi(a'|s') (detached), as in reference CQL, d3rlpy and CORL; M is then 3N.
    Those implementations leave out the constant log M, which changes the
    reported value but no gradient. ``q_ood`` reports Q at the dataset's states
    with current-policy actions (there are no OOD states).

    Keyword Args:
        next_state_actions: add the N next-state policy samples (default False).
        All other arguments are OSCARLoss's; ``ood_observation`` is not read.
    """

    def __init__(self, actor_network, qvalue_network, *, next_state_actions: bool = False, **kwargs) -> None:
        self.next_state_actions = bool(next_state_actions)
        super().__init__(actor_network, qvalue_network, **kwargs)

    def _needs_conservative_states(self) -> bool:
        return False

    def conservative_inputs(self, tensordict: TensorDictBase) -> TensorDictBase:
        return self._inputs(tensordict)

    def conservative_action_samples(
        self, inputs: TensorDictBase, tensordict: TensorDictBase
    ) -> tuple[Tensor, Tensor]:
        actions, log_weight = super().conservative_action_samples(inputs, tensordict)
        if not self.next_state_actions:
            return actions, log_weight
        with torch.no_grad():
            next_action, next_log_prob = self._policy(
                self._inputs(tensordict.get("next")), (self.num_random,)
            )
        return torch.cat([actions, next_action]), torch.cat([log_weight, next_log_prob])
