"""An exclusive lock on a run file for the process that writes it: `.RUN.h5.lock` beside RUN.h5.

The lock is an fcntl.flock on that file, which holds the owner's PID and host. The kernel drops a
flock when its process dies, so a lock file left by a killed run is simply taken over.
"""
from __future__ import annotations

import fcntl
import os
import socket
from pathlib import Path


class RunFileLocked(Exception):
    """Another live process holds the run file (its run lock, or HDF5's file lock as a reader); one line."""


class RunLock:
    """`with RunLock(run):` holds the run file's lock for the block; RunFileLocked if another holds it."""

    def __init__(self, run: str | os.PathLike):
        self.run = Path(run)
        self.path = self.run.with_name(f".{self.run.name}.lock")

    def __enter__(self) -> RunLock:
        self._fd = self._take()
        try:
            os.ftruncate(self._fd, 0)
            os.write(self._fd, f"{os.getpid()} {socket.gethostname()}\n".encode())
        except BaseException:
            self.__exit__()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.path.unlink(missing_ok=True)  # still locked: whoever opened it meanwhile sees it gone and retries
        os.close(self._fd)

    def _take(self) -> int:
        while True:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                owner = os.read(fd, 256).decode(errors="replace").split()
                os.close(fd)
                raise RunFileLocked(f"'{self.run}' is being written by {_owner(owner)} (lock {self.path.name}); "
                                    f"wait for it or stop it") from None
            except BaseException:
                os.close(fd)
                raise
            if _same_file(fd, self.path):
                return fd
            os.close(fd)  # its last owner removed it after we opened it


def lock_owner(run: str | os.PathLike) -> str | None:
    """Who is writing the run file now ("process PID[ on HOST]"), or None when no live process holds
    its lock. It probes with a shared lock held for an instant and never creates the lock file."""
    try:
        fd = os.open(RunLock(run).path, os.O_RDONLY)
    except FileNotFoundError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return _owner(os.read(fd, 256).decode(errors="replace").split())
    finally:
        os.close(fd)  # and with it the probe's lock
    return None


def _owner(words: list[str]) -> str:
    if not words:
        return "another process"
    host = f" on {words[1]}" if len(words) > 1 and words[1] != socket.gethostname() else ""
    return f"process {words[0]}{host}"


def _same_file(fd: int, path: Path) -> bool:
    try:
        return os.stat(path).st_ino == os.fstat(fd).st_ino
    except FileNotFoundError:
        return False
