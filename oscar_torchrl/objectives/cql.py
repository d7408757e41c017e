"""CQLHLoss: CQL(H), the loss family's Eq. 8 at the dataset's own states (``algo=cql``)."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torch import Tensor

from oscar_torchrl.objectives.conservative import ConservativeLoss

__all__ = ["CQLHLoss"]


class CQLHLoss(ConservativeLoss):
    r"""CQL(H): :class:`ConservativeLoss` with Eq. 8 at the dataset's states instead of D_ood's.

    For each critic k the conservative term is

    .. math::

        \mathbb{E}_{s\sim D}\Big[\log \tfrac{1}{M}\sum_{j=1}^{M} e^{Q_k(s,a_j) - \log w(a_j|s)}\Big]
        - \mathbb{E}_{D} Q_k(s,a),

    with the same M = 2N importance-weighted samples as OSCAR (N uniform, N current-policy
    actions at s), the same critics, TD target (Eq. 3), actor (Eq. 9) and temperature. Only the
    states differ, which isolates what OSCAR changes.

    With ``next_state_actions=True`` the logsumexp also runs over N current-policy actions drawn
    at the next state s', evaluated at s and weighted by pi(a'|s') (detached), as in reference
    CQL, d3rlpy and CORL; M is then 3N. Those implementations leave out the constant log M, which
    changes the reported value but no gradient. ``q_conservative`` reports Q at the dataset's states with
    current-policy actions (there are no OOD states).

    Keyword Args:
        beta: CQL's conservative weight (5: d3rlpy's and CORL's locomotion setting).
        next_state_actions: add the N next-state policy samples (default False).
        Every other argument is :class:`ConservativeLoss`'s and :class:`SACNLoss`'s.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> from oscar_torchrl import CQLHLoss, make_actor, make_critic
        >>> loss = CQLHLoss(make_actor(3, Bounded(-1.0, 1.0, (2,)), (32,)), make_critic(3, 2, (32,)),
        ...                 beta=5.0, next_state_actions=True)
        >>> loss.make_value_estimator(gamma=0.99)
        >>> data = TensorDict({
        ...     "observation": torch.randn(8, 3), "action": torch.rand(8, 2) * 2 - 1,
        ...     ("next", "observation"): torch.randn(8, 3), ("next", "reward"): torch.randn(8, 1),
        ...     ("next", "done"): torch.zeros(8, 1, dtype=torch.bool),
        ...     ("next", "terminated"): torch.zeros(8, 1, dtype=torch.bool)}, [8])
        >>> inputs, actions, log_weight = loss.conservative_samples(data)  # M = 3N = 30 samples a state
        >>> actions.shape, log_weight.shape
        (torch.Size([30, 8, 2]), torch.Size([30, 8]))
        >>> bool(torch.isfinite(loss(data)["loss_conservative"]))
        True
    """

    def __init__(
        self, actor_network, qvalue_network, *, beta: float = 5.0, next_state_actions: bool = False, **kwargs
    ) -> None:
        super().__init__(actor_network, qvalue_network, beta=beta, **kwargs)
        self.next_state_actions = bool(next_state_actions)

    @property
    def sample_state_keys(self) -> list[NestedKey]:
        """The next states, with ``next_state_actions``; the dataset's own states are SAC's."""
        return [("next", self.tensor_keys.observation)] if self.next_state_actions else []

    def conservative_inputs(self, batch: TensorDictBase) -> TensorDictBase:
        """The dataset's own states (in the batch's other inputs)."""
        return self.state_inputs(batch)

    def conservative_samples(self, batch: TensorDictBase) -> tuple[TensorDictBase, Tensor, Tensor]:
        """ConservativeLoss's samples, then with ``next_state_actions`` N policy actions drawn at s'
        (weighted by pi(a'|s'), detached)."""
        inputs, actions, log_weight = super().conservative_samples(batch)
        if not self.next_state_actions:
            return inputs, actions, log_weight
        with torch.no_grad():
            next_action, next_log_prob = self.policy_sample(
                self.state_inputs(batch.get("next")), (self.num_random,)
            )
        return inputs, torch.cat([actions, next_action]), torch.cat([log_weight, next_log_prob])
