"""The trainer's algorithms: OSCAR and the baselines it is measured against, behind one seam.

An :class:`Algorithm` builds the loss, its optimiser and target update
(:meth:`~Algorithm.make_agent`) and one gradient step
(:meth:`~Algorithm.make_update_step`), and says whether it needs the VAE and
D_ood (:attr:`~Algorithm.uses_ood_states`). Everything else (dataset
resolution, evaluation, checkpoints, metrics, the NaN guard) is the trainer's,
shared by all of them.

========  =====================================================================
oscar     OSCARLoss on D and D_ood (Eq. 3, 8, 9)
cql       CQLHLoss: Eq. 8 at the dataset's states, the same critics and sizes
sac-n     OSCARLoss with beta = 0: SAC with N critics (the paper's ablation)
td3bc     torchrl.objectives.TD3BCLoss (Fujimoto & Gu, 2021)
iql       torchrl.objectives.IQLLoss (Kostrikov et al., 2021)
========  =====================================================================
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.modules import MLP, TanhModule, ValueOperator
from torchrl.objectives import IQLLoss, LossModule, SoftUpdate, TD3BCLoss

from oscar_torchrl.modules.actor_critic import make_actor, make_critic
from oscar_torchrl.objectives import CQLHLoss, OSCARLoss, check_hyperparameters

__all__ = ["ALGORITHMS", "Agent", "Algorithm", "get_algorithm", "train_metric_names"]

UpdateStep = Callable[[TensorDict, int], TensorDict]

#: the settings beyond the paper that only some algorithms honour (``Algorithm.options``), and when
#: each is in use
OPTIONAL_SETTINGS: dict[str, Callable[[DictConfig], bool]] = {
    "loss.with_lagrange": lambda cfg: bool(cfg.loss.with_lagrange),
    "loss.max_q_backup": lambda cfg: bool(cfg.loss.max_q_backup),
    "train.bc_steps": lambda cfg: cfg.train.bc_steps > 0,
    "train.sampler": lambda cfg: cfg.train.sampler != "uniform",
}


@dataclass
class Agent:
    loss: LossModule
    optimizer: torch.optim.Optimizer
    target_update: SoftUpdate

    @property
    def policy(self) -> TensorDictModule:
        """The actor that evaluation runs (deterministically)."""
        return self.loss.actor_network


def _adam(groups: list[dict], cfg: DictConfig) -> torch.optim.Optimizer:
    # the fused Adam kernel is several times faster than the per-tensor loop on CPU too;
    # a CUDA graph needs its state on the GPU (capturable)
    return torch.optim.Adam(groups, fused=True, capturable=bool(cfg.cudagraphs))


def _params(params) -> list[torch.Tensor]:
    return list(params.values(True, True))


def _agent(loss: LossModule, cfg: DictConfig, *extra_groups: dict) -> Agent:
    """The loss's TD0 estimator, one fused Adam (actor at train.actor_lr, critics at train.critic_lr,
    then ``extra_groups``) and SoftUpdate at loss.tau."""
    loss.make_value_estimator(gamma=cfg.loss.gamma)
    groups = [
        {"params": _params(loss.actor_network_params), "lr": cfg.train.actor_lr},
        {"params": _params(loss.qvalue_network_params), "lr": cfg.train.critic_lr},
        *extra_groups,
    ]
    return Agent(loss, _adam(groups, cfg), SoftUpdate(loss, tau=cfg.loss.tau))


class Algorithm:
    """One algorithm the trainer can run: ``algo=<name>``."""

    name: str
    uses_ood_states: bool = False
    #: the entries of the loss's output that are summed and back-propagated (and NaN-checked)
    loss_keys: tuple[str, ...]
    #: the detached diagnostics recorded beside them in metrics.csv
    diagnostics: tuple[str, ...] = ()
    #: the update-step options it honours, of compile, precision (bf16) and cudagraphs
    speedups: tuple[str, ...] = ("compile", "precision")
    #: the ``loss`` node's keys the algorithm's loss takes, beyond num_qvalue_nets and loss_function
    loss_hyperparameters: tuple[str, ...] = ()
    #: the OPTIONAL_SETTINGS it honours; it refuses the others
    options: tuple[str, ...] = ()

    @property
    def train_metrics(self) -> tuple[str, ...]:
        return self.loss_keys + self.diagnostics

    def check(self, cfg: DictConfig) -> str | None:
        """The first problem with the settings this algorithm reads, as one line, or None."""
        if cfg.ood.pairing == "paired" and not self.uses_ood_states:
            return f"ood.pairing=paired pairs D_ood's states with the batch's, but algo={self.name} builds no D_ood"
        for key, value, used in (
            ("compile", cfg.compile, cfg.compile),
            ("train.precision", cfg.train.precision, cfg.train.precision != "fp32"),
            ("cudagraphs", cfg.cudagraphs, cfg.cudagraphs),
        ):
            if used and key.split(".")[-1] not in self.speedups:
                return f"algo={self.name} does not support {key}={value}"
        for key, in_use in OPTIONAL_SETTINGS.items():
            value, used = OmegaConf.select(cfg, key), in_use(cfg)
            if used and key not in self.options:
                return f"algo={self.name} does not support {key}={value}"
            if used and cfg.cudagraphs and key in ("train.bc_steps", "train.sampler"):
                # the graph replays one captured step: neither a changing actor loss nor priorities fit
                return f"cudagraphs does not support {key}={value}"
        return self.check_loss(cfg)

    def check_loss(self, cfg: DictConfig) -> str | None:
        """The ``loss`` node's keys, through the library's check (objectives.check_hyperparameters)."""
        keys = ("num_qvalue_nets", "loss_function", *self.loss_hyperparameters)
        try:
            check_hyperparameters(**{key: cfg.loss[key] for key in keys})
        except ValueError as error:
            return f"loss.{error}"
        return None

    def prepare_dataset(self, cfg: DictConfig, data: TensorDict) -> str | None:
        """Changes D's training copy in place (e.g. reward scaling); returns a line for the log."""
        return None

    def summary_hyperparameters(self, cfg: DictConfig) -> dict:
        """summary.json's ``ood_alpha`` (the OOD distance), ``beta``, ``ood_pairing``, ``with_lagrange``
        and ``lagrange_thresh`` (None where the algorithm has no such knob)."""
        return dict.fromkeys(("ood_alpha", "beta", "ood_pairing", "with_lagrange", "lagrange_thresh"))

    def make_agent(self, cfg: DictConfig, obs_dim: int, action_spec, device) -> Agent:
        raise NotImplementedError

    def make_update_step(self, agent: Agent, cfg: DictConfig) -> UpdateStep:
        """``update(batch, step)``: one gradient step (``step`` counts from 1); returns the detached outputs."""
        loss_module = torch.compile(agent.loss) if cfg.compile else agent.loss
        device_type = next(agent.loss.parameters()).device.type
        autocast = cfg.train.precision == "bf16"
        loss_keys = self.loss_keys
        bc_steps = cfg.train.bc_steps

        def update(batch: TensorDict, step: int) -> TensorDict:
            with torch.autocast(device_type, dtype=torch.bfloat16, enabled=autocast):
                out = loss_module(batch)
                if 0 < step <= bc_steps:  # the warm-up: behaviour cloning in place of Eq. 9
                    out.set("loss_actor", agent.loss.actor_bc_loss(batch)[0])
            total = sum(out[key] for key in loss_keys if key in out.keys())
            agent.optimizer.zero_grad(set_to_none=True)
            total.backward()
            agent.optimizer.step()
            agent.target_update.step()
            return out.detach()

        return update


