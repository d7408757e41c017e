"""ConservativeLoss: SACNLoss plus the conservative term of Eq. 8 at states that each leaf names
(OSCARLoss: D_ood's; CQLHLoss: the dataset's), with an optional self-tuning weight."""

from __future__ import annotations

import abc
import math

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import set_composite_lp_aggregate
from torch import Tensor
from torchrl.modules.distributions.utils import rsample_and_log_prob

from oscar_torchrl.objectives import checks
from oscar_torchrl.objectives.keys import actor_in_keys
from oscar_torchrl.objectives.sac_n import CriticEvaluation, CriticSamples, SACNLoss

__all__ = ["ConservativeLoss"]

#: the Lagrange multiplier's cap, as in TorchRL's CQLLoss
ALPHA_PRIME_MAX = 1e6
#: the diagnostics of Eq. 8's samples, which a loss at beta = 0 does not draw
EQ8_DIAGNOSTICS = ("q_conservative", "q_gap", "conservative_term")


class ConservativeLoss(SACNLoss):
    r"""SACNLoss with Eq. 8: Q pushed down at the states of :meth:`conservative_inputs`, up on the data.

    For each critic k the critic loss of Eq. 3 gains ``loss_conservative``,

    .. math::

        \beta \Big(\mathbb{E}_{s}\Big[\log \tfrac{1}{M}\sum_{j=1}^{M}
          e^{Q_k(s,a_j) - \log w(a_j|s)}\Big] - \mathbb{E}_{D} Q_k(s,a)\Big)    \quad \text{(Eq. 8)}

    summed over critics, the expectation over the conservative states s and the M = 2N samples
    of each being N uniform actions (:math:`w = \mathcal{U}(a)`) and N current-policy actions
    (:math:`w = \pi(a|s)`, log-probs detached), as in reference CQL; the logsumexp runs over
    all 2N samples of each state (TorchRL's ``CQLLoss`` takes it over an axis of 3). The TD and
    conservative terms come from one evaluation of the critic ensemble. Diagnostics, detached:
    ``q_conservative`` (Q at the conservative states with policy actions), ``q_gap``
    (``q_data - q_conservative``), ``conservative_term`` (Eq. 8, averaged over critics, without beta).
    At beta = 0 (the paper's ablation) it is SACNLoss, at SACNLoss's cost: no sample is drawn,
    ``loss_conservative`` is 0 and Eq. 8's diagnostics are left out.

    Eq. 8 enters through SACNLoss's critic-loss seam (:meth:`critic_samples`, :meth:`critic_terms`).
    A leaf implements :meth:`conservative_inputs`, the one abstract method (and, where those
    states come from keys of their own, :attr:`sample_state_keys`); it may add samples by
    overriding :meth:`conservative_samples`, and push Q up on other rows than all of the batch's
    pairs by overriding :meth:`pushed_up_values`. CQL's options beyond Eq. 8 live here too:
    ``max_q_backup`` and the behaviour-cloning warm-up :meth:`actor_bc_loss`.

    Keyword Args:
        beta: the conservative weight (0.5; 5 for medium-expert and expert).
        num_random: N, the uniform and the policy samples per conservative state (10), and the
            policy actions per next state of ``max_q_backup``.
        with_lagrange, lagrange_thresh: tune the weight by dual gradient descent, as CQL(H) with a
            Lagrange multiplier: the term becomes beta * alpha' * (Eq. 8 - lagrange_thresh) (alpha'
            detached), and ``loss_alpha_prime`` = -alpha' * (Eq. 8 - lagrange_thresh) trains
            ``log_alpha_prime`` (alpha' = 1 at first): alpha' grows while Eq. 8 stays above the
            threshold and shrinks below it (``alpha_prime`` is reported). Not the paper's.
        use_prioritized_weights: as SACNLoss's; Eq. 8 compares the batch with states the
            sampler did not draw, and is not weighted.
        max_q_backup: CQL's backup min_k max_j Q'_k(s', a'_j) over N policy actions, without the
            entropy term, in place of SAC's V(s') (not the paper's).
        reduction: with ``"sum"`` or ``"none"``, row i of Eq. 8 is taken at the i-th
            conservative state (as many as transitions are needed).
        Every other argument is :class:`SACNLoss`'s.

    Examples:
        A leaf conservative at the dataset's next states:

        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> from oscar_torchrl import ConservativeLoss, make_actor, make_critic
        >>> class AtNextStates(ConservativeLoss):
        ...     def conservative_inputs(self, batch):
        ...         return self.state_inputs(batch.get("next"))
        >>> loss = AtNextStates(make_actor(3, Bounded(-1.0, 1.0, (2,)), (32,)), make_critic(3, 2, (32,)))
        >>> loss.make_value_estimator(gamma=0.99)
        >>> data = TensorDict({
        ...     "observation": torch.randn(8, 3), "action": torch.rand(8, 2) * 2 - 1,
        ...     ("next", "observation"): torch.randn(8, 3), ("next", "reward"): torch.randn(8, 1),
        ...     ("next", "done"): torch.zeros(8, 1, dtype=torch.bool),
        ...     ("next", "terminated"): torch.zeros(8, 1, dtype=torch.bool)}, [8])
        >>> out = loss(data)
        >>> sorted(k for k in out.keys() if k.startswith("loss_"))
        ['loss_actor', 'loss_alpha', 'loss_conservative', 'loss_qvalue']
    """

    #: forward's loss entries (``loss_alpha_prime`` with ``with_lagrange``), then its detached diagnostics
    loss_keys = ("loss_qvalue", "loss_conservative", "loss_actor", "loss_alpha", "loss_alpha_prime")
    diagnostic_keys = (
        "alpha",
        "entropy",
        "q_data",
        "q_conservative",
        "q_gap",
        "conservative_term",
        "alpha_prime",
        "td_error",
    )

    def __init__(
        self,
        actor_network,
        qvalue_network,
        *,
        beta: float = 0.5,
        num_random: int = 10,
        with_lagrange: bool = False,
        lagrange_thresh: float = 0.0,
        max_q_backup: bool = False,
        **kwargs,
    ) -> None:
        checks.check_hyperparameters(
            beta=beta, num_random=num_random, with_lagrange=with_lagrange, lagrange_thresh=lagrange_thresh
        )
        super().__init__(actor_network, qvalue_network, **kwargs)
        self.beta = float(beta)
        self.num_random = int(num_random)
        self.with_lagrange = with_lagrange
        self.lagrange_thresh = float(lagrange_thresh)
        self.max_q_backup = max_q_backup
        if with_lagrange:
            device = next(self.parameters()).device
            self.register_parameter("log_alpha_prime", torch.nn.Parameter(torch.zeros((), device=device)))
        # log U(a) for the uniform distribution over the action box
        log_volume = (self.action_high.cpu() - self.action_low.cpu()).log().sum()
        self.register_buffer("uniform_log_prob", -log_volume.to(self.action_low.device))
        # forward's entries: the multiplier's only with it, Eq. 8's diagnostics only where it has a weight
        left_out = (() if with_lagrange else ("loss_alpha_prime", "alpha_prime")) + (
            EQ8_DIAGNOSTICS if self.beta == 0 else ()
        )
        self.out_keys = [key for key in self.out_keys if key not in left_out]

    def extra_repr(self) -> str:
        return f"beta={self.beta:g}"

    # ---- the states to be conservative at, and their samples ------------------------------

    @abc.abstractmethod
    def conservative_inputs(self, batch: TensorDictBase) -> TensorDictBase:
        """The actor's and critic's inputs (:meth:`state_inputs`) at the states where Eq. 8 pushes
        Q down, for the flattened ``batch``. The batch keys they are read from beyond SAC's are
        :attr:`sample_state_keys` (none by default)."""

    def inputs_at(self, batch: TensorDictBase, observation: Tensor) -> TensorDictBase:
        """The batch's inputs (:meth:`state_inputs`) with ``observation`` (B_s, S) for the observation:
        the other keys (a goal, ...) stay the row's, so B_s must then be the batch's size."""
        context = self.context_keys
        if context and observation.shape[:-1] != batch.batch_size:
            raise ValueError(
                f"{type(self).__name__}: {observation.shape[0]} conservative states cannot be paired with the "
                f"batch's {batch.batch_size[0]} rows for the other inputs {context}: draw as many as transitions"
            )
        inputs = (
            batch.select(*context)
            if context
            else TensorDict({}, observation.shape[:-1], device=observation.device)
        )
        inputs.set(self.tensor_keys.observation, observation)
        return inputs

    def uniform_and_policy_actions(self, ood_inputs: TensorDictBase) -> tuple[Tensor, Tensor, Tensor]:
        """Eq. 8's 2N action samples per conservative state, at the actor's ``ood_inputs`` (B rows):
        N uniform actions (N, B, A), N current-policy actions (N, B, A) and their log pi(a|s) (N, B),
        all without gradient."""
        n, batch = self.num_random, ood_inputs.batch_size[0]
        with torch.no_grad():
            policy_action, policy_log_prob = self.policy_sample(ood_inputs, (n,))
        uniform_action = self.action_low + (self.action_high - self.action_low) * torch.rand(
            (n, batch, self.action_low.shape[-1]), device=self.action_low.device
        )
        return uniform_action, policy_action, policy_log_prob

    def importance_weighted_actions(self, inputs: TensorDictBase) -> tuple[Tensor, Tensor]:
        """Eq. 8's importance-weighted samples at ``inputs``: actions (M, B, A) and log w (M, B), the
        first N rows the uniform actions (w = U(a)), the next N the policy's (w = pi(a|s), detached)."""
        uniform_action, policy_action, policy_log_prob = self.uniform_and_policy_actions(inputs)
        log_weight = torch.cat([self.uniform_log_prob.expand_as(policy_log_prob), policy_log_prob.detach()])
        return torch.cat([uniform_action, policy_action]), log_weight

    def conservative_samples(self, batch: TensorDictBase) -> tuple[TensorDictBase, Tensor, Tensor]:
        """The flattened ``batch``'s conservative inputs (B_s rows) and their samples (M, B_s, A) with
        log w (M, B_s): :meth:`conservative_inputs` and :meth:`importance_weighted_actions`."""
        inputs = self.conservative_inputs(batch)
        actions, log_weight = self.importance_weighted_actions(inputs)
        return inputs, actions, log_weight

    # ---- Eq. 8 ------------------------------------------------------------------------------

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
    def conservative_term(cls, q_data: Tensor, q_samples: Tensor, log_weight: Tensor) -> Tensor:
        """Eq. 8 per critic k: mean_s [log (1/M) sum_j exp(Q_k(s, a_j) - log w_j)] - mean_D Q_k(s, a).

        The logsumexp runs over all M importance-weighted samples of each conservative state. The
        one code path of Eq. 8, for training and for every sub-loss (with ``reduction="none"``,
        row i is the logsumexp at the i-th conservative state minus Q at the i-th pair).

        Args:
            q_data: (K, B) Q on the dataset pairs.
            q_samples: (K, M, B_s) Q on the M samples of each conservative state.
            log_weight: (M, B_s) the samples' log importance weights.

        Returns:
            (K,) Eq. 8 per critic.
        """
        return cls.weighted_logsumexp(q_samples, log_weight).mean(-1) - q_data.mean(-1)

    @property
    def _alpha_prime(self) -> Tensor:
        return self.log_alpha_prime.exp().clamp_max(ALPHA_PRIME_MAX)

    @property
    def alpha_prime(self) -> Tensor | None:
        """The Lagrange multiplier on the conservative term, detached (``with_lagrange``; else None)."""
        return self._alpha_prime.detach() if self.with_lagrange else None

    def _conservative_losses(self, tensordict, q_data, q_samples, log_weight) -> dict:
        """``loss_conservative``: beta * Eq. 8 summed over critics, with ``with_lagrange``
        beta * alpha' * (Eq. 8 - lagrange_thresh), alpha' detached; and ``loss_alpha_prime``,
        -alpha' * (mean_k Eq. 8_k - lagrange_thresh), Eq. 8 detached (dual gradient descent)."""
        per_critic = self.conservative_term(q_data, q_samples, log_weight)  # Eq. 8, (K,)
        out = {"conservative_term": per_critic.detach().mean()}
        if self.reduction == "mean":
            term = per_critic
        else:
            lse = self.weighted_logsumexp(q_samples, log_weight)  # (K, B_s)
            if lse.shape[-1] != q_data.shape[-1]:
                raise ValueError(
                    f"{type(self).__name__}: reduction={self.reduction!r} pairs each transition with one "
                    f"conservative state, but the batch has {q_data.shape[-1]} transitions and "
                    f"{lse.shape[-1]} OOD states: draw as many OOD states as transitions"
                )
            term = lse - q_data  # (K, B)
        terms = {}
        if self.with_lagrange:
            alpha_prime = self._alpha_prime
            terms["loss_conservative"] = (
                self.beta * alpha_prime.detach() * (term - self.lagrange_thresh).sum(0)
            )
            terms["loss_alpha_prime"] = -alpha_prime * (term.detach().mean(0) - self.lagrange_thresh)
            out["alpha_prime"] = alpha_prime.detach()
        else:
            terms["loss_conservative"] = self.beta * term.sum(0)
        for key, value in terms.items():
            if self.reduction == "sum":
                value = value.sum()
            elif self.reduction == "none":
                value = value.reshape(tensordict.shape)
            out[key] = value
        return out

    def critic_samples(self, batch: TensorDictBase) -> CriticSamples | None:
        """Eq. 8's samples (:meth:`conservative_samples`), evaluated with the pairs (SACNLoss's seam);
        none at beta = 0, where Eq. 8 has no weight."""
        if self.beta == 0:
            return None
        return CriticSamples(*self.conservative_samples(batch))

    def pushed_up_values(self, batch: TensorDictBase, evaluation: CriticEvaluation) -> Tensor:
        """Q on the pairs that Eq. 8 pushes up, (K, B_D): every pair of the batch."""
        return evaluation.q_data

    def critic_terms(self, tensordict, batch, evaluation: CriticEvaluation) -> dict:
        """Eq. 8's losses and diagnostics from the one evaluation (SACNLoss's seam); at beta = 0 a zero
        ``loss_conservative`` alone."""
        q_samples = evaluation.q_samples
        if q_samples is None:
            shape = tensordict.shape if self.reduction == "none" else ()
            return {"loss_conservative": evaluation.q_data.new_zeros(shape).detach()}
        log_weight = evaluation.samples.log_weight
        q_data = self.pushed_up_values(batch, evaluation)
        out = self._conservative_losses(tensordict, q_data, q_samples, log_weight)
        policy_samples = q_samples[:, self.num_random : 2 * self.num_random]  # rows N..2N: the policy's
        out["q_conservative"] = policy_samples.detach().mean()
        out["q_gap"] = evaluation.q_data.detach().mean() - out["q_conservative"]
        return out

    def conservative_loss(self, tensordict: TensorDictBase) -> tuple[Tensor, dict]:
        """beta times Eq. 8, summed over critics; metadata: ``q_data``, ``q_conservative``, ``q_gap``,
        ``conservative_term`` and, with ``with_lagrange``, ``loss_alpha_prime`` and ``alpha_prime``."""
        keys = self.tensor_keys
        needed = [keys.observation, keys.action, *self.context_keys, *self.sample_state_keys]
        self.check_batch(tensordict, list(dict.fromkeys(needed)))
        batch = self._flat(tensordict)
        evaluation = self.evaluate_critics(batch, self.critic_samples(batch))
        out = self.critic_terms(tensordict, batch, evaluation)
        return out.pop("loss_conservative"), {**out, "q_data": evaluation.q_data.detach().mean()}

    # ---- CQL's options beyond Eq. 8 ----------------------------------------------------------

    @property
    def target_temperature(self) -> Tensor:
        """SAC's, or 0 with ``max_q_backup``, whose target has no entropy term."""
        return torch.zeros_like(self.alpha) if self.max_q_backup else super().target_temperature

    def next_state_value(self, next_inputs: TensorDictBase) -> Tensor:
        """SAC's V(s'), or with ``max_q_backup`` CQL's min_k max_j Q'_k(s', a'_j) over N policy
        actions a'_j ~ pi(s') (without the entropy term)."""
        if not self.max_q_backup:
            return super().next_state_value(next_inputs)
        actions, _ = self.policy_sample(next_inputs, (self.num_random,), self.target_actor_params)
        return self.critic_values(next_inputs, actions, self.target_qvalue_network_params).max(1)[0].min(0)[0]

    def actor_bc_loss(self, tensordict: TensorDictBase) -> tuple[Tensor, dict]:
        """Behaviour cloning with SAC's entropy term, tau log pi(a~|s) - log pi(a|s) at the data's (s, a)
        clipped into the open action box (CQLLoss's ``loss_actor_bc``, reference CQL's warm-up before
        Eq. 9); metadata: ``bc_log_prob`` (mean log pi(a|s))."""
        self.check_batch(tensordict, actor_in_keys(self.tensor_keys, self.context_keys))
        batch = self._flat(tensordict)
        dist = self.policy_distribution(self.state_inputs(batch))
        with set_composite_lp_aggregate(True):
            _, log_prob = rsample_and_log_prob(dist)
        margin = 1e-6 * (self.action_high - self.action_low)
        low, high = self.action_low + margin, self.action_high - margin
        data_action = torch.minimum(torch.maximum(batch.get(self.tensor_keys.action), low), high)
        bc_log_prob = dist.log_prob(data_action)
        loss = self._per_sample(self.alpha * log_prob - bc_log_prob, tensordict, batch)
        return loss, {"bc_log_prob": bc_log_prob.detach().mean()}
