"""The trainer app on top of the library: Algorithm 1 as a Hydra app (``oscar-train``, ``python train.py``).

Its config and algorithms; the trainer (trainer, with phases, loop, preflight, entry and the
fault points in hooks); the run dir (run_files, its schema; checkpoints, run state, lock,
preemption, recording); and, in ``conf/``, the Hydra configs. Nothing is imported here, so that
the report can read :mod:`oscar_torchrl.train.run_files` without loading the trainer.
"""
