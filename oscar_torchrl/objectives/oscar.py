"""OSCARLoss: SAC with an ensemble of critics and Eq. 8 at D_ood's states (Eq. 3, 8, 9)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

from tensordict import TensorDictBase
from tensordict.utils import NestedKey

from oscar_torchrl.data.buffers import OOD_KEY
from oscar_torchrl.objectives.conservative import ConservativeLoss

__all__ = ["APPENDIX_B", "OSCARLoss", "Preset", "appendix_b"]


class Preset(NamedTuple):
    """OSCAR's two knobs for a kind of dataset: the OOD distance of Eq. 2 and Eq. 8's weight."""

    alpha: float
    beta: float


#: Appendix B's presets by dataset type: alpha 0.005 and beta 5 for medium-expert and expert, alpha
#: 0.01 and beta 0.5 for every other dataset (None). OSCARLoss's ``beta`` and OODStateTransform's
#: ``alpha`` default to the last; the trainer's ood.alpha and loss.beta to the dataset's.
APPENDIX_B: dict[str | None, Preset] = {
    "medium-expert": Preset(alpha=0.005, beta=5.0),
    "expert": Preset(alpha=0.005, beta=5.0),
    None: Preset(alpha=0.01, beta=0.5),
}


def appendix_b(dataset: str | None) -> Preset:
    """Appendix B's preset for a dataset type (``medium-replay``, ...): its own, or every other one's."""
    return APPENDIX_B.get(dataset, APPENDIX_B[None])


class OSCARLoss(ConservativeLoss):
    r"""OSCAR's loss: :class:`ConservativeLoss` with Eq. 8 at the OOD states of D_ood (Eq. 3, 8, 9).

    The conservative states are the batch's ``("ood", "observation")`` (``ood_observation``,
    e.g. written by an :class:`~oscar_torchrl.OODStateTransform`), in the batch's other inputs
    (a goal, ...). With ``beta=0`` the losses are exactly TorchRL's ``SACLoss(loss_function="l2")``
    with ``num_qvalue_nets`` critics (the paper's beta = 0 ablation), at its cost; the OOD states
    are still required (the loss's keys are those of every beta). Every argument is :class:`ConservativeLoss`'s and
    :class:`SACNLoss`'s (Table A1: 3 critics, N = 10), ``beta`` defaulting to Appendix B's 0.5
    (:data:`APPENDIX_B`, the preset of every dataset but medium-expert and expert).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torch import nn
        >>> from torchrl.data import Bounded
        >>> from torchrl.modules import MLP, ValueOperator
        >>> from oscar_torchrl import OSCARLoss, make_actor, make_critic
        >>> spec = Bounded(-1.0, 1.0, (2,))
        >>> loss = OSCARLoss(make_actor(3, spec, (32,)), make_critic(3, 2, (32,)), beta=0.5)
        >>> loss.make_value_estimator(gamma=0.99)
        >>> data = TensorDict({
        ...     "observation": torch.randn(8, 3), "action": torch.rand(8, 2) * 2 - 1,
        ...     ("ood", "observation"): torch.randn(8, 3),
        ...     ("next", "observation"): torch.randn(8, 3), ("next", "reward"): torch.randn(8, 1),
        ...     ("next", "done"): torch.zeros(8, 1, dtype=torch.bool),
        ...     ("next", "terminated"): torch.zeros(8, 1, dtype=torch.bool)}, [8])
        >>> out = loss(data)
        >>> sorted(k for k in out.keys() if k.startswith("loss_"))
        ['loss_actor', 'loss_alpha', 'loss_conservative', 'loss_qvalue']

        The same call with keyword arguments (TorchRL's dispatch), and the actor
        stepped on its own:

        >>> loss_qvalue, loss_conservative, *rest = loss(
        ...     observation=data["observation"], action=data["action"],
        ...     ood_observation=data["ood", "observation"],
        ...     next_observation=data["next", "observation"], next_reward=data["next", "reward"],
        ...     next_done=data["next", "done"], next_terminated=data["next", "terminated"])
        >>> loss_actor, metadata = loss.actor_loss(data)
        >>> loss_actor.backward()

        A user's own critic, here with LayerNorm (evaluated by vmap over its
        functional call):

        >>> critic = ValueOperator(
        ...     MLP(in_features=5, out_features=1, num_cells=[32], norm_class=nn.LayerNorm,
        ...         norm_kwargs={"normalized_shape": 32}),
        ...     in_keys=["observation", "action"])
        >>> loss = OSCARLoss(make_actor(3, spec, (32,)), critic, num_qvalue_nets=2)
        >>> loss.make_value_estimator(gamma=0.99)
        >>> bool(torch.isfinite(loss(data)["loss_qvalue"]))
        True
    """

    @dataclass
    class _AcceptedKeys(ConservativeLoss._AcceptedKeys):
        """SACNLoss's keys and ``ood_observation``: the OOD states from D_ood (``("ood", "observation")``)."""

        ood_observation: NestedKey = OOD_KEY

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys

    def __init__(
        self, actor_network, qvalue_network, *, beta: float = APPENDIX_B[None].beta, **kwargs
    ) -> None:
        super().__init__(actor_network, qvalue_network, beta=beta, **kwargs)

    @property
    def sample_state_keys(self) -> list[NestedKey]:
        """``ood_observation``."""
        return [self.tensor_keys.ood_observation]

    def conservative_inputs(self, batch: TensorDictBase) -> TensorDictBase:
        """The inputs at which Eq. 8 pushes Q down: D_ood's states in the batch's other inputs."""
        ood = batch.get(self.tensor_keys.ood_observation)
        return self.inputs_at(batch, ood.reshape(-1, ood.shape[-1]))
