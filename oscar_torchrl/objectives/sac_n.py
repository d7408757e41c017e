"""SACNLoss: SAC with N stacked critics (Eq. 3 without a conservative term, Eq. 9), the base of
the loss family: ConservativeLoss adds Eq. 8, OSCARLoss and CQLHLoss say at which states."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import (
    ProbabilisticTensorDictSequential,
    TensorDictModule,
    dispatch,
    set_composite_lp_aggregate,
)
from tensordict.utils import NestedKey
from torch import Tensor
from torchrl.data.tensor_specs import TensorSpec
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules.distributions.utils import rsample_and_log_prob
from torchrl.objectives.common import LossModule
from torchrl.objectives.utils import (
    _GAMMA_LMBDA_DEPREC_ERROR,
    ValueEstimators,
    dispatch_value_estimator,
    distance_loss,
)

from oscar_torchrl.modules.ensemble import CriticEnsemble
from oscar_torchrl.objectives import checks
from oscar_torchrl.objectives.keys import SACNKeys, actor_in_keys, keys_from_actor, sac_in_keys

__all__ = ["CriticEvaluation", "CriticSamples", "SACNLoss"]

_VALUE_KEYS = ("value", "reward", "done", "terminated")  # the keys the value estimator reads
#: the critic-loss seam's names before its last change, and their names now: a subclass that still
#: defines one is refused at its definition rather than silently never called
_RENAMED_SEAM = {
    "critic_penalty": "critic_samples and critic_terms",
    "penalty_state_keys": "sample_state_keys",
    "conservative_state_keys": "sample_state_keys",
    "penalty_samples": "conservative_samples",
}


@dataclass
class CriticSamples:
    """State-action samples that the critic's loss evaluates beside the batch's pairs, in the same
    call (:meth:`SACNLoss.critic_samples`): Eq. 8's importance-weighted actions, for instance."""

    inputs: TensorDictBase  #: (B_s,) the samples' states, as :meth:`SACNLoss.state_inputs` gives them
    actions: Tensor  #: (M, B_s, A) M actions at each of those states
    log_weight: Tensor  #: (M, B_s) each sample's log importance weight


@dataclass
class CriticEvaluation:
    """One evaluation of the critic ensemble (:meth:`SACNLoss.evaluate_critics`): Q on the batch's
    pairs and on the samples beside them, with what they were evaluated at."""

    inputs: TensorDictBase  #: (B,) the pairs' states (state_inputs of the flattened batch)
    action: Tensor  #: (B, A) the pairs' actions
    q_data: Tensor  #: (K, B) Q of each critic on the pairs
    samples: CriticSamples | None = None
    q_samples: Tensor | None = None  #: (K, M, B_s) Q of each critic on the samples