class OSCAR(Algorithm):
    """OSCARLoss with SAC's three optimiser groups; the trainer's default (Algorithm 1)."""

    name = "oscar"
    uses_ood_states = True
    speedups = ("compile", "precision", "cudagraphs")
    loss_class = OSCARLoss
    loss_hyperparameters = ("beta", "num_random", "with_lagrange")
    options = tuple(OPTIONAL_SETTINGS)
    loss_keys = OSCARLoss.loss_keys
    diagnostics = OSCARLoss.diagnostic_keys

    def summary_hyperparameters(self, cfg: DictConfig) -> dict:
        lagrange = bool(cfg.loss.with_lagrange)
        return {
            "ood_alpha": cfg.ood.alpha if self.uses_ood_states else None,
            "beta": cfg.loss.beta,
            "ood_pairing": cfg.ood.pairing if self.uses_ood_states else None,
            "with_lagrange": lagrange,
            "lagrange_thresh": cfg.loss.lagrange_thresh if lagrange else None,
        }

    def loss_kwargs(self, cfg: DictConfig) -> dict:
        return {}

    def make_agent(self, cfg: DictConfig, obs_dim: int, action_spec, device) -> Agent:
        act_dim = action_spec.shape[-1]
        loss = self.loss_class(
            make_actor(obs_dim, action_spec, tuple(cfg.train.actor_hidden)),
            make_critic(obs_dim, act_dim, tuple(cfg.train.critic_hidden)),
            num_qvalue_nets=cfg.loss.num_qvalue_nets,
            beta=cfg.loss.beta,
            num_random=cfg.loss.num_random,
            alpha_init=cfg.loss.alpha_init,
            fixed_alpha=cfg.loss.fixed_alpha,
            target_entropy="auto" if cfg.loss.target_entropy is None else cfg.loss.target_entropy,
            deterministic_backup=cfg.loss.deterministic_backup,
            max_q_backup=cfg.loss.max_q_backup,
            with_lagrange=cfg.loss.with_lagrange,
            lagrange_thresh=cfg.loss.lagrange_thresh,
            loss_function=cfg.loss.loss_function,
            **self.loss_kwargs(cfg),
        ).to(device)
        groups = [] if cfg.loss.fixed_alpha else [{"params": [loss.log_alpha], "lr": cfg.train.alpha_lr}]
        if cfg.loss.with_lagrange:
            groups.append({"params": [loss.log_alpha_prime], "lr": cfg.train.alpha_prime_lr})
        return _agent(loss, cfg, *groups)

    def make_update_step(self, agent: Agent, cfg: DictConfig) -> UpdateStep:
        update = super().make_update_step(agent, cfg)
        if not cfg.cudagraphs:
            return update
        from tensordict.nn import CudaGraphModule

        # the step number does not enter SAC's step; the graph captures batch -> outputs
        graphed = CudaGraphModule(lambda batch: update(batch, 0), in_keys=[], out_keys=[], warmup=5)
        return lambda batch, step: graphed(batch)


