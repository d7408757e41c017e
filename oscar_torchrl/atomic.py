"""Atomic file replacement: write to a temporary name beside the target, fsync, rename into place.

A write that the OS refuses (:data:`WRITE_ERRORS`: a full disk, a quota, a read-only or
forbidden dir) raises OSError naming the target, not the temporary file, which is removed.
"""

from __future__ import annotations

import errno
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

__all__ = ["WRITE_ERRORS", "atomic_path", "atomic_write_text", "partial_writes", "remove_partial_writes"]

#: the OS errors a run reports as one line (the file, the error, what was kept), by errno
WRITE_ERRORS = {
    errno.ENOSPC: "no space left on the device",
    errno.EDQUOT: "disk quota exceeded",
    errno.EROFS: "read-only filesystem",
    errno.EACCES: "permission denied",
}
_TMP_PREFIX = ".{name}."  # a temporary file is .<target's name>.<random><suffix>, beside the target


@contextmanager
def atomic_path(path: str | os.PathLike, suffix: str = ".tmp") -> Iterator[Path]:
    """Yields a temporary path to write; on success it is fsynced and renamed to ``path``.

    If the block raises (or the process dies) the target is untouched: the old file,
    if any, stays whole, and the temporary file is removed (or, after a kill, left for
    :func:`remove_partial_writes` to clean up).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=_TMP_PREFIX.format(name=path.name), suffix=suffix)
    os.close(fd)
    try:
        yield Path(tmp)
        with open(tmp, "rb") as handle:
            os.fsync(handle.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
        dir_fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)
    except OSError as err:
        Path(tmp).unlink(missing_ok=True)
        if err.filename in (None, tmp):
            raise OSError(err.errno, err.strerror, str(path)) from err
        raise
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """``path.write_text(text)``, atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def partial_writes(directory: str | os.PathLike, name: str = "*", suffix: str = ".tmp") -> list[Path]:
    """The temporary files in ``directory`` that a kill during :func:`atomic_path` left behind, for
    the targets whose names match the glob ``name``."""
    directory = Path(directory)
    if not directory.is_dir():
        return []
    return sorted(directory.glob(f"{_TMP_PREFIX.format(name=name)}*{suffix}"))


def remove_partial_writes(directory: str | os.PathLike, name: str = "*", suffix: str = ".tmp") -> None:
    """Deletes :func:`partial_writes`."""
    for tmp in partial_writes(directory, name, suffix):
        tmp.unlink(missing_ok=True)
