"""Fault injection for the reliability tests: ``OSCAR_FAULT=<point>`` SIGKILLs the process there.

Points: ``vae_fit``, ``ood_build``, ``train_step:<n>``, ``checkpoint_write``, ``eval``.
``OSCAR_FAULT_SIGNAL=SIGTERM`` (or SIGUSR2, SIGINT) sends that signal instead, as a
scheduler would. Unset (always, outside tests) it costs one environment lookup per call site.
"""

from __future__ import annotations

import os
import signal

__all__ = ["fault_point"]


def fault_point(name: str) -> None:
    if os.environ.get("OSCAR_FAULT") == name:
        os.kill(os.getpid(), getattr(signal, os.environ.get("OSCAR_FAULT_SIGNAL", "SIGKILL")))
