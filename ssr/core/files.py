"""Atomic file writes for outputs that readers may open at any time (tables, figures): a
temporary name unique to the writer beside the target (``mkstemp``: created exclusively, never
through a symlink), written, fsynced and renamed over the target, so a reader sees the old file
or the new one, never half of one, and two writers never share a temporary. The file gets the
mode a plain ``open()`` would give it (0o666 less the umask), not ``mkstemp``'s owner-only 0o600:
tables and sidecars are for colleagues to read."""
from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import Iterator


def _umask() -> int:
    mask = os.umask(0o022)   # the only portable way to read it is to set it and put it back
    os.umask(mask)
    return mask


NEW_FILE_MODE = 0o666 & ~_umask()   # read once, at import (single-threaded), never changed after


@contextlib.contextmanager
def replacing(path: str | os.PathLike) -> Iterator[Path]:
    """A temporary path to write (by any library: ``fig.savefig(tmp)``); renamed over ``path``
    when the block ends without an error, removed otherwise. The temporary keeps ``path``'s
    suffix, so writers that pick the format from it (matplotlib) still do."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=f".tmp{path.suffix}")
    try:
        os.fchmod(fd, NEW_FILE_MODE)   # mkstemp's owner-only 0o600 would survive the rename
    finally:
        os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_text(path: str | os.PathLike, text: str) -> Path:
    """``path.write_text(text)`` (UTF-8), atomically (:func:`replacing`)."""
    with replacing(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)
