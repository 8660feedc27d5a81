"""WriteError: a file of a run could not be written; importable without Taichi (the CLI reports it)."""
from __future__ import annotations

import os
import re
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


class WriteError(Exception):
    """A file of the run could not be written (disk full, file-size limit, I/O error); one line."""

    def __init__(self, path: Path, exc: BaseException):
        found = re.search(r"errno = (\d+)", str(exc))  # h5py puts it in the message of a RuntimeError
        self.errno = getattr(exc, "errno", None) or (int(found.group(1)) if found else None)
        reason = f"[Errno {self.errno}] {os.strerror(self.errno)}" if self.errno else " ".join(str(exc).split())
        super().__init__(f"cannot write '{path}': {reason}")


@contextmanager
def writing(path: Path) -> Iterator[None]:
    """Turn an OSError or HDF5 error raised inside the block into a WriteError naming path."""
    try:
        yield
    except (OSError, RuntimeError) as exc:
        raise WriteError(path, exc) from exc
