"""A run dir's infrastructure: checkpoints (:mod:`.checkpoint`), the state a resume restores
(:mod:`.run_state`), metrics.csv (:mod:`.recording`), the lock (:mod:`.run_lock`), stop signals
(:mod:`.preemption`), the fault points (:mod:`.hooks`) and a saved config read back
(:mod:`.saved_config`). The files' names are the schema's, :mod:`oscar_torchrl.run_files`."""
