"""OSCARLoss: SAC with an ensemble of critics plus OSCAR's OOD-state conservative term (Eq. 3, 8, 9)."""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import (
    ProbabilisticTensorDictSequential,
    TensorDictModule,
    composite_lp_aggregate,
    dispatch,
    set_composite_lp_aggregate,
)
from tensordict.utils import NestedKey
from torch import Tensor, nn
from torchrl.data.tensor_specs import Composite, TensorSpec
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import MLP
from torchrl.modules.distributions.utils import rsample_and_log_prob
from torchrl.objectives.common import LossModule
from torchrl.objectives.utils import (
    ValueEstimators,
    _GAMMA_LMBDA_DEPREC_ERROR,
    _vmap_func,
    dispatch_value_estimator,
    distance_loss,
)

__all__ = ["CQLHLoss", "OSCARLoss"]


def _rsample_and_log_prob(dist, sample_shape=()) -> tuple[Tensor, Tensor]:
    with set_composite_lp_aggregate(True):
        return rsample_and_log_prob(dist, sample_shape)


def _stacked_mlp_layers(critic: TensorDictModule, keys) -> list[tuple[str, bool]] | None:
    """The Linear layers (name, ReLU follows) of a critic that is a plain ReLU MLP on (s, a).

    Such a critic (``make_critic``'s, or any ValueOperator over a torchrl MLP of
    Linear and ReLU layers) is evaluated for all K stacked parameter sets with
    bias-fused matmuls: one ``addmm`` per critic and layer on CPU, one ``baddbmm``
    per layer elsewhere; any other critic goes through vmap over its functional call.
    """
    module = getattr(critic, "module", None)
    if (
        not isinstance(module, MLP)
        or list(critic.in_keys) != [keys.observation, keys.action]
        or list(critic.out_keys) != [keys.state_action_value]
    ):
        return None
    children = list(module.named_children())
    if not children or any(type(m) not in (nn.Linear, nn.ReLU) for _, m in children):
        return None
    layers = []
    for i, (name, child) in enumerate(children):
        if isinstance(child, nn.Linear):
            follows_relu = i + 1 < len(children) and isinstance(children[i + 1][1], nn.ReLU)
            layers.append((name, follows_relu))
        elif i == 0 or not isinstance(children[i - 1][1], nn.Linear):
            return None
    return layers if children[-1][1].__class__ is nn.Linear and children[-1][1].out_features == 1 else None


def _per_critic_relu_mlp(x: Tensor, layers: list[tuple[Tensor, Tensor, bool]]) -> Tensor:
    """K stacked ReLU MLPs on one (B, in) batch, one multi-threaded addmm per critic and layer: (K, B).

    The CPU path. CPU bmm hands each thread whole matrices, so K=3 critics on 2
    threads take as long as 4 and idle a quarter of the time; this is about 25%
    faster per step at the paper's sizes (benchmarks/README.md).
    """
    # unbind: one stacked gradient per parameter, not a zero-filled one per critic and layer
    per_critic = zip(*[zip(weight.unbind(0), bias.unbind(0), [relu] * weight.shape[0]) for weight, bias, relu in layers])
    out = []
    for critic_layers in per_critic:
        h = x
        for weight, bias, relu in critic_layers:
            h = torch.addmm(bias, h, weight.t())
            if relu:
                h = h.relu_()  # in place: ReLU's backward needs only its output
        out.append(h.squeeze(-1))
    return torch.stack(out)


def _batched_relu_mlp(x: Tensor, layers: list[tuple[Tensor, Tensor, bool]]) -> Tensor:
    """The same with one baddbmm per layer over all K critics: fewer, larger kernels for a GPU."""
    h = x.expand(layers[0][0].shape[0], *x.shape).contiguous()
    for weight, bias, relu in layers:
        h = torch.baddbmm(bias.unsqueeze(1), h, weight.transpose(1, 2))
        if relu:
            h = h.relu_()
    return h.squeeze(-1)


