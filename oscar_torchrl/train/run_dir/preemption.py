"""Stopping cleanly when a scheduler or a closing terminal asks: SIGTERM, SIGUSR2 (Slurm's and
submitit's warning before a time limit or on preemption), SIGINT and SIGHUP (a terminal or SSH
session that closes).

:class:`StopSignals` turns the first such signal into a request that the trainer
honours at its next safe point: after the gradient step, evaluation or D_ood build
in progress, it writes a checkpoint at that step and raises :class:`RunInterrupted`.
A signal that was ignored when the run started stays ignored (``nohup`` ignores
SIGHUP, so a run started under it keeps running when its terminal closes).
A second signal exits at once: checkpoints, summaries and metrics rewrites are
atomic (a cut-short checkpoint write leaves only a temporary file, removed on
resume) and metrics rows are appended whole, then trimmed back to the checkpoint's
step on resume, so nothing a resume reads is left half-written. When the signal's previous handler was a Python callable
(submitit installs one for SIGUSR2, which checkpoints the job and requeues it), that
handler is called after the checkpoint, so the scheduler's requeue goes on; the job
it requeues (Hydra's submitit launcher hands on the same job) gets ``resume=auto``
among its overrides, so it continues from the checkpoint in the same run dir.
"""

from __future__ import annotations

import os
import signal
import sys

__all__ = ["EXIT_INTERRUPTED", "RunInterrupted", "StopSignals", "resume_when_requeued"]

#: the exit code of an interrupted run (sysexits' EX_TEMPFAIL: try again), not a failure
EXIT_INTERRUPTED = 75
SIGNALS = tuple(
    getattr(signal, name) for name in ("SIGTERM", "SIGUSR2", "SIGINT", "SIGHUP") if hasattr(signal, name)
)


class RunInterrupted(Exception):
    """A stop signal was honoured: the run stopped at a safe point, resumable."""

    def __init__(self, signum: int, step: int | None) -> None:
        self.signum, self.step = signum, step
        where = f"at step {step:,}" if step is not None else "before the first checkpoint"
        what = "checkpoint written" if step is not None else "no checkpoint yet, a resume starts again"
        super().__init__(f"interrupted {where} by {signal.Signals(signum).name}: {what}")


class StopSignals:
    """A context manager that records the first stop signal and restores the handlers on exit."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self._previous: dict[int, object] = {}

    def __enter__(self) -> StopSignals:
        for signum in SIGNALS:
            if signal.getsignal(signum) is signal.SIG_IGN:
                continue  # e.g. SIGHUP under nohup: the user asked for the run to outlive the terminal
            try:
                self._previous[signum] = signal.signal(signum, self._handle)
            except ValueError:  # not the main thread: signals stay with whoever owns them
                pass
        return self

    def __exit__(self, *exc) -> None:
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)
        self._previous.clear()

    def _handle(self, signum, frame) -> None:
        if self.signum is not None:
            print(f"{signal.Signals(signum).name} again: exiting at once", file=sys.stderr, flush=True)
            os._exit(EXIT_INTERRUPTED)
        self.signum = signum

    def check(self, step: int | None) -> None:
        """Raises RunInterrupted if a stop was requested (the caller has made ``step`` safe)."""
        if self.signum is not None:
            raise RunInterrupted(self.signum, step)

    def hand_on(self, signum: int) -> None:
        """Calls the handler that was there before ours (submitit's requeue), if it is a Python callable."""
        previous = self._previous.get(signum)
        # Python's own SIGINT handler would only raise KeyboardInterrupt: a traceback, not a requeue
        if callable(previous) and previous is not signal.default_int_handler:
            self.__exit__()
            resume_when_requeued(previous)
            previous(signum, None)


def resume_when_requeued(handler) -> bool:
    """Adds ``resume=auto`` to the job that submitit's SIGUSR2 handler is about to requeue.

    submitit's handler (a bound ``SignalHandler`` method) requeues the job's delayed
    submission; for Hydra's submitit launcher its first argument is the job's list of
    overrides. Returns whether the overrides were found and set.
    """
    delayed = getattr(getattr(handler, "__self__", None), "_delayed", None)
    args = getattr(delayed, "args", None)
    overrides = args[0] if args else None
    if not isinstance(overrides, list) or not all(isinstance(o, str) for o in overrides):
        return False
    overrides[:] = [o for o in overrides if not o.lstrip("+~").startswith("resume=")] + ["resume=auto"]
    return True
