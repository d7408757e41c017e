"""cql: CQL(H) as CQLHLoss, Eq. 8 at the dataset's states, with OSCAR's critics, sizes and optimiser."""

from __future__ import annotations

from dataclasses import dataclass, field

from oscar_torchrl.objectives import CQLHLoss
from oscar_torchrl.train.algorithms.conservative import (
    ConservativeLossNode,
    ConservativeSAC,
    ConservativeTrainNode,
)
from oscar_torchrl.train.config import AlgoConfig, RunConfig

__all__ = ["CQL", "CQLConfig", "CQLLossNode", "CQLRunConfig"]


@dataclass
class CQLLossNode(ConservativeLossNode):
    # d3rlpy's and CORL's locomotion setting; 3 critics like OSCAR (loss.num_qvalue_nets=2 gives
    # the usual 2-critic CQL)
    beta: float = 5.0


@dataclass
class CQLConfig:
    # also draw N current-policy actions at the next states (reference CQL, d3rlpy, CORL)
    next_state_actions: bool = False


@dataclass
class CQLRunConfig(RunConfig):
    algo: AlgoConfig = field(default_factory=lambda: AlgoConfig(name="cql"))
    loss: CQLLossNode = field(default_factory=CQLLossNode)
    cql: CQLConfig = field(default_factory=CQLConfig)
    train: ConservativeTrainNode = field(default_factory=ConservativeTrainNode)


class CQL(ConservativeSAC):
    """CQLHLoss: the conservative term at the dataset's own states, nothing else changed from OSCAR."""

    name = "cql"
    run_config = CQLRunConfig
    loss_class = CQLHLoss

    def loss_kwargs(self) -> dict:
        return {**super().loss_kwargs(), "next_state_actions": self.cfg.cql.next_state_actions}
