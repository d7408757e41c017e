"""The trainer's fault points: a hook object it calls at each, which does nothing unless replaced.

The tests' fault seam (tests/seams/sitecustomize.py) installs a subclass that kills the
process, or fails a write, at one of these points, as a scheduler or a full disk would:

- :meth:`RunHooks.phase_step` after each step of an algorithm's own phase (OSCAR's VAE fit);
- :meth:`RunHooks.phase_done` once such a phase is done (OSCAR's D_ood built);
- :meth:`RunHooks.train_step` after each gradient step;
- :meth:`RunHooks.evaluation_starting` as an evaluation starts;
- :meth:`RunHooks.checkpoint_writing` just before a checkpoint's bytes are written to its
  temporary file.

Only the trainer's modules import this one (``oscar_torchrl`` and the library never do), so
that the seam can install its hooks as soon as it is first imported.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["RunHooks", "current", "install"]


class RunHooks:
    """The no-op hooks. A subclass overrides the points it needs."""

    def phase_step(self, phase: str, step: int, steps: int) -> None:
        """``step`` of ``steps`` of the algorithm's own ``phase`` is done (and recorded)."""

    def phase_done(self, phase: str) -> None:
        """The algorithm's own ``phase`` is done."""

    def train_step(self, step: int) -> None:
        """Gradient step ``step`` is done (its priorities not yet updated, nothing recorded yet)."""

    def evaluation_starting(self, step: int) -> None:
        """The evaluation at ``step`` starts."""

    def checkpoint_writing(self, tmp_path: Path, data: memoryview) -> None:
        """A checkpoint's serialized ``data`` is about to be written to ``tmp_path``, the temporary
        file that is then renamed into place. Raising OSError here is a failed write."""


_hooks = RunHooks()


def current() -> RunHooks:
    """The hooks in use: the ones :func:`install` set last, or the no-op ones."""
    return _hooks


def install(hooks: RunHooks) -> RunHooks:
    """Uses ``hooks`` from now on, in this process; returns the ones it replaces."""
    global _hooks
    previous, _hooks = _hooks, hooks
    return previous