class OSCARLoss(LossModule):
    r"""OSCAR's loss: SAC with ``num_qvalue_nets`` critics and a conservative term on OOD states.

    The critic loss is Eq. 3 with the conservative term of Eq. 8, for each critic k:

    .. math::

        \mathcal{L}_k = \underbrace{\mathbb{E}_{D}\big[(Q_k(s,a) - y)^2\big]}_{\texttt{loss\_qvalue}}
        + \beta \underbrace{\Big(\mathbb{E}_{s\sim D_{ood}}\Big[\log \tfrac{1}{2N}\sum_{j=1}^{2N}
          e^{Q_k(s,a_j) - \log w(a_j|s)}\Big] - \mathbb{E}_{D} Q_k(s,a)\Big)}_{\text{Eq. 8}}

    with :math:`y = r + \gamma (1 - \text{terminated}) (\min_k Q'_k(s',a') - \tau \log\pi(a'|s'))`,
    :math:`a' \sim \pi(\cdot|s')`, and the 2N samples of each OOD state being N uniform
    actions (:math:`w = \mathcal{U}(a)`) and N current-policy actions
    (:math:`w = \pi(a|s)`, log-probs detached), as in reference CQL. The logsumexp runs
    over all 2N samples of each OOD state; TorchRL's ``CQLLoss`` does not do this
    and is not used here. The actor minimises Eq. 9 on dataset states,
    :math:`\tau \log\pi(a|s) - \min_k Q_k(s, a)`, and the temperature follows SAC's
    automatic tuning towards ``target_entropy``.

    With ``beta=0`` the losses are exactly SAC's with ``num_qvalue_nets`` critics
    (the paper's beta = 0 ablation); the OOD Q-value is then still reported.

    Returned entries: ``loss_qvalue`` (TD part, summed over critics as in TorchRL's
    SACLoss and d3rlpy: ``"l2"`` is :math:`(Q-y)^2`, without the paper's 1/2),
    ``loss_conservative`` (beta times Eq. 8, summed over critics), ``loss_actor``
    (Eq. 9), ``loss_alpha``, and detached diagnostics: ``alpha``, ``entropy``,
    ``q_data`` (mean Q on dataset pairs), ``q_ood`` (mean Q on OOD states with
    policy actions), ``conservative_gap`` (``q_data - q_ood``), ``td_error``
    (mean absolute TD error).

    Args:
        actor_network: a probabilistic actor (e.g. TanhNormal) reading the
            observation key.
        qvalue_network: a critic reading the observation and action keys and
            writing ``"state_action_value"``; copied ``num_qvalue_nets`` times with
            independent initialisations; the stacked parameters are evaluated in
            one batched call (bias-fused matmuls for a ReLU MLP on (s, a),
            vmap over the functional critic otherwise).

    Keyword Args:
        num_qvalue_nets: critics in the ensemble (Table A1: 3).
        beta: weight of the conservative term (0.5; 5 for medium-expert and expert).
        num_random: N, the uniform and the policy samples per OOD state (10).
        action_spec: a bounded action spec for the uniform samples; defaults to the
            actor's spec.
        alpha_init, min_alpha, max_alpha, fixed_alpha, target_entropy: SAC's
            temperature; ``target_entropy="auto"`` is -|A|.
        deterministic_backup: drop the entropy term from the TD target.
        loss_function: ``"l2"``, ``"l1"`` or ``"smooth_l1"`` for the TD error.
        delay_qvalue: keep target critics (updated by ``SoftUpdate``).
        reduction: ``"mean"`` (default), ``"sum"`` or ``"none"``; ``"none"`` gives
            per-transition TD, actor and temperature losses, while
            ``loss_conservative`` stays a scalar (it compares two independent batches).

    gamma goes through :meth:`make_value_estimator`.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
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
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable tensordict keys, set with ``.set_keys(name=key)``.

        Attributes:
            observation: dataset states s (and, under "next", s'). Defaults to ``"observation"``.
            action: dataset actions a. Defaults to ``"action"``.
            ood_observation: OOD states from D_ood. Defaults to ``("ood", "observation")``.
            reward, done, terminated: read under "next". ``terminated`` stops
                bootstrapping; a truncation does not.
            value: the next-state value written for the value estimator.
            state_action_value: the critic's output key.
            log_prob: the actor's log-prob key.
            priority: where the per-sample TD error is written (for prioritized replay).
            priority_weight: importance weights read for prioritized replay.
        """

        observation: NestedKey = "observation"
        action: NestedKey = "action"
        ood_observation: NestedKey = ("ood", "observation")
        reward: NestedKey = "reward"
        done: NestedKey = "done"
        terminated: NestedKey = "terminated"
        value: NestedKey = "state_value"
        state_action_value: NestedKey = "state_action_value"
        log_prob: NestedKey | None = None
        priority: NestedKey = "td_error"
        priority_weight: NestedKey = "priority_weight"

        def __post_init__(self):
            if self.log_prob is None:
                self.log_prob = (
                    "sample_log_prob" if composite_lp_aggregate(nowarn=True) else "action_log_prob"
                )

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    default_value_estimator = ValueEstimators.TD0
    # offline batches are independent transitions, not trajectories: only the one-step target applies
    SUPPORTED_VALUE_ESTIMATORS = (ValueEstimators.TD0,)

    actor_network: TensorDictModule
    qvalue_network: TensorDictModule
    actor_network_params: TensorDictParams
    qvalue_network_params: TensorDictParams
    target_qvalue_network_params: TensorDictParams
    target_actor_network_params: None

    def __init__(
        self,
        actor_network: ProbabilisticTensorDictSequential,
        qvalue_network: TensorDictModule,
        *,
        num_qvalue_nets: int = 3,
        beta: float = 0.5,
        num_random: int = 10,
        action_spec: TensorSpec | None = None,
        alpha_init: float = 1.0,
        min_alpha: float | None = None,
        max_alpha: float | None = None,
        fixed_alpha: bool = False,
        target_entropy: str | float = "auto",
        deterministic_backup: bool = False,
        loss_function: str = "l2",
        delay_qvalue: bool = True,
        reduction: str | None = None,
        gamma: float | None = None,
    ) -> None:
        if gamma is not None:
            raise TypeError(_GAMMA_LMBDA_DEPREC_ERROR)
        if num_qvalue_nets < 1:
            raise ValueError(f"num_qvalue_nets must be >= 1, got {num_qvalue_nets}")
        if beta < 0:
            raise ValueError(f"beta must be >= 0, got {beta}")
        if num_random < 1:
            raise ValueError(f"num_random must be >= 1, got {num_random}")
        if loss_function not in ("l2", "l1", "smooth_l1"):
            raise ValueError(f"loss_function must be 'l2', 'l1' or 'smooth_l1', got {loss_function!r}")
        self._in_keys = None
        self._out_keys = None
        super().__init__()
        self.reduction = "mean" if reduction is None else reduction
        self.use_prioritized_weights = "auto"

        self.convert_to_functional(actor_network, "actor_network", create_target_params=False)
        self.delay_qvalue = delay_qvalue
        self.num_qvalue_nets = num_qvalue_nets
        self.convert_to_functional(
            qvalue_network, "qvalue_network", num_qvalue_nets, create_target_params=delay_qvalue
        )
        self.beta = float(beta)
        self.num_random = int(num_random)
        self.loss_function = loss_function
        self.deterministic_backup = deterministic_backup

        device = next(self.parameters()).device
        self.register_buffer("alpha_init", torch.tensor(alpha_init, device=device))
        if (min_alpha is None) != (max_alpha is None):
            min_alpha = 0.0 if min_alpha is None else min_alpha
            max_alpha = 1e9 if max_alpha is None else max_alpha
        self.min_log_alpha = None if not min_alpha else math.log(min_alpha)
        self.max_log_alpha = None if max_alpha is None else math.log(max_alpha)
        self.fixed_alpha = fixed_alpha
        log_alpha = torch.tensor(math.log(alpha_init), device=device)
        if fixed_alpha:
            self.register_buffer("log_alpha", log_alpha)
        else:
            self.register_parameter("log_alpha", torch.nn.Parameter(log_alpha))

        action_spec = self._resolve_action_spec(action_spec, actor_network)
        low, high = action_spec.space.low, action_spec.space.high
        low = torch.as_tensor(low, device=device, dtype=torch.float32).expand(action_spec.shape).clone()
        high = torch.as_tensor(high, device=device, dtype=torch.float32).expand(action_spec.shape).clone()
        self.register_buffer("action_low", low)
        self.register_buffer("action_high", high)
        # log U(a) for the uniform distribution over the action box
        self.register_buffer("uniform_log_prob", -(high - low).log().sum())
        if target_entropy == "auto":
            target_entropy = -float(action_spec.shape.numel())
        self.register_buffer("target_entropy", torch.tensor(float(target_entropy), device=device))

        self._vmap_qvalue = _vmap_func(
            self.qvalue_network, (None, 0), randomness=self.vmap_randomness
        )
        self._mlp_layers = _stacked_mlp_layers(self.qvalue_network, self.tensor_keys)
        log_prob_keys = getattr(self.actor_network, "log_prob_keys", [])
        if len(log_prob_keys) == 1:
            self.set_keys(log_prob=log_prob_keys[0])

    def _resolve_action_spec(self, action_spec, actor_network) -> TensorSpec:
        if action_spec is None:
            action_spec = getattr(actor_network, "spec", None)
        if isinstance(action_spec, Composite):
            action_spec = action_spec.get(self.tensor_keys.action, None)
        space = getattr(action_spec, "space", None)
        if space is None or not hasattr(space, "low"):
            raise ValueError(
                "OSCARLoss needs a bounded action spec for its uniform action samples: "
                "pass action_spec=Bounded(low, high, shape) or give the actor a spec"
            )
        return action_spec

    # ---- keys and value estimator, as in TorchRL's losses -------------------------------

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        if hasattr(self, "_mlp_layers"):
            self._mlp_layers = _stacked_mlp_layers(self.qvalue_network, self.tensor_keys)
        if self._value_estimator is not None:
            self._value_estimator.set_keys(
                value=self.tensor_keys.value,
                reward=self.tensor_keys.reward,
                done=self.tensor_keys.done,
                terminated=self.tensor_keys.terminated,
            )
        self._set_in_keys()

    def make_value_estimator(self, value_type: ValueEstimators = None, **hyperparams):
        value_type, hp = self._prepare_value_estimator_kwargs(value_type, **hyperparams)
        if value_type is None:
            return self
        dispatch_value_estimator(
            self,
            value_type,
            supported=self.SUPPORTED_VALUE_ESTIMATORS,
            tensor_keys={
                "value_target": "value_target",
                "value": self.tensor_keys.value,
                "reward": self.tensor_keys.reward,
                "done": self.tensor_keys.done,
                "terminated": self.tensor_keys.terminated,
            },
            value_network=None,
            **hp,
        )

    def _set_in_keys(self):
        keys = [
            self.tensor_keys.observation,
            self.tensor_keys.action,
            ("next", self.tensor_keys.observation),
            ("next", self.tensor_keys.reward),
            ("next", self.tensor_keys.done),
            ("next", self.tensor_keys.terminated),
        ]
        if self.beta > 0:
            keys.append(self.tensor_keys.ood_observation)
        self._in_keys = list(dict.fromkeys(keys))

    @property
    def in_keys(self):
        if self._in_keys is None:
            self._set_in_keys()
        return self._in_keys

    @in_keys.setter
    def in_keys(self, values):
        self._in_keys = values

    @property
    def out_keys(self):
        if self._out_keys is None:
            self._out_keys = [
                "loss_qvalue", "loss_conservative", "loss_actor", "loss_alpha",
                "alpha", "entropy", "q_data", "q_ood", "conservative_gap", "td_error",
            ]
        return self._out_keys

    @out_keys.setter
    def out_keys(self, values):
        self._out_keys = values

    @property
    def _alpha(self) -> Tensor:
        if self.min_log_alpha is not None or self.max_log_alpha is not None:
            self.log_alpha.data.clamp_(self.min_log_alpha, self.max_log_alpha)
        return self.log_alpha.detach().exp()

    # ---- the pieces of the loss -----------------------------------------------------------

    def _policy(self, observation: Tensor, sample_shape=()) -> tuple[Tensor, Tensor]:
        """Reparameterised a ~ pi(.|s) and log pi(a|s) with the current actor parameters."""
        td = TensorDict({self.tensor_keys.observation: observation}, observation.shape[:-1])
        with set_exploration_type(ExplorationType.RANDOM), self.actor_network_params.to_module(
            self.actor_network, preserve_module_state=False
        ):
            dist = self.actor_network.get_dist(td)
        return _rsample_and_log_prob(dist, sample_shape)

    def _qvalues(self, observation: Tensor, action: Tensor, params: TensorDictBase) -> Tensor:
        """Q_k(s, a) for every critic k in one batched call: (K, *batch)."""
        if self._mlp_layers is not None:
            layers = [
                (params.get(("module", name, "weight")), params.get(("module", name, "bias")), relu)
                for name, relu in self._mlp_layers
            ]
            x = torch.cat([observation, action], -1)
            if x.device.type == "cpu":
                return _per_critic_relu_mlp(x, layers)
            return _batched_relu_mlp(x, layers)
        td = TensorDict(
            {self.tensor_keys.observation: observation, self.tensor_keys.action: action},
            observation.shape[:-1],
        )
        return self._vmap_qvalue(td, params).get(self.tensor_keys.state_action_value).squeeze(-1)

    def td_target(self, tensordict: TensorDictBase) -> Tensor:
        """y = r + gamma (1 - terminated) [min_k Q'_k(s', a') - tau log pi(a'|s')], a' ~ pi(s')."""
        with torch.no_grad():
            next_obs = tensordict.get(("next", self.tensor_keys.observation))
            next_action, next_log_prob = self._policy(next_obs)
            next_value = self._qvalues(next_obs, next_action, self.target_qvalue_network_params)
            if not self.deterministic_backup:
                next_value = next_value - self._alpha * next_log_prob
            td = tensordict.clone(False)
            td.set(("next", self.value_estimator.tensor_keys.value), next_value.min(0)[0].unsqueeze(-1))
            return self.value_estimator.value_estimate(td).squeeze(-1)

    def sample_ood_actions(self, ood_observation: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Eq. 8's 2N action samples per OOD state.

        Returns N uniform actions (N, B, A), N current-policy actions (N, B, A)
        and their log pi(a|s) (N, B), all without gradient.
        """
        n, batch = self.num_random, ood_observation.shape[0]
        with torch.no_grad():
            policy_action, policy_log_prob = self._policy(ood_observation, (n,))
        uniform_action = self.action_low + (self.action_high - self.action_low) * torch.rand(
            (n, batch, self.action_low.shape[-1]), device=ood_observation.device
        )
        return uniform_action, policy_action, policy_log_prob

    def conservative_states(self, tensordict: TensorDictBase) -> Tensor | None:
        """The states at which Eq. 8 pushes Q down: D_ood's, under ``ood_observation``."""
        return tensordict.get(self.tensor_keys.ood_observation, None)

    def conservative_action_samples(
        self, states: Tensor, tensordict: TensorDictBase
    ) -> tuple[Tensor, Tensor]:
        """Eq. 8's importance-weighted samples at ``states``: actions (M, B, A) and log w (M, B).

        The first N rows are the uniform actions (w = U(a)), the next N the
        current-policy actions (w = pi(a|s), detached); M = 2N.
        """
        uniform_action, policy_action, policy_log_prob = self.sample_ood_actions(states)
        log_weight = torch.cat([self.uniform_log_prob.expand_as(policy_log_prob), policy_log_prob.detach()])
        return torch.cat([uniform_action, policy_action]), log_weight

    @staticmethod
    def weighted_logsumexp_penalty(q_data: Tensor, q_samples: Tensor, log_weight: Tensor) -> Tensor:
        """mean_s [log (1/M) sum_j exp(Q_k(s, a_j) - log w_j)] - mean_D Q_k(s, a), per critic k.

        Args:
            q_data: (K, B) Q on the dataset pairs.
            q_samples: (K, M, B_s) Q on the M samples of each conservative state.
            log_weight: (M, B_s) the samples' log importance weights.

        Returns:
            (K,) the penalty per critic.
        """
        m = q_samples.shape[1]
        conservative = (torch.logsumexp(q_samples - log_weight, dim=1) - math.log(m)).mean(-1)
        return conservative - q_data.mean(-1)

    def conservative_penalty(
        self, q_data: Tensor, q_uniform: Tensor, q_policy: Tensor, policy_log_prob: Tensor
    ) -> Tensor:
        """Eq. 8 for each critic k:

        mean_s [log (1/2N) sum_j exp(Q_k(s, a_j) - log w(a_j|s))] - mean_D Q_k(s, a),

        the logsumexp running over all 2N importance-weighted samples of each OOD
        state: w = U(a) for the N uniform actions, pi(a|s) (detached) for the N
        policy actions.

        Args:
            q_data: (K, B) Q on the dataset pairs.
            q_uniform, q_policy: (K, N, B_ood) Q on the OOD states' uniform and policy actions.
            policy_log_prob: (N, B_ood) log pi of the policy actions.

        Returns:
            (K,) Eq. 8 per critic.
        """
        log_weight = torch.cat([self.uniform_log_prob.expand_as(policy_log_prob), policy_log_prob.detach()])
        return self.weighted_logsumexp_penalty(q_data, torch.cat([q_uniform, q_policy], dim=1), log_weight)

    def _data_and_sample_values(
        self, observation: Tensor, action: Tensor, states: Tensor, actions: Tensor
    ) -> tuple[Tensor, Tensor]:
        """Q on the B dataset pairs and on the (M, B_s) samples, in one evaluation of the ensemble.

        Returns:
            q_data (K, B) and q_samples (K, M, B_s).
        """
        m, b_s = actions.shape[:2]
        all_states = torch.cat([observation, states.expand(m, b_s, states.shape[-1]).flatten(0, 1)])
        all_actions = torch.cat([action, actions.flatten(0, 1)])
        q = self._qvalues(all_states, all_actions, self.qvalue_network_params)
        batch = observation.shape[0]
        return q[:, :batch], q[:, batch:].unflatten(1, (m, b_s))

    def critic_values(
        self, observation: Tensor, action: Tensor, ood_observation: Tensor | None
    ) -> tuple[Tensor, Tensor | None, Tensor | None, Tensor | None]:
        """All Q evaluations of OSCAR's critic loss in one evaluation of the ensemble.

        The rows are the B dataset pairs followed, when ``ood_observation`` is
        given, by the N uniform and N policy actions of each OOD state.

        Returns:
            q_data (K, B); and q_uniform, q_policy (K, N, B_ood) and the policy
            log-probs (N, B_ood), or None without OOD states.
        """
        if ood_observation is None:
            return self._qvalues(observation, action, self.qvalue_network_params), None, None, None
        uniform_action, policy_action, policy_log_prob = self.sample_ood_actions(ood_observation)
        q_data, q_samples = self._data_and_sample_values(
            observation, action, ood_observation, torch.cat([uniform_action, policy_action])
        )
        n = self.num_random
        return q_data, q_samples[:, :n], q_samples[:, n : 2 * n], policy_log_prob

    def _ood_policy_q(self, ood_observation: Tensor) -> Tensor:
        """Q on OOD states with one policy action, for the diagnostics when beta = 0."""
        with torch.no_grad():
            action, _ = self._policy(ood_observation)
            return self._qvalues(ood_observation, action, self.qvalue_network_params)

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if tensordict.ndim != 1:
            tensordict = tensordict.reshape(-1)
        keys = self.tensor_keys
        weights = self._maybe_get_priority_weight(tensordict)
        observation, action = tensordict.get(keys.observation), tensordict.get(keys.action)
        conservative_states = self.conservative_states(tensordict)
        if self.beta > 0 and conservative_states is None:
            raise KeyError(
                f"{type(self).__name__} with beta={self.beta} needs OOD states under {keys.ood_observation!r}"
            )
        if conservative_states is not None:
            conservative_states = conservative_states.reshape(-1, observation.shape[-1])

        # Critic: TD (Eq. 3) + beta * Eq. 8
        target = self.td_target(tensordict)
        if self.beta > 0:
            sample_actions, log_weight = self.conservative_action_samples(conservative_states, tensordict)
            q_data, q_samples = self._data_and_sample_values(
                observation, action, conservative_states, sample_actions
            )
            loss_conservative = self.beta * self.weighted_logsumexp_penalty(q_data, q_samples, log_weight).sum()
            q_ood = q_samples[:, self.num_random : 2 * self.num_random]  # the current-policy samples
        else:
            q_data = self._qvalues(observation, action, self.qvalue_network_params)
            loss_conservative = q_data.new_zeros(())
        loss_qvalue = distance_loss(
            q_data, target.expand_as(q_data), loss_function=self.loss_function
        ).sum(0)
        loss_qvalue = self._reduce_loss(loss_qvalue, tensordict=tensordict, weights=weights)
        td_error = (q_data - target).detach().abs()
        tensordict.set(keys.priority, td_error.max(0)[0])

        # Actor (Eq. 9) and temperature
        new_action, log_prob = self._policy(observation)
        q_new = self._qvalues(observation, new_action, self.qvalue_network_params.detach())
        loss_actor = self._alpha * log_prob - q_new.min(0)[0]
        loss_actor = self._reduce_loss(loss_actor, tensordict=tensordict, weights=weights)
        loss_alpha = -self.log_alpha * (log_prob.detach() + self.target_entropy)
        loss_alpha = self._reduce_loss(loss_alpha, tensordict=tensordict, weights=weights)

        out = {
            "loss_qvalue": loss_qvalue,
            "loss_conservative": loss_conservative,
            "loss_actor": loss_actor,
            "loss_alpha": loss_alpha,
            "alpha": self._alpha,
            "entropy": -log_prob.detach().mean(),
            "q_data": q_data.detach().mean(),
            "td_error": td_error.mean(),
        }
        if self.beta == 0 and conservative_states is not None:
            q_ood = self._ood_policy_q(conservative_states)
        if conservative_states is not None:
            out["q_ood"] = q_ood.detach().mean()
            out["conservative_gap"] = out["q_data"] - out["q_ood"]
        return TensorDict(out, batch_size=[])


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
    reported value but no gradient.

    Keyword Args:
        next_state_actions: add the N next-state policy samples (default False).
        All other arguments are OSCARLoss's; ``ood_observation`` is not read.
    """

    def __init__(self, actor_network, qvalue_network, *, next_state_actions: bool = False, **kwargs) -> None:
        self.next_state_actions = bool(next_state_actions)
        super().__init__(actor_network, qvalue_network, **kwargs)

    def _set_in_keys(self):
        super()._set_in_keys()
        self._in_keys = [key for key in self._in_keys if key != self.tensor_keys.ood_observation]

    def conservative_states(self, tensordict: TensorDictBase) -> Tensor:
        return tensordict.get(self.tensor_keys.observation)

    def conservative_action_samples(
        self, states: Tensor, tensordict: TensorDictBase
    ) -> tuple[Tensor, Tensor]:
        actions, log_weight = super().conservative_action_samples(states, tensordict)
        if not self.next_state_actions:
            return actions, log_weight
        next_states = tensordict.get(("next", self.tensor_keys.observation)).reshape(states.shape)
        with torch.no_grad():
            next_action, next_log_prob = self._policy(next_states, (self.num_random,))
        return torch.cat([actions, next_action]), torch.cat([log_weight, next_log_prob])
