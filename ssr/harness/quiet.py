"""Two pybullet quirks a sweep has to handle: its C-level chatter, and Ctrl-C while it connects.

pybullet prints ``pybullet build time: ...`` on import (to fd 2) and ``argv[0]=`` on every connect
(to fd 1, through C stdio), beside tqdm's bars. :func:`pybullet_quiet` points fds 1 and 2 at
temporary files for the duration of a block, flushes C stdio, then writes back everything except
those lines, so real warnings and errors still reach the terminal (after the block).

A KeyboardInterrupt that lands inside ``BulletClient.__init__`` leaves an object without
``_client``, whose ``__del__`` prints a traceback at exit. :func:`sigint_deferred` holds Ctrl-C
back until the block (the connect) is done, then raises it.
"""
from __future__ import annotations

import contextlib
import ctypes
import os
import re
import signal
import sys
import tempfile
import threading
from typing import Iterator

NOISE = re.compile(rb"^(pybullet build time: .*|argv\[0\]=.*)\r?\n?$")
try:
    _LIBC = ctypes.CDLL(None)
except OSError:  # pragma: no cover - no C library to flush
    _LIBC = None


def _flush() -> None:
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    if _LIBC is not None:
        _LIBC.fflush(None)


@contextlib.contextmanager
def pybullet_quiet() -> Iterator[None]:
    _flush()
    saved: dict[int, int] = {}
    for fd in (1, 2):
        with contextlib.suppress(OSError):  # a closed fd has nothing to protect
            saved[fd] = os.dup(fd)
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        tmp = {1: out, 2: err}
        for fd in saved:
            os.dup2(tmp[fd].fileno(), fd)
        try:
            yield
        finally:
            _flush()
            for fd, copy in saved.items():
                os.dup2(copy, fd)
                os.close(copy)
                tmp[fd].seek(0)
                kept = [line for line in tmp[fd].read().splitlines(keepends=True) if not NOISE.match(line)]
                if kept:
                    os.write(fd, b"".join(kept))


@contextlib.contextmanager
def sigint_deferred() -> Iterator[None]:
    """Hold SIGINT back for the block (main thread only); a Ctrl-C during it is raised at its end."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    got: list[int] = []
    try:
        old = signal.signal(signal.SIGINT, lambda signum, frame: got.append(signum))
    except ValueError:  # pragma: no cover - no signals here (e.g. some embedded interpreters)
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)
        if got and old is not signal.SIG_IGN:
            if callable(old):
                old(signal.SIGINT, None)
            else:
                raise KeyboardInterrupt
