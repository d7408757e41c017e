"""The tests' fault seam: put on PYTHONPATH by tests/conftest.py for every train.py a test starts,
it does nothing unless one of these is set.

- ``OSCAR_FAULT=<point>`` kills the process there with SIGKILL, or with
  ``OSCAR_FAULT_SIGNAL`` (SIGTERM, SIGUSR2, SIGINT, SIGHUP), as a scheduler would. Points:
  ``vae_fit`` (half-way through the fit), ``ood_build`` (once D_ood is built),
  ``train_step:<n>`` (after the n-th gradient step), ``eval`` (as an evaluation starts) and
  ``checkpoint_write`` (with the next checkpoint half-written to its temporary file).
- ``OSCAR_TEST_ENOSPC_AFTER=N``: every checkpoint write after the N-th fails with ENOSPC, as
  a full filesystem's would (for machines where no tmpfs can be mounted).

The trainer's functions are wrapped here, from outside, when the process itself imports
oscar_torchrl.train.trainer (an import hook): this file imports nothing heavy at start-up, so
the other Python processes that inherit the environment (tools that torch or a launcher
starts) are left alone. No production module reads these variables.
"""

import errno
import importlib.abc
import importlib.machinery
import os
import signal
import sys

_fault = os.environ.get("OSCAR_FAULT")
_enospc_after = os.environ.get("OSCAR_TEST_ENOSPC_AFTER")


def _kill() -> None:
    os.kill(os.getpid(), getattr(signal, os.environ.get("OSCAR_FAULT_SIGNAL", "SIGKILL")))


def _install_faults(trainer) -> None:
    import functools
    import io
    import tempfile

    import torch

    checkpoint = sys.modules["oscar_torchrl.train.checkpoint"]

    if _fault == "vae_fit":
        fit = trainer.fit_state_vae

        @functools.wraps(fit)
        def fit_state_vae(*args, callback=None, steps, **kwargs):
            def killing(step, losses):
                callback(step, losses)
                if step == steps // 2:
                    _kill()

            return fit(*args, callback=killing, steps=steps, **kwargs)

        trainer.fit_state_vae = fit_state_vae
    elif _fault == "ood_build":
        build = trainer.build_ood

        @functools.wraps(build)
        def build_ood(*args, **kwargs):
            result = build(*args, **kwargs)
            _kill()
            return result

        trainer.build_ood = build_ood
    elif _fault.startswith("train_step:"):
        at = int(_fault.split(":")[1])
        make = trainer.make_update_step

        @functools.wraps(make)
        def make_update_step(agent, cfg):
            update = make(agent, cfg)

            def killing(batch, step):
                out = update(batch, step)
                if step == at:
                    _kill()
                return out

            return killing

        trainer.make_update_step = make_update_step
    elif _fault == "eval":
        evaluate = trainer.evaluate

        @functools.wraps(evaluate)
        def killing_evaluate(*args, **kwargs):
            _kill()
            return evaluate(*args, **kwargs)

        trainer.evaluate = killing_evaluate
    elif _fault == "checkpoint_write":
        save = checkpoint.CheckpointDir.save
        saved = {"n": 0}

        @functools.wraps(save)
        def half_written_save(self, state, step):
            saved["n"] += 1
            if saved["n"] == 1:  # the step-0 checkpoint is written whole; the next one is cut short
                return save(self, state, step)
            buffer = io.BytesIO()
            torch.save(state, buffer)
            path = self.path(step)
            fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
            os.write(fd, buffer.getvalue()[: len(buffer.getvalue()) // 2])
            os.close(fd)
            _kill()

        checkpoint.CheckpointDir.save = half_written_save
    else:
        raise ValueError(f"unknown OSCAR_FAULT point {_fault!r}")


def _install_enospc() -> None:
    import pathlib

    write_bytes = pathlib.Path.write_bytes
    calls = {"n": 0}

    def full_disk_write_bytes(self, data):
        if self.parent.name == "checkpoints":
            calls["n"] += 1
            if calls["n"] > int(_enospc_after):
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return write_bytes(self, data)

    pathlib.Path.write_bytes = full_disk_write_bytes


class _AfterTrainerImport(importlib.abc.MetaPathFinder):
    """Runs _install_faults on oscar_torchrl.train.trainer once it is loaded."""

    def find_spec(self, name, path, target=None):
        if name != "oscar_torchrl.train.trainer":
            return None
        sys.meta_path.remove(self)
        spec = importlib.machinery.PathFinder.find_spec(name, path)
        exec_module = spec.loader.exec_module

        def exec_and_install(module):
            exec_module(module)
            _install_faults(module)

        spec.loader.exec_module = exec_and_install
        return spec


if _fault:
    sys.meta_path.insert(0, _AfterTrainerImport())
if _enospc_after is not None:
    _install_enospc()
