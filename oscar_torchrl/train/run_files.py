"""The files of a run dir that more than one module reads or writes."""

CONFIG = "config.yaml"  # the resolved config, written once the inputs are checked
METRICS = "metrics.csv"
SUMMARY = "summary.json"  # written when the run finishes
ERROR = "error.txt"  # a failed multirun job's one-line error
INTERRUPTED = "interrupted.txt"  # the line of a run a signal stopped, until it is resumed
LOCK = "run.lock"  # the lock that keeps a second process out (run_lock); holds the holder's pid and host

# the config keys that steer a run without changing its results: a resume may change them
# (config.check_resumable), and the report never splits jobs on them (report.runs)
STEERING_KEYS = (
    "resume",
    "progress",
    "logger",
    "num_threads",
    "lock_wait_s",
    "checkpoint.every",
    "checkpoint.keep",
)
