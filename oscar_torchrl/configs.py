"""The loss family in TorchRL's Hydra config store (group ``loss``: ``sacn``, ``oscar``, ``cqlh``).

TorchRL's trainers (``torchrl.trainers.algorithms.configs``) describe every loss by a
dataclass with one field per constructor argument and a ``_target_`` factory, stored
in Hydra's ConfigStore under the group ``loss``. Here each config is derived from its loss's
constructor (:func:`loss_config`): its fields, types and defaults are the signature's. Importing this module registers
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

import dataclasses
import inspect
import typing
from typing import Any, Optional

from hydra.core.config_store import ConfigStore
from torchrl.trainers.algorithms.configs.objectives import LossConfig

from oscar_torchrl.objectives import ConservativeLoss, CQLHLoss, OSCARLoss, SACNLoss

__all__ = [
    "CQLHLossConfig",
    "ConservativeLossConfig",
    "OSCARLossConfig",
    "SACNLossConfig",
    "loss_config",
    "register_configs",
]


_PRIMITIVES = (int, float, bool, str)


def _field_type(hint):
    """An annotation as a structured config types it: a primitive or an optional one; else Any."""
    if hint in _PRIMITIVES:
        return hint
    args = typing.get_args(hint)
    if len(args) == 2 and type(None) in args:
        (other,) = (arg for arg in args if arg is not type(None))
        if other in _PRIMITIVES:
            return Optional[other]
    return Any


def loss_config(loss_class: type, base: type, target: str, doc: str) -> type:
    """The Hydra configuration of ``loss_class``: ``base`` (its parent loss's config) with one field
    for each argument of ``loss_class``'s own constructor that ``base`` lacks or defaults otherwise,
    typed from its annotation and defaulting to its default (an argument with none, a network, to
    None), and ``_target_``. So each default is written once, in the constructor."""
    signature = inspect.signature(loss_class.__init__)
    hints = typing.get_type_hints(loss_class.__init__)
    inherited = {f.name: f.default for f in dataclasses.fields(base)}
    fields = []
    for name, parameter in signature.parameters.items():
        if name == "self" or parameter.kind in (parameter.VAR_KEYWORD, parameter.VAR_POSITIONAL):
            continue
        default = None if parameter.default is parameter.empty else parameter.default
        if name in inherited and inherited[name] == default:
            continue
        hint = Any if parameter.default is parameter.empty else _field_type(hints.get(name))
        fields.append((name, hint, dataclasses.field(default=default)))
    fields.append(("_target_", str, dataclasses.field(default=target)))
    return dataclasses.make_dataclass(
        f"{loss_class.__name__}Config",
        fields,
        bases=(base,),
        namespace={"__module__": __name__, "__doc__": doc},
    )


SACNLossConfig = loss_config(
    SACNLoss,
    LossConfig,
    "oscar_torchrl.configs.make_sacn_loss",
    "Hydra configuration for :class:`~oscar_torchrl.SACNLoss`: every constructor argument a field.",
)
ConservativeLossConfig = loss_config(
    ConservativeLoss,
    SACNLossConfig,
    "oscar_torchrl.configs.make_sacn_loss",  # abstract: a leaf's config builds a leaf
    "SACNLossConfig's fields and ConservativeLoss's (``beta``, ``num_random``, ``with_lagrange``, "
    "``lagrange_thresh``, ``max_q_backup``): the base of the conservative leaves' configs.",
)
OSCARLossConfig = loss_config(
    OSCARLoss,
    ConservativeLossConfig,
    "oscar_torchrl.configs.make_oscar_loss",
    "Hydra configuration for :class:`~oscar_torchrl.OSCARLoss`: every constructor argument a field.",
)
CQLHLossConfig = loss_config(
    CQLHLoss,
    ConservativeLossConfig,
    "oscar_torchrl.configs.make_cqlh_loss",
    "Hydra configuration for :class:`~oscar_torchrl.CQLHLoss`: ConservativeLossConfig's fields, "
    "CQL's own default weight ``beta`` and ``next_state_actions``.",
)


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
