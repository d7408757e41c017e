"""td3bc: torchrl.objectives.TD3BCLoss (Fujimoto & Gu, 2021), with the TD3+BC paper's settings."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.modules import MLP, TanhModule
from torchrl.objectives import TD3BCLoss

from oscar_torchrl.modules.actor_critic import make_critic
from oscar_torchrl.train.algorithms.base import Agent, Algorithm, UpdateStep
from oscar_torchrl.train.config import ConfigError, DatasetConfig, RunConfig

__all__ = ["TD3BC", "TD3BCConfig", "TD3BCRunConfig", "make_deterministic_actor"]


@dataclass
class TD3BCConfig:
    alpha: float = 2.5  # lambda = alpha / mean |Q|
    policy_noise: float = 0.2
    noise_clip: float = 0.5
    policy_delay: int = 2


@dataclass
class TD3BCRunConfig(RunConfig):
    dataset: DatasetConfig = field(default_factory=lambda: DatasetConfig(normalize_states=True))
    td3bc: TD3BCConfig = field(default_factory=TD3BCConfig)


def make_deterministic_actor(obs_dim: int, action_spec, hidden) -> TensorDictSequential:
    """TD3's actor: a ReLU MLP squashed into the action box by tanh (torchrl's TanhModule)."""
    net = MLP(
        in_features=obs_dim,
        out_features=action_spec.shape[-1],
        num_cells=list(hidden),
        activation_class=nn.ReLU,
    )
    return TensorDictSequential(
        TensorDictModule(net, in_keys=["observation"], out_keys=["param"]),
        TanhModule(in_keys=["param"], out_keys=["action"], spec=action_spec),
    )


class TD3BC(Algorithm):
    """torchrl's TD3BCLoss: 2 critics, MSE TD error, states standardized; the actor and the target
    networks are updated every ``td3bc.policy_delay`` steps."""

    name = "td3bc"
    run_config = TD3BCRunConfig
    speedups = ()  # its step calls TD3BCLoss's sub-losses directly, eagerly, in fp32
    loss_keys = ("loss_qvalue", "loss_actor")
    diagnostics = ("bc_loss", "lmbd", "q_data")

    def check(self) -> None:
        node = self.cfg.td3bc
        if node.policy_delay < 1:
            raise ConfigError(f"td3bc.policy_delay must be >= 1, got {node.policy_delay}")
        for name in ("alpha", "policy_noise", "noise_clip"):  # the BC weight and TD3's smoothing noise
            if not (math.isfinite(node[name]) and node[name] >= 0):
                raise ConfigError(f"td3bc.{name} must be finite and >= 0, got {node[name]}")
        super().check()

    def make_agent(self, obs_dim: int, action_spec, device) -> Agent:
        cfg = self.cfg
        loss = TD3BCLoss(
            make_deterministic_actor(obs_dim, action_spec, tuple(cfg.train.actor_hidden)),
            make_critic(obs_dim, action_spec.shape[-1], tuple(cfg.train.critic_hidden)),
            action_spec=action_spec,
            num_qvalue_nets=cfg.loss.num_qvalue_nets,
            policy_noise=cfg.td3bc.policy_noise,
            noise_clip=cfg.td3bc.noise_clip,
            alpha=cfg.td3bc.alpha,
            loss_function=cfg.loss.loss_function,
        ).to(device)
        loss.make_value_estimator(gamma=cfg.loss.gamma)  # torchrl's losses take it here
        return self.agent_from_loss(loss)

    def make_update_step(self, agent: Agent) -> UpdateStep:
        loss, delay = agent.loss, self.cfg.td3bc.policy_delay

        def update(batch: TensorDict, step: int) -> TensorDict:
            loss_qvalue, q_meta = loss.qvalue_loss(batch)
            out = {"loss_qvalue": loss_qvalue, "q_data": q_meta["pred_value"].mean()}
            total = loss_qvalue
            update_actor = step % delay == 0
            if update_actor:
                # Adam skips the actor's parameters on the other steps: their gradients are None
                loss_actor, actor_meta = loss.actor_loss(batch)
                out.update(loss_actor=loss_actor, bc_loss=actor_meta["bc_loss"], lmbd=actor_meta["lmbd"])
                total = total + loss_actor
            agent.optimizer.zero_grad(set_to_none=True)
            total.backward()
            agent.optimizer.step()
            if update_actor:
                agent.target_update.step()
            return TensorDict(out, batch_size=[]).detach()

        return update
