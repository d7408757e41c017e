"""Hydra callbacks: an output dir that cannot be written, or that another process holds, fails with
one line before Hydra writes into it; a sweep over algorithms that sets one algorithm's own key
fails with one line before any job runs."""

from __future__ import annotations

import sys
from pathlib import Path

from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.core.override_parser.types import ValueType
from hydra.experimental.callback import Callback
from omegaconf import DictConfig, OmegaConf

from oscar_torchrl.train import run_lock
from oscar_torchrl.train.algorithms import ALGORITHMS
from oscar_torchrl.train.config import ConfigError, lock_wait_seconds
from oscar_torchrl.train.entry import EXIT_USER_ERROR

__all__ = ["CheckOutputDir", "check_sweep_keys"]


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
    them lack (``ood.alpha``): Hydra would refuse it with "Could not override", naming neither the
    algorithms nor where such a setting goes. A key no algorithm has is left to Hydra (a typo)."""
    overrides = OverridesParser.create().parse_overrides(task_overrides)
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


def _check_writable(directory: str) -> None:
    path = Path(directory)
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / ".write_test"
        probe.write_text("")
        probe.unlink()
    except OSError as err:
        print(f"error: output dir {path} cannot be written: {err.strerror or err}", file=sys.stderr)
        sys.exit(EXIT_USER_ERROR)


class CheckOutputDir(Callback):
    """A single run locks its run dir here, before Hydra writes .hydra/ and the log into it; a
    multirun job locks its own in the trainer (after Hydra's own files: an exit from a job's
    callback would end the whole sweep)."""

    def on_run_start(self, config: DictConfig, **kwargs) -> None:
        run_dir = config.hydra.run.dir
        try:
            run_lock.acquire(
                run_dir, lock_wait_seconds(config)
            )  # creating the lock file shows it is writable
        except run_lock.RunDirLocked as err:
            print(f"error: {err}", file=sys.stderr)
            sys.exit(EXIT_USER_ERROR)
        except OSError as err:
            print(f"error: output dir {run_dir} cannot be written: {err.strerror or err}", file=sys.stderr)
            sys.exit(EXIT_USER_ERROR)

    def on_run_end(self, config: DictConfig, **kwargs) -> None:
        run_lock.release(config.hydra.run.dir)

    def on_multirun_start(self, config: DictConfig, **kwargs) -> None:
        try:
            check_sweep_keys(list(config.hydra.overrides.task))
        except ConfigError as err:
            print(f"error: {err}", file=sys.stderr)
            sys.exit(EXIT_USER_ERROR)
        _check_writable(config.hydra.sweep.dir)
