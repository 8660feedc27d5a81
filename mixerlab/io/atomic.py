"""Atomic replacement of a file: it is written as a hidden temporary `.NAME.XXXXXXXX.tmp` in its own
folder, fsynced and renamed onto NAME, so a reader or a crash sees the old file or the new one, never a
torn one; and the temporaries of a file that a killed writer left."""
from __future__ import annotations

import os
import re
import secrets
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


@contextmanager
def atomic_path(path: str | os.PathLike, mode: int = 0o666) -> Iterator[Path]:
    """Yield the path of a new, empty hidden temporary beside path (made with mode less the umask, as
    open() makes a file) for the block to write. When the block ends the temporary is fsynced and
    os.replace()d onto path, and the folder fsynced (so the rename is durable too); when it raises,
    the temporary is removed and path is left as it was."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp")
    os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, mode))
    try:
        yield tmp
        _fsync(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _fsync(path.parent)


def temporaries(path: str | os.PathLike) -> list[Path]:
    """The hidden temporaries `.NAME.XXXXXXXX.tmp` of path (atomic_path's, as save_checkpoint,
    rebuild_run and a new RunWriter make them) that a killed writer left; not those of other files in
    the folder."""
    path = Path(path)
    pattern = re.compile(rf"\.{re.escape(path.name)}\.[a-z0-9_]+\.tmp")
    if not path.parent.is_dir():
        return []
    return sorted(p for p in path.parent.iterdir() if pattern.fullmatch(p.name))


def _fsync(path: str | os.PathLike) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
