"""Atomic checkpoints: written to a temporary file, fsynced, renamed into place; the last K kept."""

from __future__ import annotations

import logging
import os
import re
from pathlib import Path

import torch

from .atomic import atomic_path
from .faults import fault_point

__all__ = ["CheckpointDir"]

log = logging.getLogger(__name__)
_NAME = re.compile(r"^step_(\d+)\.pt$")


class CheckpointDir:
    """The checkpoints of one run, ``step_<step>.pt`` in ``directory``.

    A checkpoint is complete before the older ones are pruned, so a kill at any
    moment leaves the last good checkpoint in place.
    """

    def __init__(self, directory: str | os.PathLike, keep: int = 2) -> None:
        self.directory = Path(directory)
        self.keep = keep

    def paths(self) -> list[Path]:
        """Checkpoints, oldest first."""
        if not self.directory.is_dir():
            return []
        found = [(int(m.group(1)), p) for p in self.directory.iterdir() if (m := _NAME.match(p.name))]
        return [p for _, p in sorted(found)]

    def save(self, state: dict, step: int) -> Path:
        path = self.directory / f"step_{step:09d}.pt"
        with atomic_path(path) as tmp:
            torch.save(state, tmp)
            if os.environ.get("OSCAR_FAULT") == "checkpoint_write":
                os.truncate(tmp, tmp.stat().st_size // 2)  # a kill in mid-write leaves half a file
                fault_point("checkpoint_write")
        for old in self.paths()[: -self.keep]:
            old.unlink(missing_ok=True)
        return path

    def remove_partial_writes(self) -> None:
        """Deletes the temporary files that a kill during :meth:`save` leaves behind."""
        if self.directory.is_dir():
            for tmp in self.directory.glob(".step_*.tmp"):
                tmp.unlink(missing_ok=True)

    def load_latest(self, map_location=None) -> dict | None:
        """The newest checkpoint that loads; a corrupt one is reported and skipped."""
        for path in reversed(self.paths()):
            try:
                return torch.load(path, map_location=map_location, weights_only=False)
            except Exception as err:  # noqa: BLE001 - any failure to read means corrupt
                log.warning("checkpoint %s is corrupt (%s); falling back to the previous one", path, err)
        return None
