"""The conservative SAC algorithms, OSCAR and CQL: SAC-N with Eq. 8 in the critic loss."""

from __future__ import annotations

from dataclasses import dataclass

from oscar_torchrl.train.algorithms.sac_n import SACN, SACNLossNode, SACNTrainNode
from oscar_torchrl.train.config import check_rates

__all__ = ["ConservativeLossNode", "ConservativeSAC", "ConservativeTrainNode"]


@dataclass
class ConservativeLossNode(SACNLossNode):
    """SAC's ``loss`` node with Eq. 8's weight ``beta``, whose default each algorithm's node sets."""

    beta: float = 0.0
    # the conservative weight beta * alpha' with alpha' tuned by dual gradient descent until Eq. 8
    # (the conservative_term column) settles at lagrange_thresh, as CQL(H) with a Lagrange multiplier
    with_lagrange: bool = False
    lagrange_thresh: float = 0.0


@dataclass
class ConservativeTrainNode(SACNTrainNode):
    alpha_prime_lr: float = 3e-4  # the Lagrange multiplier's (loss.with_lagrange)


class ConservativeSAC(SACN):
    """SAC-N's agent with a ConservativeLoss: beta, the Lagrange multiplier and its optimiser group."""

    def loss_hyperparameters(self) -> dict:
        node = self.cfg.loss
        return {
            **super().loss_hyperparameters(),
            "beta": node.beta,
            "with_lagrange": node.with_lagrange,
            "lagrange_thresh": node.lagrange_thresh,
        }

    def check(self) -> None:
        check_rates(self.cfg.train, "train", "alpha_prime_lr")
        super().check()

    def loss_kwargs(self) -> dict:
        node = self.cfg.loss
        return {
            **super().loss_kwargs(),
            "beta": node.beta,
            "with_lagrange": node.with_lagrange,
            "lagrange_thresh": node.lagrange_thresh,
        }

    def optimizer_groups(self, loss) -> list[dict]:
        groups = super().optimizer_groups(loss)
        if self.cfg.loss.with_lagrange:
            groups.append({"params": [loss.log_alpha_prime], "lr": self.cfg.train.alpha_prime_lr})
        return groups

    def summary_fields(self) -> dict:
        node = self.cfg.loss
        lagrange = bool(node.with_lagrange)
        return {
            **super().summary_fields(),
            "beta": node.beta,
            "with_lagrange": lagrange,
            "lagrange_thresh": node.lagrange_thresh if lagrange else None,
        }
