"""A sweep over algorithms that sets one algorithm's own key, refused from the command line.

Hydra composes a multirun's base config with the default algorithm before any callback runs, so
``-m algo=cql,td3bc td3bc.alpha=1`` would fail there with "Could not override", naming neither
the algorithms nor where such a setting goes. :func:`check_command_line` reads the overrides
with Hydra's own parser and refuses such a sweep first. It knows the package's algorithms: a
preset of a user's own in ``--config-dir`` is left to Hydra.
"""

from __future__ import annotations

import contextlib
import io

from hydra._internal.utils import get_args_parser
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.core.override_parser.types import Override, ValueType
from hydra.errors import OverrideParseException
from omegaconf import DictConfig, OmegaConf

from oscar_torchrl.train.algorithms import ALGORITHMS
from oscar_torchrl.train.config import ConfigError

__all__ = ["check_command_line", "check_sweep_keys"]


def _has_key(schema: DictConfig, key: str) -> bool:
    node = schema
    for part in key.split("."):
        # keys(), not `in`: a field whose value is still missing (env.name) is a key all the same
        if not isinstance(node, DictConfig) or part not in node.keys():
            return False
        node = node._get_node(part)
    return True


def check_sweep_keys(task_overrides: list[str]) -> None:
    """Raises ConfigError for a sweep over algorithms (``algo=oscar,cql``) that sets a key some of
    them lack (``ood.alpha``). A key no algorithm has is left to Hydra (a typo)."""
    _check_parsed(OverridesParser.create().parse_overrides(task_overrides))


def _check_parsed(overrides: list[Override]) -> None:
    algo = next((o for o in overrides if o.key_or_group == "algo" and o.is_sweep_override()), None)
    if algo is None or algo.value_type == ValueType.GLOB_CHOICE_SWEEP:
        return  # one algorithm, or a glob over the group (its choices need Hydra's config loader)
    names = [name for name in algo.sweep_string_iterator() if name in ALGORITHMS]
    schemas = {name: OmegaConf.structured(ALGORITHMS[name].run_config) for name in names}
    for override in overrides:
        key = override.key_or_group
        if override.is_add() or override.is_delete() or key.startswith("hydra.") or "." not in key:
            continue
        lacking = [name for name in names if not _has_key(schemas[name], key)]
        if lacking and len(lacking) < len(names):
            having = [name for name in names if name not in lacking]
            raise ConfigError(
                f"{key} is a setting of algo={','.join(having)} only ({', '.join(lacking)} "
                f"{'has' if len(lacking) == 1 else 'have'} no such key): sweep it over those algorithms alone, "
                "or set it per algorithm in an experiment_algo file, experiment_algo/<experiment>/<algo>.yaml "
                "in your --config-dir (docs/configuration.md, 'One algorithm's key in a sweep of several')"
            )


def check_command_line(argv: list[str]) -> None:
    """:func:`check_sweep_keys` on a multirun's overrides (``argv`` without the program; a multirun
    by ``-m`` or by ``hydra.mode=MULTIRUN``). A command line or an override Hydra's parsers refuse
    is left to Hydra, which says why."""
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        try:
            args = get_args_parser().parse_args(argv)
        except SystemExit:
            return
    try:
        overrides = OverridesParser.create().parse_overrides(args.overrides)
    except OverrideParseException:
        return
    mode = next((o.value() for o in overrides if o.key_or_group == "hydra.mode"), None)
    if args.multirun or mode == "MULTIRUN":
        _check_parsed(overrides)
