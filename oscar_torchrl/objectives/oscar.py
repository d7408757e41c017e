"""OSCARLoss: SAC with an ensemble of critics plus OSCAR's OOD-state conservative term (Eq. 3, 8, 9).

CQLHLoss is the same loss with Eq. 8 taken at the dataset's states: CQL(H).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import torch
import torch.distributions as D
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import (
    ProbabilisticTensorDictSequential,
    TensorDictModule,
    composite_lp_aggregate,
    dispatch,
    set_composite_lp_aggregate,
)
from tensordict.utils import NestedKey
from torch import Tensor
from torchrl.data.tensor_specs import Binary, Bounded, Categorical, Composite, OneHot, TensorSpec
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import TanhNormal
from torchrl.modules.distributions.utils import rsample_and_log_prob
from torchrl.objectives.common import LossModule
from torchrl.objectives.utils import (
    _GAMMA_LMBDA_DEPREC_ERROR,
    ValueEstimators,
    dispatch_value_estimator,
    distance_loss,
)

from oscar_torchrl.data.buffers import OOD_KEY, PRIORITY_KEY
from oscar_torchrl.modules.ensemble import CriticEnsemble

__all__ = ["LOSS_FUNCTIONS", "OSCARLoss", "check_hyperparameters"]

#: the TD error's distance functions (torchrl's distance_loss)
LOSS_FUNCTIONS = ("l2", "l1", "smooth_l1")


#: ``reduction``'s values, and ``scalar_output_mode``'s (what ``reduction="none"`` does with scalars)
REDUCTIONS = ("mean", "sum", "none")
SCALAR_OUTPUT_MODES = ("exclude", "non_tensor")


def check_hyperparameters(
    *,
    num_qvalue_nets: int,
    loss_function: str,
    beta: float | None = None,
    num_random: int | None = None,
    with_lagrange: bool = False,
    reduction: str = "mean",
    scalar_output_mode: str | None = None,
) -> None:
    """Raises ValueError naming the first of OSCARLoss's hyperparameters that is out of range
    (``beta`` and ``num_random`` only if given: the other critic losses have none)."""
    checks = (
        (num_qvalue_nets >= 1, f"num_qvalue_nets must be >= 1, got {num_qvalue_nets}"),
        (beta is None or beta >= 0, f"beta must be >= 0, got {beta}"),
        (num_random is None or num_random >= 1, f"num_random must be >= 1, got {num_random}"),
        (
            loss_function in LOSS_FUNCTIONS,
            f"loss_function must be one of {', '.join(LOSS_FUNCTIONS)}, got {loss_function!r}",
        ),
        (
            not with_lagrange or (beta is not None and beta > 0),
            f"with_lagrange tunes the conservative weight beta * alpha_prime, so it needs beta > 0, got {beta}",
        ),
        (reduction in REDUCTIONS, f"reduction must be one of {', '.join(REDUCTIONS)}, got {reduction!r}"),
        (
            scalar_output_mode is None or scalar_output_mode in SCALAR_OUTPUT_MODES,
            f"scalar_output_mode must be one of {', '.join(SCALAR_OUTPUT_MODES)}, got {scalar_output_mode!r}",
        ),
    )
    for ok, message in checks:
        if not ok:
            raise ValueError(message)


_DISCRETE_SPECS = (OneHot, Categorical, Binary)  # MultiOneHot, MultiCategorical subclass these
_DISCRETE_DISTRIBUTIONS = (D.Categorical, D.OneHotCategorical, D.Bernoulli, D.Binomial)


def _rsample_and_log_prob(dist, sample_shape=()) -> tuple[Tensor, Tensor]:
    with set_composite_lp_aggregate(True):
        return rsample_and_log_prob(dist, sample_shape)


def _key_name(key: NestedKey) -> str:
    return repr(key) if isinstance(key, tuple) else f"'{key}'"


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

    OSCAR is continuous-action only: a discrete action spec or a discrete policy
    distribution is refused.

    The sub-losses are TorchRL's: :meth:`qvalue_loss`, :meth:`conservative_loss`,
    :meth:`actor_loss` and :meth:`alpha_loss` each return ``(loss, metadata)``, so
    a pipeline can step the actor on its own (delayed policy updates, a
    behaviour-cloning warm-up); :meth:`forward` assembles them, evaluating the
    critic ensemble once for the TD and conservative terms together. Called in
    that order from the same RNG state (and ``alpha_loss`` given the batch as its
    ``mask_tensordict``, for prioritized weights), the sub-losses give forward's
    entries, up to floating-point rounding.

    With ``beta=0`` the losses are exactly TorchRL's ``SACLoss(loss_function="l2")``
    with ``num_qvalue_nets`` critics (the paper's beta = 0 ablation); the OOD
    Q-value is then still reported.

    Returned entries: ``loss_qvalue`` (TD part, summed over critics as in TorchRL's
    SACLoss and d3rlpy), ``loss_conservative`` (beta times Eq. 8, summed over
    critics), ``loss_actor`` (Eq. 9), ``loss_alpha``, ``loss_alpha_prime`` (with
    ``with_lagrange``), and detached diagnostics: ``alpha``, ``entropy``, ``q_data``
    (mean Q on dataset pairs), ``q_ood`` (mean Q on OOD states with policy actions),
    ``conservative_gap`` (``q_data - q_ood``), ``conservative_term`` (Eq. 8, averaged
    over critics, without beta), ``alpha_prime`` (with ``with_lagrange``), ``td_error``
    (mean absolute TD error). Each call writes the per-transition TD error (the max
    over critics) under the ``priority`` key of the batch, for prioritized replay.

    Dtypes: the batch's states and actions must have the networks' floating dtype
    (float32 for the default modules); nothing is cast silently, and a mismatch
    is refused with the key and the fix.

    Args:
        actor_network: a probabilistic actor (e.g. TanhNormal) over a continuous
            action. It may read any keys beside the observation (a goal, a
            context); the loss passes the batch's values of those keys, and for
            OOD states substitutes only the observation.
        qvalue_network: a critic reading the observation, the action and any
            other keys, writing ``"state_action_value"``; copied
            ``num_qvalue_nets`` times with independent initialisations, or a list
            of critics, and evaluated for all of them at once
            (:class:`~oscar_torchrl.modules.ensemble.CriticEnsemble`).

    Keyword Args:
        num_qvalue_nets: critics in the ensemble (Table A1: 3).
        beta: weight of the conservative term (0.5; 5 for medium-expert and expert).
        num_random: N, the uniform and the policy samples per OOD state (10).
        action_spec: the action box for the uniform samples; defaults to the actor's
            spec. An unbounded spec takes the bounds of the actor's TanhNormal; with
            neither, the loss is refused.
        alpha_init, min_alpha, max_alpha, fixed_alpha, target_entropy: SAC's
            temperature; ``target_entropy="auto"`` is -|A|.
        deterministic_backup: drop the entropy term from the TD target.
        max_q_backup: CQL's backup, min_k max_j Q'_k(s', a'_j) over N policy
            actions at s' (no entropy term). Not the paper's.
        with_lagrange, lagrange_thresh: tune the conservative weight by dual
            gradient descent, as CQL(H) with a Lagrange multiplier: the term
            becomes beta * alpha' * (Eq. 8 - lagrange_thresh), and
            ``loss_alpha_prime`` = -alpha' * (Eq. 8 - lagrange_thresh) trains
            ``log_alpha_prime`` (initial alpha' = 1), so alpha' grows while Eq. 8
            stays above the threshold and shrinks below it. Not the paper's.
        loss_function: the TD error's distance: ``"l2"`` (the default, the paper's
            squared error :math:`(Q-y)^2`, without its 1/2), ``"l1"`` or
            ``"smooth_l1"``. TorchRL's SACLoss defaults to ``"smooth_l1"``.
        delay_actor: keep a target actor for the TD target (updated by ``SoftUpdate``).
        delay_qvalue: keep target critics (updated by ``SoftUpdate``).
        separate_losses: parameters the critic shares with the actor are trained
            by the actor's loss only.
        skip_done_states: run the actor and critics only at next states that are
            not terminated (the target masks the others; truncations still bootstrap).
        deactivate_vmap: a critic that is not on the fused path (any but a ReLU MLP) is
            evaluated by a loop over the critics instead of vmap.
        use_prioritized_weights: ``"auto"`` or ``True`` weights the TD, actor and
            temperature losses by the batch's ``priority_weight`` where present;
            Eq. 8 compares the batch with OOD states the sampler did not draw, and
            is not weighted.
        reduction: ``"mean"`` (default), ``"sum"`` or ``"none"``; ``"none"`` gives every
            loss per transition, in the batch's shape, with Eq. 8's row i taken at the
            i-th OOD state (so as many OOD states as transitions are needed).
        scalar_output_mode: with ``reduction="none"``, ``"exclude"`` leaves the
            scalar diagnostics out, ``"non_tensor"`` keeps them as non-tensor entries.

    gamma goes through :meth:`make_value_estimator`.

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
    class _AcceptedKeys:
        """Configurable tensordict keys, set with ``.set_keys(name=key)``.

        The observation, action and log-prob keys default to the actor's, as in
        TorchRL's SACLoss: its single input key that the critic also reads, its
        sample key and its log-prob key.

        Attributes:
            observation: dataset states s (and, under "next", s'). Defaults to ``"observation"``.
            action: dataset actions a. Defaults to ``"action"``.
            ood_observation: OOD states from D_ood. Defaults to ``("ood", "observation")``.
            reward, done, terminated: read under "next". ``terminated`` stops
                bootstrapping; a truncation does not.
            value: the next-state value written for the value estimator.
            state_action_value: the critic's output key.
            log_prob: where :meth:`OSCARLoss.actor_loss`'s metadata carries
                log pi(a|s) for :meth:`OSCARLoss.alpha_loss`. Defaults to SACLoss's
                (``"sample_log_prob"`` or ``"action_log_prob"``).
            priority: where the per-sample TD error is written (for prioritized replay).
            priority_weight: importance weights read for prioritized replay.
        """

        observation: NestedKey = "observation"
        action: NestedKey = "action"
        ood_observation: NestedKey = OOD_KEY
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
                self.log_prob = (
                    "sample_log_prob" if composite_lp_aggregate(nowarn=True) else "action_log_prob"
                )

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    default_value_estimator = ValueEstimators.TD0
    # offline batches are independent transitions, not trajectories: only the one-step target applies
    SUPPORTED_VALUE_ESTIMATORS = (ValueEstimators.TD0,)
    #: forward's loss entries (``loss_alpha_prime`` with ``with_lagrange``), then its detached diagnostics
    loss_keys = ("loss_qvalue", "loss_conservative", "loss_actor", "loss_alpha", "loss_alpha_prime")
    diagnostic_keys = (
        "alpha",
        "entropy",
        "q_data",
        "q_ood",
        "conservative_gap",
        "conservative_term",
        "alpha_prime",
        "td_error",
    )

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
        beta: float = 0.5,
        num_random: int = 10,
        action_spec: TensorSpec | None = None,
        alpha_init: float = 1.0,
        min_alpha: float | None = None,
        max_alpha: float | None = None,
        fixed_alpha: bool = False,
        target_entropy: str | float = "auto",
        deterministic_backup: bool = False,
        max_q_backup: bool = False,
        with_lagrange: bool = False,
        lagrange_thresh: float = 0.0,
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
        check_hyperparameters(
            num_qvalue_nets=num_qvalue_nets,
            beta=beta,
            num_random=num_random,
            loss_function=loss_function,
            with_lagrange=with_lagrange,
            reduction=reduction,
            scalar_output_mode=scalar_output_mode,
        )
        self._in_keys = None
        self._out_keys = None
        super().__init__()
        self.reduction = reduction
        self.use_prioritized_weights = use_prioritized_weights
        self.deactivate_vmap = deactivate_vmap
        self._check_continuous_policy(actor_network)

        self.delay_actor = delay_actor
        self.convert_to_functional(actor_network, "actor_network", create_target_params=delay_actor)
        self.delay_qvalue = delay_qvalue
        self.num_qvalue_nets = num_qvalue_nets
        # separate_losses: parameters the critic shares with the actor (a trunk) are the actor's,
        # detached in the critic's copy, so only the actor's loss trains them
        self.convert_to_functional(
            qvalue_network,
            "qvalue_network",
            num_qvalue_nets,
            create_target_params=delay_qvalue,
            compare_against=list(self.actor_network_params.values(True, True)) if separate_losses else None,
        )
        self.separate_losses = separate_losses
        self.beta = float(beta)
        self.num_random = int(num_random)
        self.loss_function = loss_function
        self.deterministic_backup = deterministic_backup
        self.max_q_backup = max_q_backup
        self.skip_done_states = skip_done_states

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
        self.with_lagrange = with_lagrange
        if with_lagrange:
            self.lagrange_thresh = float(lagrange_thresh)
            self.register_parameter("log_alpha_prime", torch.nn.Parameter(torch.zeros((), device=device)))

        self._make_vmap()
        self._set_keys_from_actor(actor_network)
        low, high = self._action_bounds(action_spec, actor_network)
        self.register_buffer("action_low", low.to(device))
        self.register_buffer("action_high", high.to(device))
        # log U(a) for the uniform distribution over the action box
        self.register_buffer("uniform_log_prob", -(high - low).log().sum().to(device))
        if target_entropy == "auto":
            target_entropy = -float(low.numel())
        self.register_buffer("target_entropy", torch.tensor(float(target_entropy), device=device))

        if reduction == "none" and scalar_output_mode is None:
            warnings.warn(
                f"{type(self).__name__} with reduction='none' leaves its scalar diagnostics (alpha, entropy, "
                "q_data, ...) out of the output; pass scalar_output_mode='exclude' to silence this, or "
                "'non_tensor' to keep them as non-tensor entries (as TorchRL's SACLoss)",
                category=UserWarning,
                stacklevel=2,
            )
            scalar_output_mode = "exclude"
        self.scalar_output_mode = scalar_output_mode

    def _make_vmap(self) -> None:
        """The critic ensemble's evaluator (rebuilt by ``set_vmap_randomness``)."""
        self.critic_ensemble = CriticEnsemble(
            self.qvalue_network,
            self.tensor_keys.state_action_value,
            randomness=self.vmap_randomness,
            pseudo_vmap=self.deactivate_vmap,
        )

    def _set_keys_from_actor(self, actor_network) -> None:
        """The action and log-prob keys from the actor's, as TorchRL's SACLoss takes them, and the
        observation key from an actor with one input, which the critic reads too."""
        keys = {}
        samples = list(getattr(actor_network, "dist_sample_keys", None) or [])
        log_probs = list(getattr(actor_network, "log_prob_keys", None) or [])
        if len(samples) == 1:
            keys["action"] = samples[0]
        if len(log_probs) == 1:
            keys["log_prob"] = log_probs[0]
        inputs = list(actor_network.in_keys)
        if (
            len(inputs) == 1
            and inputs[0] in self.qvalue_network.in_keys
            and self.tensor_keys.observation not in inputs
        ):
            keys["observation"] = inputs[0]  # an actor of the observation alone: that is its one input
        if keys:
            self.set_keys(**keys)

    @staticmethod
    def _check_continuous_policy(actor_network) -> None:
        distributions = [getattr(m, "distribution_class", None) for m in actor_network.modules()]
        discrete = [
            d for d in distributions if isinstance(d, type) and issubclass(d, _DISCRETE_DISTRIBUTIONS)
        ]
        if discrete:
            distribution = discrete[0]
            raise ValueError(
                f"OSCARLoss is for continuous actions only: the actor's distribution is {distribution.__name__}"
            )

    def _action_bounds(self, action_spec, actor_network) -> tuple[Tensor, Tensor]:
        """The action box of Eq. 8's uniform samples: the spec's bounds, or, for an unbounded spec,
        the bounds of the actor's TanhNormal (whose support they are)."""
        name = type(self).__name__
        if action_spec is None:
            action_spec = getattr(actor_network, "spec", None)
        if isinstance(action_spec, Composite):
            action_spec = action_spec.get(self.tensor_keys.action, None)
        if isinstance(action_spec, _DISCRETE_SPECS) or (
            action_spec is not None and not action_spec.dtype.is_floating_point
        ):
            raise ValueError(
                f"{name} is for continuous actions only: got a {type(action_spec).__name__} action spec "
                f"of dtype {action_spec.dtype}; Eq. 8 draws uniform actions from a bounded box of real actions"
            )
        shape = None if action_spec is None else action_spec.shape
        bounds = None
        if isinstance(action_spec, Bounded):
            low, high = (torch.as_tensor(b, dtype=torch.float32) for b in (action_spec.low, action_spec.high))
            if (high <= low).any():
                raise ValueError(
                    f"{name}: the action spec's box is empty in some dim (low {low.tolist()}, high "
                    f"{high.tolist()}); Eq. 8's uniform actions need high > low in every dim"
                )
            if torch.isfinite((high - low).log().sum()):  # a box whose volume U(a) is finite in float32
                bounds = (low, high)
        if bounds is None:  # an Unbounded spec (its "bounds" are +-float max), or none
            bounds = self._tanh_normal_bounds(actor_network)
        if bounds is None:
            raise ValueError(
                f"{name} needs a bounded action box for Eq. 8's uniform samples: the action spec "
                f"({type(action_spec).__name__}) has no finite bounds and the actor's distribution is no "
                f"TanhNormal; pass action_spec=Bounded(low, high, shape)"
            )
        low, high = (torch.as_tensor(b, dtype=torch.float32) for b in bounds)
        if shape is None or len(shape) == 0:
            if low.ndim == 0:
                raise ValueError(
                    f"{name} cannot tell the action's dim: the actor has no action spec; "
                    f"pass action_spec=Bounded(low, high, shape)"
                )
            shape = low.shape
        return low.expand(shape).clone(), high.expand(shape).clone()

    @staticmethod
    def _tanh_normal_bounds(actor_network):
        for module in actor_network.modules():
            distribution = getattr(module, "distribution_class", None)
            if isinstance(distribution, type) and issubclass(distribution, TanhNormal):
                kwargs = getattr(module, "distribution_kwargs", None) or {}
                return kwargs.get("low", -1.0), kwargs.get("high", 1.0)  # TanhNormal's defaults
        return None

    # ---- keys and value estimator, as in TorchRL's losses -------------------------------

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        self.critic_ensemble.out_key = self.tensor_keys.state_action_value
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

    @property
    def context_keys(self) -> list[NestedKey]:
        """The keys the actor or the critic reads besides the observation and the action (a goal, ...)."""
        keys = self.tensor_keys
        read = list(self.actor_network.in_keys) + list(self.qvalue_network.in_keys)
        return list(dict.fromkeys(k for k in read if k not in (keys.observation, keys.action)))

    def _needs_conservative_states(self) -> bool:
        return self.beta > 0

    def _set_in_keys(self):
        keys = self.tensor_keys
        inputs = [keys.observation, *self.context_keys]
        in_keys = [
            *inputs,
            keys.action,
            *[("next", key) for key in inputs],
            ("next", keys.reward),
            ("next", keys.done),
            ("next", keys.terminated),
        ]
        if self._needs_conservative_states():
            in_keys.append(keys.ood_observation)
        self._in_keys = list(dict.fromkeys(in_keys))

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
        """forward's entries, in order (the tuple a keyword call returns)."""
        if self._out_keys is None:
            losses = [k for k in self.loss_keys if k != "loss_alpha_prime" or self.with_lagrange]
            diagnostics = [k for k in self.diagnostic_keys if k != "alpha_prime" or self.with_lagrange]
            if self.beta == 0:  # no conservative term: the OOD diagnostics only with OOD states in the batch
                diagnostics = [
                    k for k in diagnostics if k not in ("q_ood", "conservative_gap", "conservative_term")
                ]
            if self.reduction == "none" and self.scalar_output_mode == "exclude":
                diagnostics = []
            self._out_keys = losses + diagnostics
        return self._out_keys

    @out_keys.setter
    def out_keys(self, values):
        self._out_keys = values

    @property
    def _alpha(self) -> Tensor:
        if self.min_log_alpha is not None or self.max_log_alpha is not None:
            self.log_alpha.data.clamp_(self.min_log_alpha, self.max_log_alpha)
        return self.log_alpha.detach().exp()

    @property
    def _alpha_prime(self) -> Tensor:
        """The Lagrange multiplier on the conservative term (``with_lagrange``), capped as in CQLLoss."""
        return self.log_alpha_prime.exp().clamp_max(1e6)

    # ---- checks at the door ----------------------------------------------------------------

    def _accepted_key_name(self, key: NestedKey) -> str | None:
        for name, value in vars(self.tensor_keys).items():
            if value == key or ("next", value) == key:
                return name
        return None

    def check_batch(self, tensordict: TensorDictBase, keys: list[NestedKey] | None = None) -> None:
        """Raises one clear error for missing keys, wrong dtypes or a wrong state dim in ``tensordict``."""
        keys = self.in_keys if keys is None else keys
        present = set(tensordict.keys(include_nested=True, leaves_only=True))
        missing = [
            key
            for key in keys
            if key not in present and (key if isinstance(key, tuple) else (key,)) not in present
        ]
        if missing:
            fixes = []
            for key in missing:
                name = self._accepted_key_name(key)
                if name is not None:
                    fixes.append(f"{name}=<your key>")
            hint = (
                f"; if your data names them otherwise, call loss.set_keys({', '.join(dict.fromkeys(fixes))})"
                if fixes
                else ""
            )
            raise KeyError(
                f"{type(self).__name__} (beta={self.beta:g}) needs the key(s) "
                f"{', '.join(_key_name(k) for k in missing)}, missing from the batch{hint}"
            )
        dtype = self.action_low.dtype
        for key in keys:
            value = tensordict.get(key)
            if (
                key
                in (
                    self.tensor_keys.observation,
                    self.tensor_keys.action,
                    self.tensor_keys.ood_observation,
                    ("next", self.tensor_keys.observation),
                )
                and value.dtype != dtype
            ):
                raise TypeError(
                    f"{type(self).__name__}: {_key_name(key)} is {value.dtype} but the networks are {dtype}: "
                    f"cast the data (e.g. data.float()) or the loss (loss.to({dtype}))"
                )
        obs_dim = tensordict.get(self.tensor_keys.observation).shape[-1]
        for key in (("next", self.tensor_keys.observation), self.tensor_keys.ood_observation):
            if key in keys and tensordict.get(key).shape[-1] != obs_dim:
                raise ValueError(
                    f"{type(self).__name__}: {_key_name(key)} has dim {tensordict.get(key).shape[-1]} "
                    f"but {_key_name(self.tensor_keys.observation)} has dim {obs_dim}"
                )
        action_dim = tensordict.get(self.tensor_keys.action).shape[-1]
        if action_dim != self.action_low.shape[-1]:
            raise ValueError(
                f"{type(self).__name__}: {_key_name(self.tensor_keys.action)} has dim {action_dim} "
                f"but the action spec has dim {self.action_low.shape[-1]}"
            )
        expected = self._expected_critic_in_features()
        if expected is not None:
            given = sum(tensordict.get(k).shape[-1] for k in self.qvalue_network.in_keys)
            if given != expected:
                raise ValueError(
                    f"{type(self).__name__}: the critic's inputs {list(self.qvalue_network.in_keys)} have "
                    f"{given} features in all but its first layer takes {expected} "
                    f"({_key_name(self.tensor_keys.observation)} has dim {obs_dim}): "
                    f"build the networks for this state dim"
                )

    def _expected_critic_in_features(self) -> int | None:
        if not self.critic_ensemble.fast:
            return None
        first = self.critic_ensemble.layers[0].name
        return self.qvalue_network_params.get(("module", first, "weight")).shape[-1]

    # ---- the pieces of the loss -----------------------------------------------------------

    def _inputs(self, source: TensorDictBase, observation: Tensor | None = None) -> TensorDictBase:
        """The actor's and critic's inputs from ``source`` (a batch, or its "next"), the observation replaced if given."""
        keys = self.tensor_keys
        context = self.context_keys
        if observation is None:
            return source.select(keys.observation, *context)
        if context and observation.shape[:-1] != source.batch_size:
            raise ValueError(
                f"{type(self).__name__}: {observation.shape[0]} OOD states cannot be paired with the batch's "
                f"{source.batch_size[0]} rows for the other inputs {context}: draw as many OOD states as transitions"
            )
        inputs = (
            source.select(*context)
            if context
            else TensorDict({}, observation.shape[:-1], device=observation.device)
        )
        inputs.set(keys.observation, observation)
        return inputs

    def _policy_dist(self, inputs: TensorDictBase, params=None):
        """pi(.|s) at the actor's ``inputs``, with ``params`` (default: the current parameters)."""
        params = self.actor_network_params if params is None else params
        with (
            set_exploration_type(ExplorationType.RANDOM),
            params.to_module(self.actor_network, preserve_module_state=False),
        ):
            return self.actor_network.get_dist(inputs.copy())  # get_dist writes its parameters in place

    def _policy(self, inputs: TensorDictBase, sample_shape=(), params=None) -> tuple[Tensor, Tensor]:
        """Reparameterised a ~ pi(.|s) and log pi(a|s) at the actor's ``inputs``, with ``params``
        (default: the current parameters)."""
        return _rsample_and_log_prob(self._policy_dist(inputs, params), sample_shape)

    def _qvalues(self, inputs: TensorDictBase, action: Tensor, params: TensorDictBase) -> Tensor:
        """Q_k(s, a) for every critic k: (K, *batch), at the critic's other ``inputs``."""
        batch = action.shape[:-1]
        if inputs.batch_size != batch:
            inputs = inputs.expand(batch)
        critic_inputs = inputs.select(
            *[k for k in self.qvalue_network.in_keys if k != self.tensor_keys.action]
        )
        critic_inputs.set(self.tensor_keys.action, action)
        return self.critic_ensemble(critic_inputs, params)

    def _next_state_value(self, next_inputs: TensorDictBase) -> Tensor:
        """V(s') = min_k Q'_k(s', a') - tau log pi(a'|s'), a' ~ pi(s'), or with ``max_q_backup``
        min_k max_j Q'_k(s', a'_j) over N policy actions (CQL's backup, without the entropy term)."""
        actor_params = self.target_actor_network_params if self.delay_actor else self.actor_network_params
        critics = self.target_qvalue_network_params
        if self.max_q_backup:
            actions, _ = self._policy(next_inputs, (self.num_random,), actor_params)
            return self._qvalues(next_inputs, actions, critics).max(1)[0].min(0)[0]
        action, log_prob = self._policy(next_inputs, (), actor_params)
        value = self._qvalues(next_inputs, action, critics)
        if not self.deterministic_backup:
            value = value - self._alpha * log_prob
        return value.min(0)[0]

    def td_target(self, tensordict: TensorDictBase) -> Tensor:
        """y = r + gamma (1 - terminated) V(s'), V as in :meth:`_next_state_value` (Eq. 3's target).

        With ``skip_done_states`` the actor and the critics run only at the next states that
        are not terminated: the target masks the others' value, so it is unchanged (a
        truncated state is still bootstrapped).
        """
        with torch.no_grad():
            next_td = tensordict.get("next")
            next_inputs = self._inputs(next_td)
            if self.skip_done_states:
                live = ~next_td.get(self.tensor_keys.terminated).reshape(next_td.shape)
                next_value = torch.zeros(next_td.shape, device=live.device, dtype=self.action_low.dtype)
                if live.any():
                    next_value[live] = self._next_state_value(next_inputs[live]).to(next_value.dtype)
            else:
                next_value = self._next_state_value(next_inputs)
            td = tensordict.clone(False)
            td.set(("next", self.value_estimator.tensor_keys.value), next_value.unsqueeze(-1))
            return self.value_estimator.value_estimate(td).squeeze(-1)

    def sample_ood_actions(self, ood_inputs: TensorDictBase) -> tuple[Tensor, Tensor, Tensor]:
        """Eq. 8's 2N action samples per OOD state, at the actor's ``ood_inputs`` (B rows).

        Returns N uniform actions (N, B, A), N current-policy actions (N, B, A)
        and their log pi(a|s) (N, B), all without gradient.
        """
        n, batch = self.num_random, ood_inputs.batch_size[0]
        with torch.no_grad():
            policy_action, policy_log_prob = self._policy(ood_inputs, (n,))
        uniform_action = self.action_low + (self.action_high - self.action_low) * torch.rand(
            (n, batch, self.action_low.shape[-1]), device=self.action_low.device
        )
        return uniform_action, policy_action, policy_log_prob

    def conservative_inputs(self, tensordict: TensorDictBase) -> TensorDictBase | None:
        """The inputs at which Eq. 8 pushes Q down: D_ood's states in the batch's other inputs."""
        ood = tensordict.get(self.tensor_keys.ood_observation, None)
        if ood is None:
            return None
        return self._inputs(tensordict, ood.reshape(-1, ood.shape[-1]))

    def conservative_action_samples(
        self, inputs: TensorDictBase, tensordict: TensorDictBase
    ) -> tuple[Tensor, Tensor]:
        """Eq. 8's importance-weighted samples at ``inputs``: actions (M, B, A) and log w (M, B).

        The first N rows are the uniform actions (w = U(a)), the next N the
        current-policy actions (w = pi(a|s), detached); M = 2N.
        """
        uniform_action, policy_action, policy_log_prob = self.sample_ood_actions(inputs)
        return torch.cat([uniform_action, policy_action]), self._uniform_and_policy_log_weights(
            policy_log_prob
        )

    def _uniform_and_policy_log_weights(self, policy_log_prob: Tensor) -> Tensor:
        """log w of N uniform samples (log U(a)) then N policy samples (log pi, detached): (2N, B)."""
        return torch.cat([self.uniform_log_prob.expand_as(policy_log_prob), policy_log_prob.detach()])

    @staticmethod
    def weighted_logsumexp(q_samples: Tensor, log_weight: Tensor) -> Tensor:
        """Eq. 8's first term per critic and conservative state: log (1/M) sum_j exp(Q_k(s, a_j) - log w_j).

        Args:
            q_samples: (K, M, B_s) Q on the M samples of each conservative state.
            log_weight: (M, B_s) the samples' log importance weights.

        Returns:
            (K, B_s).
        """
        return torch.logsumexp(q_samples - log_weight, dim=1) - math.log(q_samples.shape[1])

    @classmethod
    def weighted_logsumexp_penalty(cls, q_data: Tensor, q_samples: Tensor, log_weight: Tensor) -> Tensor:
        """Eq. 8 per critic k: mean_s [log (1/M) sum_j exp(Q_k(s, a_j) - log w_j)] - mean_D Q_k(s, a).

        The logsumexp runs over all M importance-weighted samples of each conservative
        state (OSCAR: N uniform actions, w = U(a), and N policy actions, w = pi(a|s)
        detached, at each OOD state; M = 2N). The one code path of Eq. 8, for training
        and for every sub-loss (per sample, with ``reduction="none"``, its row i is
        the logsumexp at the i-th conservative state minus Q at the i-th pair).

        Args:
            q_data: (K, B) Q on the dataset pairs.
            q_samples: (K, M, B_s) Q on the M samples of each conservative state.
            log_weight: (M, B_s) the samples' log importance weights.

        Returns:
            (K,) the penalty per critic.
        """
        return cls.weighted_logsumexp(q_samples, log_weight).mean(-1) - q_data.mean(-1)

    def _data_and_sample_values(
        self,
        data_inputs: TensorDictBase,
        action: Tensor,
        sample_inputs: TensorDictBase,
        sample_actions: Tensor,
    ) -> tuple[Tensor, Tensor]:
        """Q on the B dataset pairs and on the (M, B_s) samples, in one evaluation of the ensemble.

        Returns:
            q_data (K, B) and q_samples (K, M, B_s).
        """
        m, b_s = sample_actions.shape[:2]
        inputs = torch.cat([data_inputs, sample_inputs.expand(m, b_s).reshape(m * b_s)])
        q = self._qvalues(
            inputs, torch.cat([action, sample_actions.flatten(0, 1)]), self.qvalue_network_params
        )
        batch = action.shape[0]
        return q[:, :batch], q[:, batch:].unflatten(1, (m, b_s))

    # ---- the sub-losses, TorchRL's way: each returns (loss, metadata) ----------------------

    def _flat(self, tensordict: TensorDictBase) -> TensorDictBase:
        return tensordict.reshape(-1) if tensordict.ndim != 1 else tensordict

    def _per_sample(self, loss: Tensor, tensordict: TensorDictBase, batch: TensorDictBase, weights=None):
        """``loss`` (one value per row of the flattened ``batch``) reduced, or in the caller's batch shape."""
        reduced = self._reduce_loss(loss, tensordict=batch, weights=weights)
        return reduced.reshape(tensordict.shape) if self.reduction == "none" else reduced

    def _conservative_terms(self, tensordict, q_data, q_samples, log_weight) -> dict:
        """``loss_conservative``: beta * Eq. 8 summed over critics, with ``with_lagrange``
        beta * alpha' * (Eq. 8 - lagrange_thresh), alpha' detached; and ``loss_alpha_prime``,
        -alpha' * (mean_k Eq. 8_k - lagrange_thresh), Eq. 8 detached (dual gradient descent).

        With reduction ``"sum"`` or ``"none"`` each transition is paired with one conservative
        state, and row i is Eq. 8's logsumexp at the i-th state minus Q at the i-th pair.
        """
        per_critic = self.weighted_logsumexp_penalty(q_data, q_samples, log_weight)  # Eq. 8, (K,)
        out = {"conservative_term": per_critic.detach().mean()}
        if self.reduction == "mean":
            penalty = per_critic
        else:
            lse = self.weighted_logsumexp(q_samples, log_weight)  # (K, B_s)
            if lse.shape[-1] != q_data.shape[-1]:
                raise ValueError(
                    f"{type(self).__name__}: reduction={self.reduction!r} pairs each transition with one "
                    f"conservative state, but the batch has {q_data.shape[-1]} transitions and "
                    f"{lse.shape[-1]} OOD states: draw as many OOD states as transitions"
                )
            penalty = lse - q_data  # (K, B)
        terms = {}
        if self.with_lagrange:
            alpha_prime = self._alpha_prime
            terms["loss_conservative"] = (
                self.beta * alpha_prime.detach() * (penalty - self.lagrange_thresh).sum(0)
            )
            terms["loss_alpha_prime"] = -alpha_prime * (penalty.detach().mean(0) - self.lagrange_thresh)
            out["alpha_prime"] = alpha_prime.detach()
        else:
            terms["loss_conservative"] = self.beta * penalty.sum(0)
        for key, value in terms.items():
            if self.reduction == "sum":
                value = value.sum()
            elif self.reduction == "none":
                value = value.reshape(tensordict.shape)
            out[key] = value
        return out

    def _critic_terms(self, tensordict: TensorDictBase, *, td: bool, conservative: bool) -> dict:
        """The TD (Eq. 3) and conservative (beta * Eq. 8) terms, the ensemble evaluated once for both."""
        keys = self.tensor_keys
        batch = self._flat(tensordict)
        data_inputs = self._inputs(batch)
        action = batch.get(keys.action)
        out = {}
        target = self.td_target(batch) if td else None
        if conservative and self.beta > 0:
            inputs = self.conservative_inputs(batch)
            sample_actions, log_weight = self.conservative_action_samples(inputs, batch)
            q_data, q_samples = self._data_and_sample_values(data_inputs, action, inputs, sample_actions)
            out.update(self._conservative_terms(tensordict, q_data, q_samples, log_weight))
            # Q at the policy samples
            out["q_ood"] = q_samples[:, self.num_random : 2 * self.num_random].detach().mean()
        else:
            q_data = self._qvalues(data_inputs, action, self.qvalue_network_params)
            if conservative:
                zero = q_data.new_zeros(tensordict.shape if self.reduction == "none" else ())
                out["loss_conservative"] = zero
        out["q_data"] = q_data.detach().mean()
        if target is not None:
            loss_qvalue = distance_loss(
                q_data, target.expand_as(q_data), loss_function=self.loss_function
            ).sum(0)
            out["loss_qvalue"] = self._per_sample(
                loss_qvalue, tensordict, batch, self._maybe_get_priority_weight(batch)
            )
            td_error = (q_data - target).detach().abs()
            out["td_error"] = td_error.mean()
            # on the caller's tensordict, in its own shape, for prioritized replay
            tensordict.set(keys.priority, td_error.max(0)[0].reshape(tensordict.shape))
        return out

    def qvalue_loss(self, tensordict: TensorDictBase) -> tuple[Tensor, dict]:
        """The TD part of Eq. 3, summed over critics; metadata: ``td_error``, ``q_data``."""
        self.check_batch(tensordict, [k for k in self.in_keys if k != self.tensor_keys.ood_observation])
        out = self._critic_terms(tensordict, td=True, conservative=False)
        return out.pop("loss_qvalue"), out

    def conservative_loss(self, tensordict: TensorDictBase) -> tuple[Tensor, dict]:
        """beta times Eq. 8, summed over critics; metadata: ``q_data``, ``q_ood``, ``conservative_term``
        and, with ``with_lagrange``, ``loss_alpha_prime`` and ``alpha_prime``."""
        self.check_batch(tensordict, self._conservative_keys())
        out = self._critic_terms(tensordict, td=False, conservative=True)
        return out.pop("loss_conservative"), out

    def _conservative_keys(self) -> list[NestedKey]:
        keys = self.tensor_keys
        needed = [keys.observation, keys.action, *self.context_keys]
        if self._needs_conservative_states():
            needed.append(keys.ood_observation)
        return list(dict.fromkeys(needed))

    def _actor_keys(self) -> list[NestedKey]:
        keys = self.tensor_keys
        return list(dict.fromkeys([keys.observation, keys.action, *self.context_keys]))

    def actor_loss(self, tensordict: TensorDictBase) -> tuple[Tensor, dict]:
        """Eq. 9 on dataset states, tau log pi(a|s) - min_k Q_k(s, a); metadata: log pi (under ``log_prob``), ``entropy``."""
        keys = self.tensor_keys
        self.check_batch(tensordict, self._actor_keys())
        batch = self._flat(tensordict)
        inputs = self._inputs(batch)
        new_action, log_prob = self._policy(inputs)
        q_new = self._qvalues(inputs, new_action, self.qvalue_network_params.detach())
        loss_actor = self._alpha * log_prob - q_new.min(0)[0]
        loss_actor = self._per_sample(loss_actor, tensordict, batch, self._maybe_get_priority_weight(batch))
        return loss_actor, {keys.log_prob: log_prob.detach(), "entropy": -log_prob.detach().mean()}

    def actor_bc_loss(self, tensordict: TensorDictBase) -> tuple[Tensor, dict]:
        """Behaviour cloning with SAC's entropy term, tau log pi(a~|s) - log pi(a|s) at the dataset's (s, a):
        CQLLoss's ``loss_actor_bc``, the reference CQL recipe's warm-up before Eq. 9. The data's
        actions are clipped into the open action box, where the TanhNormal's log-density is finite.
        Metadata: ``bc_log_prob`` (mean log pi(a|s))."""
        self.check_batch(tensordict, self._actor_keys())
        batch = self._flat(tensordict)
        dist = self._policy_dist(self._inputs(batch))
        _, log_prob = _rsample_and_log_prob(dist)
        margin = 1e-6 * (self.action_high - self.action_low)
        data_action = batch.get(self.tensor_keys.action)
        data_action = torch.minimum(
            torch.maximum(data_action, self.action_low + margin), self.action_high - margin
        )
        bc_log_prob = dist.log_prob(data_action)
        loss = self._alpha * log_prob - bc_log_prob
        loss = self._per_sample(loss, tensordict, batch, self._maybe_get_priority_weight(batch))
        return loss, {"bc_log_prob": bc_log_prob.detach().mean()}

    def alpha_loss(self, tensordict, mask_tensordict: TensorDictBase | None = None) -> tuple[Tensor, dict]:
        """SAC's temperature loss towards ``target_entropy``.

        ``tensordict`` is :meth:`actor_loss`'s metadata (log pi under ``log_prob``) or
        a batch, for which log pi is drawn from the current actor.
        """
        log_prob = tensordict.get(self.tensor_keys.log_prob, None)
        if log_prob is None:
            mask_tensordict = tensordict if mask_tensordict is None else mask_tensordict
            with torch.no_grad():
                _, log_prob = self._policy(self._inputs(self._flat(tensordict)))
        loss_alpha = -self.log_alpha * (log_prob.detach() + self.target_entropy)
        if mask_tensordict is None:
            return self._reduce_loss(loss_alpha), {}
        batch = self._flat(mask_tensordict)
        return self._per_sample(
            loss_alpha, mask_tensordict, batch, self._maybe_get_priority_weight(batch)
        ), {}

    def _ood_policy_q(self, inputs: TensorDictBase) -> Tensor:
        """Q on OOD states with one policy action, for the diagnostics when beta = 0."""
        with torch.no_grad():
            action, _ = self._policy(inputs)
            return self._qvalues(inputs, action, self.qvalue_network_params)

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        self.check_batch(tensordict)
        out = self._critic_terms(tensordict, td=True, conservative=True)
        loss_actor, actor_metadata = self.actor_loss(tensordict)
        loss_alpha, _ = self.alpha_loss(actor_metadata, mask_tensordict=tensordict)
        losses = {
            "loss_qvalue": out["loss_qvalue"],
            "loss_conservative": out["loss_conservative"],
            "loss_actor": loss_actor,
            "loss_alpha": loss_alpha,
        }
        if self.with_lagrange:  # beta > 0 then, so the conservative terms above wrote it
            losses["loss_alpha_prime"] = out["loss_alpha_prime"]
        diagnostics = {
            "alpha": self._alpha,
            "entropy": actor_metadata["entropy"],
            "q_data": out["q_data"],
            "td_error": out["td_error"],
        }
        if "q_ood" not in out and self.beta == 0:
            inputs = self.conservative_inputs(self._flat(tensordict))
            if inputs is not None:
                out["q_ood"] = self._ood_policy_q(inputs).mean()
        if "q_ood" in out:
            diagnostics["q_ood"] = out["q_ood"]
            diagnostics["conservative_gap"] = diagnostics["q_data"] - diagnostics["q_ood"]
        for key in ("conservative_term", "alpha_prime"):
            if key in out:
                diagnostics[key] = out[key]
        diagnostics = {key: diagnostics[key] for key in self.diagnostic_keys if key in diagnostics}
        if self.reduction != "none":
            return TensorDict({**losses, **diagnostics}, batch_size=[])
        result = TensorDict(losses, batch_size=tensordict.shape)
        if self.scalar_output_mode == "non_tensor":
            for key, value in diagnostics.items():
                result.set_non_tensor(key, value)
        return result
