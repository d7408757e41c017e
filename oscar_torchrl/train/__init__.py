"""The trainer app on top of the library: Algorithm 1 as a Hydra app (``oscar-train``, ``python train.py``).

In folders by concern: ``algorithm1/`` (the trainer, top to bottom: trainer, phases, preflight,
loop), ``run_dir/`` (checkpoints, run state, metrics, the lock, stop signals, fault points, a
saved config read back), ``cli/`` (the Hydra entry and its callback, the stored config groups,
the sweep checks), ``algorithms/`` (the Algorithm seam and one module per algorithm), ``config.py``
(the nodes every run has) and ``conf/`` (the Hydra configs). The run dir's schema, which the
report reads too, is :mod:`oscar_torchrl.run_files`. Nothing is imported here.
"""
