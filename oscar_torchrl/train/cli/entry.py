"""The command line's edge: a run in Hydra's output dir, its errors turned into one line and an exit code.

Exit codes: 0 done, 2 a user error (or a divergence, or a run dir another process holds), 74
an output the OS would not write (a full disk, a quota, a read-only or forbidden dir: the line
names the file and what was kept), 75 interrupted by a stop signal (resumable: the line
printed says how; under submitit, whose SIGUSR2 handler requeues the job, submitit's own
code), anything else a bug.
"""

from __future__ import annotations

import contextlib
import errno
import logging
import sys
from pathlib import Path

from omegaconf import DictConfig

from oscar_torchrl import run_files
from oscar_torchrl.atomic import WRITE_ERRORS, atomic_write_text
from oscar_torchrl.data import ChecksumMismatch, D4RLFormatError
from oscar_torchrl.data.sources import DatasetNotFound
from oscar_torchrl.train.algorithm1.preflight import check_inputs
from oscar_torchrl.train.algorithm1.trainer import run_algorithm
from oscar_torchrl.train.config import ConfigError, lock_wait_seconds
from oscar_torchrl.train.run_dir import run_lock
from oscar_torchrl.train.run_dir.checkpoint import (
    CheckpointDir,
    IncompatibleCheckpoint,
    TrainingDiverged,
    UnsafeCheckpoint,
)
from oscar_torchrl.train.run_dir.preemption import EXIT_INTERRUPTED, RunInterrupted, StopSignals

__all__ = [
    "EXIT_USER_ERROR",
    "EXIT_WRITE_FAILED",
    "USER_ERRORS",
    "error_line",
    "kept_outputs",
    "resume_command",
    "run_from_hydra",
    "write_error_message",
]

#: the exit code of a user error: a bad config or input, a divergence, a run dir another process holds
EXIT_USER_ERROR = 2
#: the exit code of a run stopped by an output the OS would not write (sysexits' EX_IOERR)
EXIT_WRITE_FAILED = 74
#: the errors a user can fix, reported as their message's first line
USER_ERRORS = (
    ConfigError,
    ChecksumMismatch,
    D4RLFormatError,
    DatasetNotFound,
    UnsafeCheckpoint,
    IncompatibleCheckpoint,
    run_lock.RunDirLocked,
)


def error_line(err: BaseException) -> str:
    """A user error's one line: the first of its message."""
    return str(err).splitlines()[0]


def resume_command(run_dir: Path, overrides: list[str]) -> str:
    """The command line that continues ``run_dir``: the same program and overrides, resume=auto."""
    kept = [o for o in overrides if not o.startswith(("resume=", "hydra.run.dir="))]
    program = "python train.py" if Path(sys.argv[0]).name == "train.py" else "oscar-train"
    return " ".join([program, *kept, "resume=auto", f"hydra.run.dir={run_dir}"])


def kept_outputs(run_dir: Path) -> str:
    """What a run that stops on a write error leaves to resume from: its newest checkpoint and metrics."""
    paths = CheckpointDir(run_dir / run_files.CHECKPOINTS).paths()
    kept = [f"the last good checkpoint {paths[-1].name}" if paths else "no checkpoint"]
    rows = run_files.read_metrics(run_dir / run_files.METRICS, kinds=(run_files.TRAIN, run_files.EVAL))
    kept.append(
        f"{run_files.METRICS} up to step {int(rows[-1]['step']):,}"
        if rows
        else f"no training rows in {run_files.METRICS}"
    )
    return " and ".join(kept)


def write_error_message(err: OSError, run_dir: Path) -> str:
    name = errno.errorcode.get(err.errno, str(err.errno))
    return f"cannot write {err.filename}: {WRITE_ERRORS[err.errno]} ({name}); kept {kept_outputs(run_dir)}"


def run_from_hydra(cfg: DictConfig) -> float:
    """train.py's body: :func:`~oscar_torchrl.train.algorithm1.trainer.run_algorithm` in Hydra's output dir, once
    the inputs are checked and under the run dir's lock; returns the final normalized score.

    The lock is taken once per kind of run: a single run's by the CheckOutputDir callback, before
    Hydra writes into the dir; a multirun job's here, for the whole job, its error line included
    (an exit from a job's callback would end the whole sweep). A user error or a write error is
    one line on stderr and an exit code (a multirun job writes the line to error.txt and raises,
    so that the other jobs go on); a stop signal writes the resume command to interrupted.txt
    and exits with EXIT_INTERRUPTED.
    """
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    hydra_cfg = HydraConfig.get()
    run_dir = Path(hydra_cfg.runtime.output_dir)
    multirun = hydra_cfg.mode == RunMode.MULTIRUN
    # a log line that cannot be written (a full disk) must not print a traceback of its own
    logging.raiseExceptions = False
    # a multirun job holds its lock until its outcome (interrupted.txt, error.txt) is written
    with (
        StopSignals() as stop,
        run_lock.holding(run_dir, lock_wait_seconds(cfg)) if multirun else contextlib.nullcontext(),
    ):
        try:
            algorithm = check_inputs(cfg, run_dir)
            return run_algorithm(algorithm, run_dir, stop)["final_normalized_score"]
        except RunInterrupted as err:
            message = f"{err}, resume with {resume_command(run_dir, list(hydra_cfg.overrides.task))}"
            atomic_write_text(run_dir / run_files.INTERRUPTED, message + "\n")  # the sweep report reads it
            print(message, file=sys.stderr, flush=True)
            stop.hand_on(err.signum)  # submitit's handler requeues the job from here
            sys.exit(EXIT_INTERRUPTED)
        except Exception as err:
            write_error = isinstance(err, OSError) and err.errno in WRITE_ERRORS
            user_error = isinstance(err, USER_ERRORS + (TrainingDiverged,))
            if write_error:
                message = write_error_message(err, run_dir)
            elif user_error:
                message = error_line(err)
            else:
                message = f"{type(err).__name__}: {err}".splitlines()[0]
            if multirun:
                # the other jobs go on; the sweep report reads this line, written under the job's lock
                with contextlib.suppress(OSError):
                    atomic_write_text(run_dir / run_files.ERROR, message + "\n")
                    (run_dir / run_files.INTERRUPTED).unlink(missing_ok=True)
                raise
            if not (user_error or write_error):
                raise
            print(f"error: {message}", file=sys.stderr)
            sys.exit(EXIT_WRITE_FAILED if write_error else EXIT_USER_ERROR)
