"""Atomic checkpoints that cannot run code: written to a temporary file, fsynced, renamed into
place, the last K kept; loaded with ``torch.load(weights_only=True)`` only.

A checkpoint holds tensors, numbers, strings, None, and lists, tuples and dicts of them, which
is all that torch's weights-only unpickler restores; :meth:`CheckpointDir.save` refuses
anything else, so every checkpoint this package writes loads safely. A file that the
weights-only unpickler refuses (a pickle that would build other objects: written by
something else, or tampered with) is never loaded another way: it is reported and skipped.
"""

from __future__ import annotations

import io
import logging
import os
from pathlib import Path

import torch

from oscar_torchrl.atomic import atomic_path, remove_partial_writes
from oscar_torchrl.train import hooks, run_files

__all__ = [
    "CheckpointDir",
    "IncompatibleCheckpoint",
    "UnsafeCheckpoint",
    "check_safe_payload",
    "load_checkpoint",
]

log = logging.getLogger(__name__)
_SCALARS = (bool, int, float, str, type(None), torch.Tensor)


class UnsafeCheckpoint(Exception):
    """A checkpoint that only full unpickling (which can run code) would restore."""


class IncompatibleCheckpoint(Exception):
    """A checkpoint whose loss or optimiser does not fit the run's (another version's, or another run's)."""


def check_safe_payload(value, where: str = "checkpoint") -> None:
    """Raises TypeError unless ``value`` is made only of what ``weights_only=True`` restores."""
    if isinstance(value, dict):
        for key, item in value.items():
            if not isinstance(key, (str, int)):
                raise TypeError(f"{where}: key {key!r} is a {type(key).__name__}, not a str or int")
            check_safe_payload(item, f"{where}[{key!r}]")
    elif isinstance(value, (list, tuple)):
        for i, item in enumerate(value):
            check_safe_payload(item, f"{where}[{i}]")
    elif not isinstance(value, _SCALARS):
        raise TypeError(
            f"{where} is a {type(value).__name__}: a checkpoint holds tensors, numbers and strings only"
        )


def load_checkpoint(path: str | os.PathLike, map_location=None) -> dict:
    """``torch.load(path, weights_only=True)``; a file that needs full unpickling raises UnsafeCheckpoint."""
    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except Exception as err:  # noqa: BLE001 - torch wraps the unpickler's refusal in UnpicklingError
        if "weights_only" in str(err) or "Weights only load failed" in str(err):
            reason = next(
                (line for line in str(err).splitlines() if "GLOBAL" in line or "Unsupported" in line), ""
            )
            raise UnsafeCheckpoint(
                reason.strip() or "it holds objects other than tensors and numbers"
            ) from None
        raise


class CheckpointDir:
    """The checkpoints of one run in ``directory``, named by :func:`~oscar_torchrl.train.run_files.checkpoint_name`.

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
        found = [
            (step, p)
            for p in self.directory.iterdir()
            if (step := run_files.checkpoint_step(p.name)) is not None
        ]
        return [p for _, p in sorted(found)]

    def path(self, step: int) -> Path:
        """Where the checkpoint of ``step`` is written."""
        return self.directory / run_files.checkpoint_name(step)

    def save(self, state: dict, step: int) -> Path:
        check_safe_payload(state)
        path = self.path(step)
        # serialized in memory first, so that a full disk is an OSError (ENOSPC) naming the file,
        # not an error from inside torch's zip writer
        buffer = io.BytesIO()
        torch.save(state, buffer)
        data = buffer.getbuffer()
        with atomic_path(path) as tmp:
            hooks.current().checkpoint_writing(tmp, data)
            tmp.write_bytes(data)
        for old in self.paths()[: -self.keep]:
            old.unlink(missing_ok=True)
        return path

    def remove_partial_writes(self) -> None:
        """Deletes the temporary files that a kill during :meth:`save` leaves behind."""
        remove_partial_writes(self.directory, run_files.CHECKPOINT_NAMES)

    def load_latest(self, map_location=None) -> dict | None:
        """The newest checkpoint that loads safely; a corrupt or unsafe one is reported and skipped.

        Raises UnsafeCheckpoint when checkpoints exist, none loads, and some were refused
        as unsafe: starting afresh over them would discard a run the user may trust.
        """
        unsafe = []
        for path in reversed(self.paths()):
            try:
                return load_checkpoint(path, map_location=map_location)
            except UnsafeCheckpoint as err:
                unsafe.append(path)
                log.warning(
                    "checkpoint %s is not a plain-data checkpoint (%s): not loaded, since loading it could run "
                    "code; falling back to the previous one",
                    path,
                    err,
                )
            except Exception as err:  # noqa: BLE001 - any other failure to read means corrupt
                log.warning("checkpoint %s is corrupt (%s); falling back to the previous one", path, err)
        if unsafe:
            raise UnsafeCheckpoint(
                f"{self.directory} holds no checkpoint that loads safely ({unsafe[0].name} would need full "
                f"unpickling, which can run code): move the checkpoints away to start the run again, or "
                f"choose another hydra.run.dir"
            )
        return None
