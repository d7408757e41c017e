"""iql: torchrl.objectives.IQLLoss (Kostrikov et al., 2021), with the IQL paper's locomotion settings."""

from __future__ import annotations

from dataclasses import dataclass, field

from tensordict import TensorDict
from torch import nn
from torchrl.modules import MLP, ValueOperator
from torchrl.objectives import IQLLoss

from oscar_torchrl.data.episodes import episode_returns
from oscar_torchrl.modules.actor_critic import make_actor, make_critic
from oscar_torchrl.train.algorithms.base import Agent, Algorithm, parameters
from oscar_torchrl.train.config import (
    ConfigError,
    RunConfig,
    check_rates,
    finite_positive,
)

__all__ = ["IQL", "IQLConfig", "IQLRunConfig"]


@dataclass
class IQLConfig:
    expectile: float = 0.7
    temperature: float = 3.0  # the inverse temperature of advantage-weighted regression
    value_lr: float = 3e-4
    scale_rewards: bool = True  # rewards x 1000 / (max - min episode return), training data only


@dataclass
class IQLRunConfig(RunConfig):
    iql: IQLConfig = field(default_factory=IQLConfig)


class IQL(Algorithm):
    """torchrl's IQLLoss with a state-value network and 2 critics; rewards scaled by
    1000 / (max - min episode return)."""

    name = "iql"
    run_config = IQLRunConfig
    loss_keys = ("loss_qvalue", "loss_value", "loss_actor")
    diagnostics = ("entropy",)

    def check(self) -> None:
        node = self.cfg.iql
        if not 0 < node.expectile < 1:
            raise ConfigError(f"iql.expectile must be in (0, 1), got {node.expectile}")
        if not finite_positive(node.temperature):  # AWR's weight exp(temperature * advantage)
            raise ConfigError(f"iql.temperature must be finite and > 0, got {node.temperature}")
        check_rates(node, "iql", "value_lr")
        super().check()

    def prepare_dataset(self, data: TensorDict) -> str | None:
        if not self.cfg.iql.scale_rewards:
            return None
        returns = episode_returns(data)
        spread = (returns.max() - returns.min()).item()
        if spread <= 0:
            return "iql: rewards left unscaled (every episode has the same return)"
        scale = 1000.0 / spread
        data.set(("next", "reward"), data.get(("next", "reward")) * scale)
        return f"iql: training rewards scaled by 1000 / (max - min episode return) = {scale:.6g}"

    def make_agent(self, obs_dim: int, action_spec, device) -> Agent:
        cfg = self.cfg
        value_net = MLP(
            in_features=obs_dim,
            out_features=1,
            num_cells=list(cfg.train.critic_hidden),
            activation_class=nn.ReLU,
        )
        loss = IQLLoss(
            make_actor(obs_dim, action_spec, tuple(cfg.train.actor_hidden)),
            make_critic(obs_dim, action_spec.shape[-1], tuple(cfg.train.critic_hidden)),
            ValueOperator(value_net, in_keys=["observation"], out_keys=["state_value"]),
            num_qvalue_nets=cfg.loss.num_qvalue_nets,
            temperature=cfg.iql.temperature,
            expectile=cfg.iql.expectile,
            loss_function=cfg.loss.loss_function,
        ).to(device)
        loss.make_value_estimator(gamma=cfg.loss.gamma)  # torchrl's losses take it here
        return self.agent_from_loss(
            loss, {"params": parameters(loss.value_network_params), "lr": cfg.iql.value_lr}
        )
