"""A warm train.py for the tests: torch, torchrl, Hydra and Gymnasium are imported once, and each
run is a child process forked from here.

conftest.run_train writes one request per run (a JSON line on stdin: argv, env, cwd, timeout).
The child takes the request's environment (the fault seam, sitecustomize.py, is installed from
it), stdin from /dev/null and pipes for stdout and stderr, and runs train.py as ``__main__``.
The reply (a JSON line) gives its exit status as subprocess does (-N for a signal) and the two
outputs, read to their end as subprocess.run does (so a process the run started that writes
after the run exits, such as multiprocessing's resource tracker, is heard). Each run is a
process of its own, with its own pid, signals and exit, as when a user starts train.py; only the
imports are shared, which are most of a short run's time. conftest starts a real subprocess
instead where a run needs an environment the imports could have read differently.
"""

import os
import sys

# the replies get their own copy of the pipe, before any import can print to fd 1
_REPLIES = os.fdopen(os.dup(1), "w")
os.dup2(2, 1)

import atexit  # noqa: E402
import json  # noqa: E402
import runpy  # noqa: E402
import selectors  # noqa: E402
import signal  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
import traceback  # noqa: E402

# the libraries train.py imports; oscar_torchrl.train (its hooks module above all) is left to the
# child, where the fault seam installs its hooks as the hooks module is imported
import gymnasium  # noqa: E402, F401
import h5py  # noqa: E402, F401
import hydra  # noqa: E402, F401
import mujoco  # noqa: E402, F401
import torch  # noqa: E402, F401
import torchrl.envs  # noqa: E402, F401
import torchrl.objectives  # noqa: E402, F401
from hydra.core.hydra_config import HydraConfig  # noqa: E402, F401
from hydra.experimental.callback import Callback  # noqa: E402, F401

import oscar_torchrl  # noqa: E402, F401
import oscar_torchrl.envs  # noqa: E402, F401

SEAM = os.path.join(os.path.dirname(os.path.abspath(__file__)), "sitecustomize.py")


def run_child(request: dict, out_fd: int, err_fd: int) -> None:
    _REPLIES.close()
    os.environ.clear()
    os.environ.update(request["env"])
    os.chdir(request["cwd"])
    null = os.open(os.devnull, os.O_RDONLY)
    os.dup2(null, 0)
    os.close(null)
    os.dup2(out_fd, 1)
    os.dup2(err_fd, 2)
    os.close(out_fd)
    os.close(err_fd)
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
    except KeyboardInterrupt:
        traceback.print_exc()
        code = -signal.SIGINT
    except BaseException:  # noqa: BLE001 - what the interpreter does with an uncaught exception
        traceback.print_exc()
        code = 1
    # what the interpreter does at exit: join the non-daemon threads, run the atexit functions
    try:
        threading._shutdown()
        atexit._run_exitfuncs()
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        if code < 0:  # the exit of an uncaught KeyboardInterrupt: killed by SIGINT
            signal.signal(-code, signal.SIG_DFL)
            os.kill(os.getpid(), -code)
        os._exit(code)


def serve(request: dict) -> dict:
    out_read, out_write = os.pipe()
    err_read, err_write = os.pipe()
    sys.stdout.flush()
    sys.stderr.flush()
    pid = os.fork()
    if pid == 0:
        os.close(out_read)
        os.close(err_read)
        run_child(request, out_write, err_write)
    os.close(out_write)
    os.close(err_write)
    deadline, timed_out = time.monotonic() + request["timeout"], False
    outputs = {out_read: bytearray(), err_read: bytearray()}
    with selectors.DefaultSelector() as selector:
        for fd in outputs:
            selector.register(fd, selectors.EVENT_READ)
        while selector.get_map():  # to the end of both, as subprocess.run's communicate
            left = deadline - time.monotonic()
            if left <= 0 and not timed_out:
                os.kill(pid, signal.SIGKILL)
                timed_out, deadline = True, time.monotonic() + 5  # what is left in the pipes, briefly
                continue
            if left <= 0:
                break
            for key, _ in selector.select(timeout=left):
                chunk = os.read(key.fd, 65536)
                if chunk:
                    outputs[key.fd] += chunk
                else:
                    selector.unregister(key.fd)
    for fd in outputs:
        os.close(fd)
    _, status = os.waitpid(pid, 0)
    return {
        "returncode": os.waitstatus_to_exitcode(status),
        "timed_out": timed_out,
        "stdout": outputs[out_read].decode(errors="replace"),
        "stderr": outputs[err_read].decode(errors="replace"),
    }


def main() -> None:
    if threading.active_count() != 1:
        print(f"warm_train: {threading.active_count()} threads before forking", file=sys.stderr)
    for line in sys.stdin:
        _REPLIES.write(json.dumps(serve(json.loads(line))) + "\n")
        _REPLIES.flush()


if __name__ == "__main__":
    main()