class SACN(OSCAR):
    """SAC with N critics: OSCARLoss with beta = 0 and no D_ood (the paper's beta = 0 ablation)."""

    name = "sac-n"
    uses_ood_states = False  # so q_ood and conservative_gap stay empty

    def check(self, cfg: DictConfig) -> str | None:
        if cfg.loss.beta != 0:
            return (
                f"algo=sac-n is OSCAR with beta = 0 and no D_ood, got loss.beta={cfg.loss.beta}: "
                "use algo=oscar for beta > 0"
            )
        return super().check(cfg)


class CQL(OSCAR):
    """CQL(H): CQLHLoss, Eq. 8 at the dataset's states; the same critics, sizes and optimiser as OSCAR."""

    name = "cql"
    uses_ood_states = False
    loss_class = CQLHLoss

    def loss_kwargs(self, cfg: DictConfig) -> dict:
        return {"next_state_actions": cfg.cql.next_state_actions}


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
    """torchrl's TD3BCLoss; the actor and the target networks are updated every ``td3bc.policy_delay`` steps."""

    name = "td3bc"
    speedups = ()  # its step calls TD3BCLoss's sub-losses directly, eagerly, in fp32
    loss_keys = ("loss_qvalue", "loss_actor")
    diagnostics = ("bc_loss", "lmbd", "q_data")

    def check(self, cfg: DictConfig) -> str | None:
        if cfg.td3bc.policy_delay < 1:
            return f"td3bc.policy_delay must be >= 1, got {cfg.td3bc.policy_delay}"
        if cfg.td3bc.noise_clip < 0:
            return f"td3bc.noise_clip must be >= 0, got {cfg.td3bc.noise_clip}"
        return super().check(cfg)

    def make_agent(self, cfg: DictConfig, obs_dim: int, action_spec, device) -> Agent:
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
        return _agent(loss, cfg)

    def make_update_step(self, agent: Agent, cfg: DictConfig) -> UpdateStep:
        loss, delay = agent.loss, cfg.td3bc.policy_delay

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


class IQL(Algorithm):
    """torchrl's IQLLoss with a state-value network; rewards scaled by 1000 / (max - min episode return)."""

    name = "iql"
    loss_keys = ("loss_qvalue", "loss_value", "loss_actor")
    diagnostics = ("entropy",)

    def check(self, cfg: DictConfig) -> str | None:
        if not 0 < cfg.iql.expectile < 1:
            return f"iql.expectile must be in (0, 1), got {cfg.iql.expectile}"
        if cfg.iql.temperature <= 0:
            return f"iql.temperature must be > 0, got {cfg.iql.temperature}"
        return super().check(cfg)

    def prepare_dataset(self, cfg: DictConfig, data: TensorDict) -> str | None:
        if not cfg.iql.scale_rewards:
            return None
        returns = episode_returns(data)
        spread = (returns.max() - returns.min()).item()
        if spread <= 0:
            return "iql: rewards left unscaled (every episode has the same return)"
        scale = 1000.0 / spread
        data.set(("next", "reward"), data.get(("next", "reward")) * scale)
        return f"iql: training rewards scaled by 1000 / (max - min episode return) = {scale:.6g}"

    def make_agent(self, cfg: DictConfig, obs_dim: int, action_spec, device) -> Agent:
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
        return _agent(loss, cfg, {"params": _params(loss.value_network_params), "lr": cfg.iql.value_lr})


def episode_returns(data: TensorDict) -> torch.Tensor:
    """The undiscounted return of each episode in D.

    An episode ends where ``("next", "done")`` is set or, as in IQL's own code, where
    the next transition does not start from this one's next state (the loader drops a
    file's timeout rows when it stores no next observations, so those episodes end
    without a done flag). A trailing segment counts as an episode too.
    """
    reward = data.get(("next", "reward")).reshape(-1).double()
    done = data.get(("next", "done")).reshape(-1).clone()
    observation, next_observation = data.get("observation"), data.get(("next", "observation"))
    done[:-1] |= (next_observation[:-1] != observation[1:]).any(-1)
    episode = torch.cumsum(done.long(), 0) - done.long()  # the index of each transition's episode
    return torch.zeros(int(episode[-1]) + 1, dtype=torch.float64).index_add_(0, episode, reward)


ALGORITHMS: dict[str, Algorithm] = {algo.name: algo for algo in (OSCAR(), CQL(), SACN(), TD3BC(), IQL())}


def get_algorithm(name: str) -> Algorithm:
    return ALGORITHMS[name]


def train_metric_names() -> list[str]:
    """Every algorithm's training metrics, in a stable order: the columns all runs' metrics.csv share."""
    return list(dict.fromkeys(name for algo in ALGORITHMS.values() for name in algo.train_metrics))
