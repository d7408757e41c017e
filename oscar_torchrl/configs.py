"""The loss family in TorchRL's Hydra config store (group ``loss``: ``sacn``, ``oscar``, ``cqlh``).

TorchRL's trainers (``torchrl.trainers.algorithms.configs``) describe every loss by a
dataclass with one field per constructor argument and a ``_target_`` factory, stored
in Hydra's ConfigStore under the group ``loss``. Importing this module registers
SACNLoss, OSCARLoss and CQLHLoss there beside TorchRL's own (each config inherits its
parent loss's fields), so a config in the style of TorchRL's
``sota-implementations`` selects ``loss: oscar`` in its defaults list, and
``hydra.utils.instantiate(cfg.loss, actor_network=..., qvalue_network=...)`` builds
the loss (``gamma``, if set, goes to ``make_value_estimator``, as in TorchRL's
``_make_cql_loss``).

Examples:
    >>> from hydra.utils import instantiate
    >>> from torchrl.data import Bounded
    >>> from oscar_torchrl import make_actor, make_critic
    >>> from oscar_torchrl.configs import OSCARLossConfig
    >>> spec = Bounded(-1.0, 1.0, (2,))
    >>> loss = instantiate(OSCARLossConfig(beta=1.0, gamma=0.99),
    ...                    actor_network=make_actor(3, spec, (8,)), qvalue_network=make_critic(3, 2, (8,)))
    >>> type(loss).__name__, loss.beta
    ('OSCARLoss', 1.0)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from hydra.core.config_store import ConfigStore
from torchrl.trainers.algorithms.configs.objectives import LossConfig

from oscar_torchrl.objectives import CQLHLoss, OSCARLoss, SACNLoss

__all__ = [
    "CQLHLossConfig",
    "ConservativeLossConfig",
    "OSCARLossConfig",
    "SACNLossConfig",
    "register_configs",
]


@dataclass
class SACNLossConfig(LossConfig):
    """Hydra configuration for :class:`~oscar_torchrl.SACNLoss`: every constructor argument a field."""

    actor_network: Any = None
    qvalue_network: Any = None
    num_qvalue_nets: int = 3
    num_random: int = 10
    action_spec: Any = None
    alpha_init: float = 1.0
    min_alpha: Any = None
    max_alpha: Any = None
    fixed_alpha: bool = False
    target_entropy: Any = "auto"
    deterministic_backup: bool = False
    max_q_backup: bool = False
    loss_function: str = "l2"
    delay_actor: bool = False
    delay_qvalue: bool = True
    separate_losses: bool = False
    skip_done_states: bool = False
    deactivate_vmap: bool = False
    use_prioritized_weights: Any = "auto"
    reduction: Any = None
    scalar_output_mode: Any = None
    gamma: Any = None
    _target_: str = "oscar_torchrl.configs.make_sacn_loss"


@dataclass
class ConservativeLossConfig(SACNLossConfig):
    """SACNLossConfig's fields and ConservativeLoss's (``beta``, ``with_lagrange``, ``lagrange_thresh``):
    the base of the conservative leaves' configs."""

    beta: float = 0.5
    with_lagrange: bool = False
    lagrange_thresh: float = 0.0


@dataclass
class OSCARLossConfig(ConservativeLossConfig):
    """Hydra configuration for :class:`~oscar_torchrl.OSCARLoss`: every constructor argument a field."""

    _target_: str = "oscar_torchrl.configs.make_oscar_loss"


@dataclass
class CQLHLossConfig(ConservativeLossConfig):
    """Hydra configuration for :class:`~oscar_torchrl.CQLHLoss`: ConservativeLossConfig's fields and
    ``next_state_actions``."""

    next_state_actions: bool = False
    _target_: str = "oscar_torchrl.configs.make_cqlh_loss"


def _make(loss_class, kwargs: dict):
    gamma = kwargs.pop("gamma", None)
    for key in ("actor_network", "qvalue_network"):
        network = kwargs.get(key)
        if network is not None and hasattr(network, "_target_"):  # a network config, not yet built
            kwargs[key] = network()
    loss = loss_class(kwargs.pop("actor_network"), kwargs.pop("qvalue_network"), **kwargs)
    if gamma is not None:
        loss.make_value_estimator(gamma=gamma)
    return loss


def make_sacn_loss(**kwargs) -> SACNLoss:
    """SACNLossConfig's ``_target_``."""
    return _make(SACNLoss, kwargs)


def make_oscar_loss(**kwargs) -> OSCARLoss:
    """OSCARLossConfig's ``_target_``."""
    return _make(OSCARLoss, kwargs)


def make_cqlh_loss(**kwargs) -> CQLHLoss:
    """CQLHLossConfig's ``_target_``."""
    return _make(CQLHLoss, kwargs)


def register_configs() -> None:
    """Stores ``loss/sacn``, ``loss/oscar`` and ``loss/cqlh`` in Hydra's ConfigStore (done on import)."""
    store = ConfigStore.instance()
    store.store(group="loss", name="sacn", node=SACNLossConfig)
    store.store(group="loss", name="oscar", node=OSCARLossConfig)
    store.store(group="loss", name="cqlh", node=CQLHLossConfig)


register_configs()
