"""Hydra callbacks: an output dir that cannot be written, or that another process holds, fails with
one line before Hydra writes into it."""

from __future__ import annotations

import sys
from pathlib import Path

from hydra.experimental.callback import Callback
from omegaconf import DictConfig

from oscar_torchrl.train.cli.entry import EXIT_USER_ERROR
from oscar_torchrl.train.config import lock_wait_seconds
from oscar_torchrl.train.run_dir import run_lock

__all__ = ["CheckOutputDir"]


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
        _check_writable(config.hydra.sweep.dir)
