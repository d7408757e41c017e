"""Actor and critic factories with Table A1's sizes, built from TorchRL modules."""

from __future__ import annotations

from collections.abc import Sequence

from tensordict.nn import NormalParamExtractor, TensorDictModule
from torch import nn
from torchrl.data.tensor_specs import Bounded, TensorSpec
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator

__all__ = ["HIDDEN", "make_actor", "make_critic"]

HIDDEN = (256, 256, 256)  # Table A1's hidden widths of the actor and of each critic


def make_actor(
    obs_dim: int,
    action_spec: TensorSpec,
    hidden: Sequence[int] = HIDDEN,
    *,
    observation_key: str = "observation",
) -> ProbabilisticActor:
    """SAC's tanh-Gaussian policy pi_theta(a|s) (Eq. 9), hidden [256, 256, 256] (Table A1).

    The MLP outputs (loc, scale) with scale = softplus(.) + 1e-4 (NormalParamExtractor),
    and the actor samples a TanhNormal bounded by ``action_spec``. It returns the
    sample's log-probability, which OSCARLoss reads.
    """
    if not isinstance(action_spec, Bounded):
        raise TypeError(f"action_spec must be a bounded spec, got {type(action_spec).__name__}")
    act_dim = action_spec.shape[-1]
    net = nn.Sequential(
        MLP(in_features=obs_dim, out_features=2 * act_dim, num_cells=list(hidden), activation_class=nn.ReLU),
        NormalParamExtractor(scale_mapping="biased_softplus_1.0", scale_lb=1e-4),
    )
    module = TensorDictModule(net, in_keys=[observation_key], out_keys=["loc", "scale"])
    return ProbabilisticActor(
        module,
        in_keys=["loc", "scale"],
        spec=action_spec,
        distribution_class=TanhNormal,
        distribution_kwargs={"low": action_spec.space.low, "high": action_spec.space.high},
        return_log_prob=True,
    )


def make_critic(
    obs_dim: int,
    act_dim: int,
    hidden: Sequence[int] = HIDDEN,
    *,
    observation_key: str = "observation",
    action_key: str = "action",
) -> ValueOperator:
    """A critic Q_phi(s, a) -> "state_action_value", hidden [256, 256, 256] (Table A1).

    OSCARLoss copies it ``num_qvalue_nets`` times with independent initialisations.
    """
    net = MLP(in_features=obs_dim + act_dim, out_features=1, num_cells=list(hidden), activation_class=nn.ReLU)
    return ValueOperator(net, in_keys=[observation_key, action_key], out_keys=["state_action_value"])
