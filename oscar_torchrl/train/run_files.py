"""The files of a run dir that more than one module reads or writes."""

CONFIG = "config.yaml"  # the resolved config, written once the inputs are checked
METRICS = "metrics.csv"
SUMMARY = "summary.json"  # written when the run finishes
ERROR = "error.txt"  # a failed multirun job's one-line error
INTERRUPTED = "interrupted.txt"  # the line of a run a signal stopped, until it is resumed
LOCK = "run.lock"  # the lock that keeps a second process out (run_lock); holds the holder's pid and host