class SACNLoss(LossModule):
    r"""SAC with ``num_qvalue_nets`` critics (SAC-N): the TD part of Eq. 3, Eq. 9 and SAC's temperature.

    ``loss_qvalue`` is :math:`\sum_k \mathbb{E}_D[(Q_k(s,a) - y)^2]` (a sum, as SACLoss and d3rlpy), with
    :math:`y = r + \gamma (1 - \text{terminated}) (\min_k Q'_k(s',a') - \tau \log\pi(a'|s'))`,
    :math:`a' \sim \pi(\cdot|s')`; ``loss_actor`` is Eq. 9 on dataset states,
    :math:`\tau \log\pi(a|s) - \min_k Q_k(s, a)`; ``loss_alpha`` tunes the temperature towards
    ``target_entropy``. This is TorchRL's ``SACLoss(loss_function="l2")`` with N critics (the
    paper's beta = 0 ablation). Detached diagnostics: ``alpha``, ``entropy``, ``q_data`` (mean Q
    on the batch's pairs), ``td_error`` (mean absolute TD error); the per-transition TD error
    (max over critics) is written under the batch's ``priority`` key, for prioritized replay.

    The sub-losses (:meth:`qvalue_loss`, :meth:`actor_loss`, :meth:`alpha_loss`) return
    ``(loss, metadata)`` and check their input; :meth:`forward` checks the batch once and
    assembles them. Continuous actions only, in the networks' dtype.

    A subclass adds terms to the critic's loss through one seam: :meth:`critic_samples` (samples to
    evaluate beside the pairs, at states read from :attr:`sample_state_keys`) and
    :meth:`critic_terms` (the terms, from the one :class:`CriticEvaluation`); it may change the TD
    target's backup in :meth:`next_state_value` (ConservativeLoss does all three).

    Args:
        actor_network: a probabilistic actor (e.g. TanhNormal) over a continuous action, of the
            observation and any other keys of the batch (a goal, a context).
        qvalue_network: a critic of the observation, the action and any other keys, copied
            ``num_qvalue_nets`` times (or a list of critics), all evaluated at once (:class:`CriticEnsemble`).

    Keyword Args:
        num_qvalue_nets: critics in the ensemble (Table A1: 3).
        action_spec: the action box (default: the actor's spec; unbounded: the TanhNormal's bounds).
        alpha_init, min_alpha, max_alpha, fixed_alpha, target_entropy: SAC's temperature ("auto": -|A|).
        deterministic_backup: no entropy term in the TD target.
        loss_function: the TD error's distance, ``"l2"`` (the paper's, without its 1/2), ``"l1"``, ``"smooth_l1"``.
        delay_actor, delay_qvalue: a target actor / target critics for the TD target (``SoftUpdate``).
        separate_losses: parameters the critic shares with the actor are trained by the actor's loss only.
        skip_done_states: run the networks only at next states that are not terminated.
        deactivate_vmap: a critic off the fused path (any but a ReLU MLP) runs as a loop, not vmap.
        use_prioritized_weights: ``"auto"``/``True``: the batch's ``priority_weight`` weights each loss.
        reduction: ``"mean"``, ``"sum"`` or ``"none"`` (every loss per transition).
        scalar_output_mode: with ``reduction="none"``, the scalars are left out or ``"non_tensor"`` entries.

    gamma goes to :meth:`make_value_estimator` (TD(0) only); the keys are :class:`~.keys.SACNKeys`.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> from oscar_torchrl import SACNLoss, make_actor, make_critic
        >>> loss = SACNLoss(make_actor(3, Bounded(-1.0, 1.0, (2,)), (32,)), make_critic(3, 2, (32,)))
        >>> loss.make_value_estimator(gamma=0.99)
        >>> data = TensorDict({
        ...     "observation": torch.randn(8, 3), "action": torch.rand(8, 2) * 2 - 1,
        ...     ("next", "observation"): torch.randn(8, 3), ("next", "reward"): torch.randn(8, 1),
        ...     ("next", "done"): torch.zeros(8, 1, dtype=torch.bool),
        ...     ("next", "terminated"): torch.zeros(8, 1, dtype=torch.bool)}, [8])
        >>> sorted(loss(data).keys())
        ['alpha', 'entropy', 'loss_actor', 'loss_alpha', 'loss_qvalue', 'q_data', 'td_error']
        >>> loss.critic_values(loss.state_inputs(data), data["action"]).shape  # Q of every critic
        torch.Size([3, 8])
    """

    _AcceptedKeys = SACNKeys
    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    default_value_estimator = ValueEstimators.TD0
    # offline batches are independent transitions, not trajectories: only the one-step target applies
    SUPPORTED_VALUE_ESTIMATORS = (ValueEstimators.TD0,)
    #: forward's loss entries, then its detached diagnostics
    loss_keys = ("loss_qvalue", "loss_actor", "loss_alpha")
    diagnostic_keys = ("alpha", "entropy", "q_data", "td_error")

    actor_network: TensorDictModule
    qvalue_network: TensorDictModule
    actor_network_params: TensorDictParams
    qvalue_network_params: TensorDictParams
    target_qvalue_network_params: TensorDictParams
    target_actor_network_params: TensorDictParams | None

    def __init__(
        self,
        actor_network: ProbabilisticTensorDictSequential,
        qvalue_network: TensorDictModule | list[TensorDictModule],
        *,
        num_qvalue_nets: int = 3,
        action_spec: TensorSpec | None = None,
        alpha_init: float = 1.0,
        min_alpha: float | None = None,
        max_alpha: float | None = None,
        fixed_alpha: bool = False,
        target_entropy: str | float = "auto",
        deterministic_backup: bool = False,
        loss_function: str = "l2",
        delay_actor: bool = False,
        delay_qvalue: bool = True,
        separate_losses: bool = False,
        skip_done_states: bool = False,
        deactivate_vmap: bool = False,
        use_prioritized_weights: str | bool = "auto",
        reduction: str | None = None,
        scalar_output_mode: str | None = None,
        gamma: float | None = None,
    ) -> None:
        if gamma is not None:
            raise TypeError(_GAMMA_LMBDA_DEPREC_ERROR)
        if isinstance(qvalue_network, (list, tuple)) and len(qvalue_network) != num_qvalue_nets:
            num_qvalue_nets = len(qvalue_network)  # a list of critics sets the ensemble's size, as in SACLoss
        reduction = "mean" if reduction is None else reduction
        checks.check_hyperparameters(
            num_qvalue_nets=num_qvalue_nets,
            alpha_init=alpha_init,
            target_entropy=target_entropy,
            loss_function=loss_function,
            reduction=reduction,
            scalar_output_mode=scalar_output_mode,
        )
        self._in_keys = self._out_keys = None
        super().__init__()
        name = type(self).__name__
        self.reduction = reduction
        self.use_prioritized_weights = use_prioritized_weights
        self.deactivate_vmap = deactivate_vmap
        checks.check_continuous_policy(actor_network, name)
        self.delay_actor = delay_actor
        self.convert_to_functional(actor_network, "actor_network", create_target_params=delay_actor)
        self.delay_qvalue = delay_qvalue
        self.num_qvalue_nets = num_qvalue_nets
        # separate_losses: what the critic shares with the actor (a trunk) is detached in the critic's copy
        shared = list(self.actor_network_params.values(True, True)) if separate_losses else None
        options = {"create_target_params": delay_qvalue, "compare_against": shared}
        self.convert_to_functional(qvalue_network, "qvalue_network", num_qvalue_nets, **options)
        self.separate_losses = separate_losses
        self.loss_function = loss_function
        self.deterministic_backup = deterministic_backup
        self.skip_done_states = skip_done_states
        device = next(self.parameters()).device
        self.register_buffer("alpha_init", torch.tensor(alpha_init, device=device))
        self.min_log_alpha, self.max_log_alpha = checks.log_alpha_bounds(min_alpha, max_alpha)
        self.fixed_alpha = fixed_alpha
        log_alpha = torch.tensor(math.log(alpha_init), device=device)
        if fixed_alpha:
            self.register_buffer("log_alpha", log_alpha)
        else:
            self.register_parameter("log_alpha", torch.nn.Parameter(log_alpha))
        self._make_vmap()
        observation = self.tensor_keys.observation
        self.set_keys(**keys_from_actor(actor_network, self.qvalue_network.in_keys, observation))
        use = "its actions (and Eq. 8's uniform ones, in a conservative loss)"  # named where there is no box
        low, high = checks.action_bounds(
            action_spec, actor_network, self.tensor_keys.action, name=name, use=use
        )
        self.register_buffer("action_low", low.to(device))
        self.register_buffer("action_high", high.to(device))
        if target_entropy == "auto":
            target_entropy = -float(low.numel())
        self.register_buffer("target_entropy", torch.tensor(float(target_entropy), device=device))
        self.scalar_output_mode = checks.check_scalar_output_mode(reduction, scalar_output_mode, name)

    def _make_vmap(self) -> None:
        """The critic ensemble's evaluator (rebuilt by ``set_vmap_randomness``)."""
        self.critic_ensemble = CriticEnsemble(
            self.qvalue_network,
            self.tensor_keys.state_action_value,
            randomness=self.vmap_randomness,
            pseudo_vmap=self.deactivate_vmap,
        )

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        self.critic_ensemble.out_key = self.tensor_keys.state_action_value
        if self._value_estimator is not None:
            self._value_estimator.set_keys(**{key: getattr(self.tensor_keys, key) for key in _VALUE_KEYS})
        self._in_keys = None  # read again from the new keys

    def make_value_estimator(self, value_type: ValueEstimators = None, **hyperparams):
        value_type, hp = self._prepare_value_estimator_kwargs(value_type, **hyperparams)
        if value_type is None:
            return self
        keys = {"value_target": "value_target", **{k: getattr(self.tensor_keys, k) for k in _VALUE_KEYS}}
        supported = self.SUPPORTED_VALUE_ESTIMATORS
        dispatch_value_estimator(
            self, value_type, supported=supported, tensor_keys=keys, value_network=None, **hp
        )

    @property
    def context_keys(self) -> list[NestedKey]:
        """The keys the actor or the critic reads besides the observation and the action (a goal, ...)."""
        keys = self.tensor_keys
        read = list(self.actor_network.in_keys) + list(self.qvalue_network.in_keys)
        return list(dict.fromkeys(k for k in read if k not in (keys.observation, keys.action)))

    def __init_subclass__(cls, **kwargs) -> None:
        super().__init_subclass__(**kwargs)
        for old, new in _RENAMED_SEAM.items():
            if old in vars(cls):
                raise TypeError(f"{cls.__name__}.{old} is not read: the critic-loss seam names it {new}")

    @property
    def sample_state_keys(self) -> list[NestedKey]:
        """The batch keys of the states :meth:`critic_samples` reads beyond SAC's, checked like the
        observation (dtype and dim) and added to ``in_keys``; none here."""
        return []

    @property
    def in_keys(self):
        if self._in_keys is None:
            keys = [*sac_in_keys(self.tensor_keys, self.context_keys), *self.sample_state_keys]
            self._in_keys = list(dict.fromkeys(keys))
        return self._in_keys

    @in_keys.setter
    def in_keys(self, values):
        self._in_keys = values

    @property
    def out_keys(self):
        """forward's entries, in order (the tuple a keyword call returns)."""
        if self._out_keys is None:
            exclude = self.reduction == "none" and self.scalar_output_mode == "exclude"
            self._out_keys = list(self.loss_keys) + ([] if exclude else list(self.diagnostic_keys))
        return self._out_keys

    @out_keys.setter
    def out_keys(self, values):
        self._out_keys = values

    @property
    def alpha(self) -> Tensor:
        """The temperature tau, detached (log alpha clamped into [min_alpha, max_alpha] first)."""
        if self.min_log_alpha is not None or self.max_log_alpha is not None:
            self.log_alpha.data.clamp_(self.min_log_alpha, self.max_log_alpha)
        return self.log_alpha.detach().exp()

    @property
    def target_temperature(self) -> Tensor:
        """The temperature at which Eq. 3's target subtracts log pi(a'|s'): :attr:`alpha`, or 0 with
        ``deterministic_backup``."""
        return torch.zeros_like(self.alpha) if self.deterministic_backup else self.alpha

    def check_batch(self, tensordict: TensorDictBase, keys: list[NestedKey] | None = None) -> None:
        """Raises one clear error for missing ``keys`` (default: ``in_keys``), wrong dtypes or a wrong
        state or action dim in ``tensordict`` (:func:`~oscar_torchrl.objectives.checks.check_batch`)."""
        checks.check_batch(
            tensordict,
            self.in_keys if keys is None else keys,
            tensor_keys=self.tensor_keys,
            name=type(self).__name__,
            described_as=self._description,
            state_keys=[("next", self.tensor_keys.observation), *self.sample_state_keys],
            action_box=self.action_low,
            critic_in_keys=self.qvalue_network.in_keys,
            critic_in_features=self.critic_ensemble.in_features(self.qvalue_network_params),
        )

    def _description(self) -> str:
        """The loss and its settings (``extra_repr``), for an error message: called only on the error's
        path, so that a compiled forward does not trace the formatting."""
        settings = self.extra_repr()
        return f"{type(self).__name__} ({settings})" if settings else type(self).__name__

    def state_inputs(self, source: TensorDictBase) -> TensorDictBase:
        """The actor's and critic's inputs but the action, from ``source`` (a batch, or its "next"):
        the observation and the context keys."""
        return source.select(self.tensor_keys.observation, *self.context_keys)

    def policy_distribution(self, inputs: TensorDictBase, params=None):
        """pi(.|s) at the actor's ``inputs``, with ``params`` (default: the current parameters)."""
        params = self.actor_network_params if params is None else params
        with (
            set_exploration_type(ExplorationType.RANDOM),
            params.to_module(self.actor_network, preserve_module_state=False),
        ):
            return self.actor_network.get_dist(inputs.copy())  # get_dist writes its parameters in place

    def policy_sample(self, inputs: TensorDictBase, sample_shape=(), params=None) -> tuple[Tensor, Tensor]:
        """A reparameterised a ~ pi(.|s) of ``sample_shape`` and log pi(a|s), at the actor's ``inputs``
        (:meth:`state_inputs`), with the actor's ``params`` (default: the current parameters)."""
        dist = self.policy_distribution(inputs, params)
        with set_composite_lp_aggregate(True):
            return rsample_and_log_prob(dist, sample_shape)

    def critic_values(self, inputs: TensorDictBase, action: Tensor, params=None) -> Tensor:
        """Q_k(s, a) of every critic k, (K, *action.shape[:-1]), at the critic's other ``inputs``
        (:meth:`state_inputs`), with ``params`` (default: the current critics'): one fused call."""
        params = self.qvalue_network_params if params is None else params
        batch = action.shape[:-1]
        if inputs.batch_size != batch:
            inputs = inputs.expand(batch)
        action_key = self.tensor_keys.action
        critic_inputs = inputs.select(*[k for k in self.critic_ensemble.in_keys if k != action_key])
        critic_inputs.set(action_key, action)
        return self.critic_ensemble(critic_inputs, params)

    @property
    def target_actor_params(self) -> TensorDictParams:
        """The actor's parameters that the TD target reads: the target actor's with ``delay_actor``."""
        return self.target_actor_network_params if self.delay_actor else self.actor_network_params

    def next_state_value(self, next_inputs: TensorDictBase) -> Tensor:
        """V(s') of Eq. 3's target, min_k Q'_k(s', a') - tau log pi(a'|s'), a' ~ pi(s'), at the
        next states' ``next_inputs`` (the target critics; no gradient is taken)."""
        action, log_prob = self.policy_sample(next_inputs, (), self.target_actor_params)
        value = self.critic_values(next_inputs, action, self.target_qvalue_network_params)
        if not self.deterministic_backup:
            value = value - self.alpha * log_prob
        return value.min(0)[0]

    def td_target(self, tensordict: TensorDictBase) -> Tensor:
        """Eq. 3's target y = r + gamma (1 - terminated) V(s'); with ``skip_done_states`` V runs only at
        next states that are not terminated (the others are masked: the target is unchanged)."""
        with torch.no_grad():
            next_td = tensordict.get("next")
            next_inputs = self.state_inputs(next_td)
            if self.skip_done_states:
                live = ~next_td.get(self.tensor_keys.terminated).reshape(next_td.shape)
                next_value = torch.zeros(next_td.shape, device=live.device, dtype=self.action_low.dtype)
                if live.any():
                    next_value[live] = self.next_state_value(next_inputs[live]).to(next_value.dtype)
            else:
                next_value = self.next_state_value(next_inputs)
            td = tensordict.clone(False)
            td.set(("next", self.value_estimator.tensor_keys.value), next_value.unsqueeze(-1))
            return self.value_estimator.value_estimate(td).squeeze(-1)

    def _flat(self, tensordict: TensorDictBase) -> TensorDictBase:
        return tensordict.reshape(-1) if tensordict.ndim != 1 else tensordict

    def _per_sample(self, loss: Tensor, tensordict: TensorDictBase, batch: TensorDictBase) -> Tensor:
        """``loss`` (a row per row of ``batch``) weighted, reduced, or in the caller's batch shape."""
        reduced = self._reduce_loss(loss, tensordict=batch, weights=self._maybe_get_priority_weight(batch))
        return reduced.reshape(tensordict.shape) if self.reduction == "none" else reduced

    # ---- the critic's loss: its one seam, critic_samples and critic_terms ---------------------

    def critic_samples(self, batch: TensorDictBase) -> CriticSamples | None:
        """The samples the critic's loss evaluates beside the flattened ``batch``'s pairs, in the same
        call of the ensemble; None (SAC's: the pairs alone)."""
        return None

    def critic_terms(
        self, tensordict: TensorDictBase, batch: TensorDictBase, evaluation: CriticEvaluation
    ) -> dict:
        """The terms a subclass adds to the TD error, from the one ``evaluation`` of the ensemble on
        the flattened ``batch`` (the pairs' inputs, actions and Q, and :meth:`critic_samples`' Q):
        each entry named in :attr:`loss_keys` (in ``tensordict``'s shape with ``reduction="none"``)
        is a loss of :meth:`forward`, each in :attr:`diagnostic_keys` a diagnostic. SAC's: none."""
        return {}

    def evaluate_critics(
        self, batch: TensorDictBase, samples: CriticSamples | None = None
    ) -> CriticEvaluation:
        """Q of every critic on the flattened ``batch``'s pairs and on ``samples``, in one call."""
        inputs, action = self.state_inputs(batch), batch.get(self.tensor_keys.action)
        if samples is None:
            return CriticEvaluation(inputs, action, self.critic_values(inputs, action))
        m, b_s = samples.actions.shape[:2]
        every_input = torch.cat([inputs, samples.inputs.expand(m, b_s).reshape(m * b_s)])
        q = self.critic_values(every_input, torch.cat([action, samples.actions.flatten(0, 1)]))
        pairs = action.shape[0]
        return CriticEvaluation(inputs, action, q[:, :pairs], samples, q[:, pairs:].unflatten(1, (m, b_s)))

    def td_terms(
        self, tensordict: TensorDictBase, batch: TensorDictBase, target: Tensor, q_data: Tensor
    ) -> dict:
        """The TD part of Eq. 3 against ``target`` (``loss_qvalue``, summed over critics) and
        ``td_error``; the per-transition TD error (max over critics) is written under
        ``tensordict``'s ``priority`` key, in its own shape, for prioritized replay."""
        loss_qvalue = distance_loss(q_data, target.expand_as(q_data), loss_function=self.loss_function)
        td_error = (q_data - target).detach().abs()
        tensordict.set(self.tensor_keys.priority, td_error.max(0)[0].reshape(tensordict.shape))
        return {
            "loss_qvalue": self._per_sample(loss_qvalue.sum(0), tensordict, batch),
            "td_error": td_error.mean(),
        }

    def qvalue_loss(self, tensordict: TensorDictBase) -> tuple[Tensor, dict]:
        """The TD part of Eq. 3, summed over critics; metadata: ``td_error``, ``q_data``."""
        self.check_batch(tensordict, sac_in_keys(self.tensor_keys, self.context_keys))
        batch = self._flat(tensordict)
        target = self.td_target(batch)
        q_data = self.evaluate_critics(batch).q_data
        out = self.td_terms(tensordict, batch, target, q_data)
        return out.pop("loss_qvalue"), {**out, "q_data": q_data.detach().mean()}

    def actor_loss(self, tensordict: TensorDictBase) -> tuple[Tensor, dict]:
        """Eq. 9 on dataset states, tau log pi(a|s) - min_k Q_k(s, a); metadata: log pi (under ``log_prob``), ``entropy``."""
        self.check_batch(tensordict, actor_in_keys(self.tensor_keys, self.context_keys))
        return self._actor_loss(tensordict)

    def _actor_loss(self, tensordict: TensorDictBase) -> tuple[Tensor, dict]:
        batch = self._flat(tensordict)
        inputs = self.state_inputs(batch)
        new_action, log_prob = self.policy_sample(inputs)
        q_new = self.critic_values(inputs, new_action, self.qvalue_network_params.detach())
        loss_actor = self._per_sample(self.alpha * log_prob - q_new.min(0)[0], tensordict, batch)
        log_prob = log_prob.detach()
        return loss_actor, {self.tensor_keys.log_prob: log_prob, "entropy": -log_prob.mean()}

    def alpha_loss(self, tensordict, mask_tensordict: TensorDictBase | None = None) -> tuple[Tensor, dict]:
        """SAC's temperature loss towards ``target_entropy``, on :meth:`actor_loss`'s metadata (log pi
        under ``log_prob``) or on a batch (log pi drawn); prioritized weights from ``mask_tensordict``."""
        log_prob = tensordict.get(self.tensor_keys.log_prob, None)
        if log_prob is None:
            mask_tensordict = tensordict if mask_tensordict is None else mask_tensordict
            with torch.no_grad():
                _, log_prob = self.policy_sample(self.state_inputs(self._flat(tensordict)))
        loss_alpha = -self.log_alpha * (log_prob.detach() + self.target_entropy)
        if mask_tensordict is None:
            return self._reduce_loss(loss_alpha), {}
        return self._per_sample(loss_alpha, mask_tensordict, self._flat(mask_tensordict)), {}

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        self.check_batch(tensordict)
        batch = self._flat(tensordict)
        target = self.td_target(batch)
        evaluation = self.evaluate_critics(batch, self.critic_samples(batch))
        entries = {
            **self.td_terms(tensordict, batch, target, evaluation.q_data),
            **self.critic_terms(tensordict, batch, evaluation),
            "q_data": evaluation.q_data.detach().mean(),
        }
        loss_actor, actor_metadata = self._actor_loss(tensordict)
        loss_alpha, _ = self.alpha_loss(actor_metadata, mask_tensordict=tensordict)
        entries.update(loss_actor=loss_actor, loss_alpha=loss_alpha)
        entries.update(alpha=self.alpha, entropy=actor_metadata["entropy"])
        losses = {key: entries[key] for key in self.loss_keys if key in entries}
        diagnostics = {key: entries[key] for key in self.diagnostic_keys if key in entries}
        if self.reduction != "none":
            return TensorDict({**losses, **diagnostics}, batch_size=[])
        result = TensorDict(losses, batch_size=tensordict.shape)
        if self.scalar_output_mode == "non_tensor":
            for key, value in diagnostics.items():
                result.set_non_tensor(key, value)
        return result
