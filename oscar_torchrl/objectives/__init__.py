"""The losses: OSCARLoss (Eq. 3, 8, 9) and CQLHLoss (Eq. 8 at the dataset's states)."""

from oscar_torchrl.objectives.cql import CQLHLoss
from oscar_torchrl.objectives.oscar import LOSS_FUNCTIONS, OSCARLoss, check_hyperparameters

__all__ = ["CQLHLoss", "LOSS_FUNCTIONS", "OSCARLoss", "check_hyperparameters"]
