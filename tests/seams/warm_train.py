"""A warm train.py for the tests: torch, torchrl, Hydra and Gymnasium are imported once, and each
run is a child process forked from here.

conftest.run_train writes one request per run (a JSON line on stdin: argv, env, cwd, timeout).
The child takes the request's environment (the fault seam, sitecustomize.py, is installed from
it), stdin from /dev/null and its stdout and stderr in files, and runs train.py as ``__main__``.
The reply (a JSON line) gives its exit status as subprocess does (-N for a signal) and its two
outputs. Each run is a process of its own, with its own pid, signals and exit, as when a user
starts train.py; only the imports are shared, which are most of a short run's time.
"""

import atexit
import json
import os
import runpy
import signal
import sys
import tempfile
import time
import traceback

# the libraries train.py imports; oscar_torchrl.train.trainer is left to the child, where the fault
# seam wraps it on import
import gymnasium  # noqa: F401
import h5py  # noqa: F401
import hydra  # noqa: F401
import mujoco  # noqa: F401
import torch  # noqa: F401
import torchrl.envs  # noqa: F401
import torchrl.objectives  # noqa: F401
from hydra.core.hydra_config import HydraConfig  # noqa: F401
from hydra.experimental.callback import Callback  # noqa: F401

import oscar_torchrl  # noqa: F401
import oscar_torchrl.envs  # noqa: F401

SEAM = os.path.join(os.path.dirname(os.path.abspath(__file__)), "sitecustomize.py")


def run_child(request: dict, out_path: str, err_path: str, replies) -> None:
    replies.close()
    os.environ.clear()
    os.environ.update(request["env"])
    os.chdir(request["cwd"])
    null = os.open(os.devnull, os.O_RDONLY)
    os.dup2(null, 0)
    os.close(null)
    for fd, path in ((1, out_path), (2, err_path)):
        handle = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        os.dup2(handle, fd)
        os.close(handle)
    sys.stdout = open(1, "w", closefd=False)  # noqa: SIM115
    sys.stderr = open(2, "w", buffering=1, closefd=False)  # noqa: SIM115
    sys.argv = list(request["argv"])
    sys.path[0] = os.path.dirname(os.path.abspath(sys.argv[0]))
    code = 0
    try:
        runpy.run_path(SEAM, run_name="sitecustomize")
        runpy.run_path(sys.argv[0], run_name="__main__")
    except SystemExit as exit_:
        if exit_.code is None or isinstance(exit_.code, int):
            code = exit_.code or 0
        else:
            print(exit_.code, file=sys.stderr)
            code = 1
    except BaseException:  # noqa: BLE001 - what the interpreter does with an uncaught exception
        traceback.print_exc()
        code = 1
    try:
        atexit._run_exitfuncs()
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)


def main() -> None:
    replies = os.fdopen(os.dup(1), "w")
    os.dup2(2, 1)  # a library's print at import goes to stderr, not into the replies
    for line in sys.stdin:
        request = json.loads(line)
        out_fd, out_path = tempfile.mkstemp(prefix="warm_train.", suffix=".out")
        err_fd, err_path = tempfile.mkstemp(prefix="warm_train.", suffix=".err")
        os.close(out_fd)
        os.close(err_fd)
        sys.stdout.flush()
        sys.stderr.flush()
        pid = os.fork()
        if pid == 0:
            run_child(request, out_path, err_path, replies)
        deadline, timed_out = time.monotonic() + request["timeout"], False
        while True:
            done, status = os.waitpid(pid, os.WNOHANG)
            if done:
                break
            if time.monotonic() > deadline:
                os.kill(pid, signal.SIGKILL)
                _, status = os.waitpid(pid, 0)
                timed_out = True
                break
            time.sleep(0.02)
        outputs = []
        for path in (out_path, err_path):
            with open(path, errors="replace") as handle:
                outputs.append(handle.read())
            os.unlink(path)
        reply = {"returncode": os.waitstatus_to_exitcode(status), "timed_out": timed_out}
        reply["stdout"], reply["stderr"] = outputs
        replies.write(json.dumps(reply) + "\n")
        replies.flush()


if __name__ == "__main__":
    main()
