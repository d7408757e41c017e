"""The tests' fault seam: put on PYTHONPATH by tests/conftest.py for every train.py a test starts,
it does nothing unless one of these is set.

- ``OSCAR_FAULT=<point>`` kills the process there with SIGKILL, or with
  ``OSCAR_FAULT_SIGNAL`` (SIGTERM, SIGUSR2, SIGINT, SIGHUP), as a scheduler would. Points:
  ``vae_fit`` (half-way through the fit), ``ood_build`` (once D_ood is built),
  ``train_step:<n>`` (after the n-th gradient step), ``eval`` (as an evaluation starts) and
  ``checkpoint_write`` (with the second checkpoint half-written to its temporary file).
- ``OSCAR_TEST_ENOSPC_AFTER=N``: every checkpoint write after the N-th fails with ENOSPC, as
  a full filesystem's would (for machines where no tmpfs can be mounted).

The faults go through the trainer's hooks (oscar_torchrl.train.run_dir.hooks): a FaultHooks is
installed with ``hooks.install`` when the process itself imports that module (an import hook),
so this file imports nothing heavy at start-up, and the other Python processes that inherit the
environment (tools that torch or a launcher starts) are left alone. No production module reads
these variables.
"""

import errno
import importlib.abc
import importlib.machinery
import os
import signal
import sys

HOOKS = "oscar_torchrl.train.run_dir.hooks"
_fault = os.environ.get("OSCAR_FAULT")
_enospc_after = os.environ.get("OSCAR_TEST_ENOSPC_AFTER")


def _kill() -> None:
    os.kill(os.getpid(), getattr(signal, os.environ.get("OSCAR_FAULT_SIGNAL", "SIGKILL")))


def _install(hooks) -> None:
    """Installs the faults the environment asks for through ``hooks`` (the hooks module)."""
    at_step = int(_fault.split(":")[1]) if _fault and _fault.startswith("train_step:") else None
    if _fault and at_step is None and _fault not in ("vae_fit", "ood_build", "eval", "checkpoint_write"):
        raise ValueError(f"unknown OSCAR_FAULT point {_fault!r}")

    class FaultHooks(hooks.RunHooks):
        checkpoints_written = 0

        def phase_step(self, phase, step, steps):  # OSCAR's VAE fit is the phase "vae"
            if _fault == "vae_fit" and phase == "vae" and step == steps // 2:
                _kill()

        def phase_done(self, phase):  # and D_ood's build "ood"
            if _fault == "ood_build" and phase == "ood":
                _kill()

        def train_step(self, step):
            if step == at_step:
                _kill()

        def evaluation_starting(self, step):
            if _fault == "eval":
                _kill()

        def checkpoint_writing(self, tmp_path, data):
            self.checkpoints_written += 1
            if _enospc_after is not None and self.checkpoints_written > int(_enospc_after):
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
            # the step-0 checkpoint is written whole; the next one is cut short
            if _fault == "checkpoint_write" and self.checkpoints_written == 2:
                tmp_path.write_bytes(data[: len(data) // 2])
                _kill()

    hooks.install(FaultHooks())


class _AfterHooksImport(importlib.abc.MetaPathFinder):
    """Runs _install on oscar_torchrl.train.run_dir.hooks once it is loaded."""

    def find_spec(self, name, path, target=None):
        if name != HOOKS:
            return None
        sys.meta_path.remove(self)
        spec = importlib.machinery.PathFinder.find_spec(name, path)
        exec_module = spec.loader.exec_module

        def exec_and_install(module):
            exec_module(module)
            _install(module)

        spec.loader.exec_module = exec_and_install
        return spec


if _fault or _enospc_after is not None:
    if HOOKS in sys.modules:  # imported before the seam ran: install at once
        _install(sys.modules[HOOKS])
    else:
        sys.meta_path.insert(0, _AfterHooksImport())
