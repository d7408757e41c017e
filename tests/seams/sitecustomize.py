"""A test seam, put on PYTHONPATH by tests that need a full disk where no tmpfs can be mounted:
with OSCAR_TEST_ENOSPC_AFTER=N, every write of a file under a checkpoints/ dir after the N-th
fails with ENOSPC, as a full filesystem's would."""

import errno
import os
import pathlib

_after = os.environ.get("OSCAR_TEST_ENOSPC_AFTER")
if _after is not None:
    _write_bytes = pathlib.Path.write_bytes
    _calls = {"n": 0}

    def write_bytes(self, data):
        if self.parent.name == "checkpoints":
            _calls["n"] += 1
            if _calls["n"] > int(_after):
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return _write_bytes(self, data)

    pathlib.Path.write_bytes = write_bytes
