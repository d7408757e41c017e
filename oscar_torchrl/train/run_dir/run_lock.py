"""One process per run dir: an exclusive ``flock`` on ``<run dir>/run.lock``, held for the whole run.

The kernel releases the lock when the process ends, however it ends (SIGKILL included), so a
stale lock file never blocks a later run. The lock file holds the holder's pid and host, for
the refusal's message.

What is guaranteed, by filesystem:

- a local filesystem (ext4, xfs, tmpfs, ...): two processes on the machine exclude each other;
- NFS (Linux clients since 2.6.12): ``flock`` is emulated with byte-range locks that the server
  arbitrates, so processes on different clients exclude each other too (NFSv4, or v3 with lockd);
- Lustre mounted with ``-o flock``: cluster-wide; with ``-o localflock``: only processes on the
  same node exclude each other; with neither (the default ``noflock``) ``flock`` fails, and the
  run goes on unlocked, saying so in a warning;
- any filesystem where ``flock`` fails (ENOSYS, ENOLCK, EOPNOTSUPP): the same warning, no lock.
"""

from __future__ import annotations

import errno
import fcntl
import logging
import os
import socket
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from oscar_torchrl import run_files

__all__ = ["RunDirLocked", "acquire", "release", "holding"]

log = logging.getLogger(__name__)
_UNSUPPORTED = (errno.ENOSYS, errno.ENOLCK, errno.EOPNOTSUPP, errno.EINVAL)
_held: dict[Path, int] = {}  # the run dirs this process holds: resolved path -> the lock file's fd


class RunDirLocked(Exception):
    """Another live process holds the run dir."""


def acquire(run_dir: str | os.PathLike, wait_s: float = 0.0, poll_s: float = 0.1) -> bool:
    """Locks ``run_dir`` for this process, waiting up to ``wait_s`` seconds for another holder to exit.

    Returns True if this call took the lock, False if this process already held it (or the
    filesystem cannot lock, after a warning). Raises RunDirLocked, naming the holder, when
    another process still holds it after ``wait_s``; nothing in the dir is written then.
    """
    run_dir = Path(run_dir).resolve()
    if run_dir in _held:
        return False
    run_dir.mkdir(parents=True, exist_ok=True)
    path = run_dir / run_files.LOCK
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    deadline = time.monotonic() + wait_s
    while True:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            break
        except BlockingIOError:
            if time.monotonic() >= deadline:
                holder = os.pread(fd, 200, 0).decode(errors="replace").strip() or "another process"
                os.close(fd)
                waited = f" after waiting {wait_s:g} s" if wait_s > 0 else ""
                raise RunDirLocked(
                    f"{run_dir} is in use by {holder}{waited}: a run dir takes one process at a time; "
                    f"wait for it to end, stop it, or choose another hydra.run.dir"
                ) from None
            time.sleep(poll_s)
        except OSError as err:
            if err.errno not in _UNSUPPORTED:
                os.close(fd)
                raise
            log.warning(
                "%s cannot be locked on this filesystem (%s): nothing stops a second process from using it",
                run_dir,
                err.strerror,
            )
            os.close(fd)
            return False
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"pid {os.getpid()} on {socket.gethostname()}\n".encode(), 0)
    _held[run_dir] = fd
    return True


def release(run_dir: str | os.PathLike) -> None:
    """Unlocks ``run_dir`` if this process holds it (the lock file stays: removing it would race)."""
    fd = _held.pop(Path(run_dir).resolve(), None)
    if fd is not None:
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)


@contextmanager
def holding(run_dir: str | os.PathLike, wait_s: float = 0.0) -> Iterator[None]:
    """Holds ``run_dir``'s lock for the block (or keeps holding it, if this process already did)."""
    took = acquire(run_dir, wait_s)
    try:
        yield
    finally:
        if took:
            release(run_dir)
