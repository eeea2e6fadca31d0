"""Per-trial claims and the sweep folder's lock, so that several sweeps can share one ``out=``;
the same claims keep two training runs from writing one checkpoint (:func:`exclusive`).

A claim is the file ``trial_NNN.mcap.claim`` beside the record, created with
``O_CREAT | O_EXCL | O_NOFOLLOW`` (so exactly one process gets it, and a planted symlink is never
followed). It holds JSON: ``pid``, ``host``, ``boot_id`` (``/proc/sys/kernel/random/boot_id``),
``start`` (the process start time in clock ticks from ``/proc/<pid>/stat``, against pid reuse),
``token`` and ``time``. While held, a daemon thread touches it every :data:`HEARTBEAT_S`.

A claim is *stale*, and may be taken over, when its holder is known to be gone:

- same host and boot: the pid no longer exists, or now belongs to a younger process;
- another host (a shared file system): no heartbeat for ``stale_s`` seconds (default
  :data:`STALE_S`);
- unreadable (the holder died between creating and writing it) and older than 60 s.

Taking over happens under the folder lock (``fcntl.flock`` on ``OUT/.lock``): re-check, unlink,
then the same exclusive create, so two processes never both take one stale claim. The folder
lock also serialises the index writes (``ssr.harness.runs``).
"""
from __future__ import annotations

import contextlib
import fcntl
import json
import os
import socket
import threading
import time
import uuid
from pathlib import Path
from typing import Iterator

HEARTBEAT_S = 30.0
STALE_S = 600.0
_UNREADABLE_GRACE_S = 60.0
SUFFIX = ".claim"


def _boot_id() -> str:
    try:
        return Path("/proc/sys/kernel/random/boot_id").read_text().strip()
    except OSError:
        return ""


def _start_ticks(pid: int) -> int | None:
    """Start time of ``pid`` in clock ticks since boot, or None (no /proc, or no such process)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return int(stat[stat.rindex(")") + 2:].split()[19])  # field 22; the name may hold spaces


def _me() -> dict:
    pid = os.getpid()
    return {"pid": pid, "host": socket.gethostname(), "boot_id": _boot_id(), "start": _start_ticks(pid),
            "token": uuid.uuid4().hex, "time": time.time()}


@contextlib.contextmanager
def folder_lock(out: str | os.PathLike) -> Iterator[None]:
    """Exclusive ``flock`` on ``OUT/.lock`` (created if needed, never through a symlink: a planted
    one is JobFailed, one line)."""
    lock = Path(out) / ".lock"
    try:
        fd = os.open(lock, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644)
    except OSError as e:
        from ssr.harness.sweeper import JobFailed

        if lock.is_symlink():
            raise JobFailed(f"{lock} is a symlink; refusing to follow it: remove it and resume") from None
        raise JobFailed(f"cannot open {lock} ({e.strerror or e}); give an out= you can write") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # releases the lock


def read_claim(path: Path) -> dict | None:
    """The claim's JSON, or None when it is empty, unreadable or not JSON."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW)
    except OSError:
        return None
    try:
        with os.fdopen(fd, "rb") as f:
            info = json.loads(f.read(4096) or b"null")
    except (OSError, ValueError):
        return None
    return info if isinstance(info, dict) else None


def holder_gone(info: dict | None, age_s: float, stale_s: float = STALE_S) -> bool:
    """True when the process that wrote ``info`` is known to be gone (module docstring)."""
    if info is None:
        return age_s > _UNREADABLE_GRACE_S
    me = _me()
    if info.get("host") == me["host"] and info.get("boot_id") == me["boot_id"] and me["boot_id"]:
        pid = info.get("pid")
        if not isinstance(pid, int) or pid <= 0:
            return True
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return True
        except PermissionError:
            pass  # alive, another user's
        start = _start_ticks(pid)
        return start is not None and info.get("start") is not None and start != info["start"]
    return age_s > stale_s


class Claim:
    """A held claim; :meth:`release` (or leaving the ``with`` block) removes it if still ours."""

    def __init__(self, path: Path, info: dict):
        self.path, self.info = path, info
        self._stop = threading.Event()
        self._beat = threading.Thread(target=self._heartbeat, name=f"claim {path.name}", daemon=True)
        self._beat.start()

    def _heartbeat(self) -> None:
        while not self._stop.wait(HEARTBEAT_S):
            with contextlib.suppress(OSError):
                os.utime(self.path, follow_symlinks=False)

    def release(self) -> None:
        self._stop.set()
        current = read_claim(self.path)
        if current is not None and current.get("token") == self.info["token"]:
            with contextlib.suppress(FileNotFoundError):
                self.path.unlink()

    def __enter__(self) -> "Claim":
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def _create(path: Path) -> Claim | None:
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o644)
    except FileExistsError:
        return None
    try:
        info = _me()
        with os.fdopen(fd, "w") as f:
            json.dump(info, f)
        return Claim(path, info)
    except BaseException:   # a Ctrl-C (or any error) before the caller holds the claim: leave none behind
        path.unlink(missing_ok=True)
        raise


def claim_path(record: str | os.PathLike) -> Path:
    record = Path(record)
    return record.with_name(record.name + SUFFIX)


def try_claim(record: str | os.PathLike, out: str | os.PathLike, stale_s: float = STALE_S) -> Claim | None:
    """Claim the trial whose record is ``record`` (in the sweep folder ``out``); None when another
    live process holds it. A stale claim is taken over (module docstring)."""
    path = claim_path(record)
    path.parent.mkdir(parents=True, exist_ok=True)
    got = _create(path)
    if got is not None:
        return got
    with folder_lock(out):
        try:
            age = time.time() - path.lstat().st_mtime
        except FileNotFoundError:
            return _create(path)
        if path.is_symlink() or not holder_gone(read_claim(path), age, stale_s):
            return None if not path.is_symlink() else _replace_symlink(path)
        path.unlink()
        return _create(path)


def _replace_symlink(path: Path) -> Claim | None:
    """A symlink planted at a claim's name is removed (unlinking never touches its target)."""
    path.unlink()
    return _create(path)


def clear_if_stale(record: str | os.PathLike, out: str | os.PathLike, stale_s: float = STALE_S) -> bool:
    """Remove the claim of ``record`` if its holder is gone (e.g. killed after the record was
    complete); True when one was removed."""
    path = claim_path(record)
    if not os.path.lexists(path):
        return False
    with folder_lock(out):
        try:
            age = time.time() - path.lstat().st_mtime
        except FileNotFoundError:
            return False
        if path.is_symlink() or holder_gone(read_claim(path), age, stale_s):
            path.unlink()
            return True
    return False


def holder(record: str | os.PathLike) -> str:
    """Who holds the claim of ``record``, for messages: ``pid 123 on host``."""
    info = read_claim(claim_path(record)) or {}
    return f"pid {info.get('pid', '?')} on {info.get('host', '?')}"


@contextlib.contextmanager
def exclusive(product: str | os.PathLike, what: str) -> Iterator[None]:
    """Hold the claim of ``product`` (a file one training run writes: its checkpoint) for a
    ``with`` block, as the sweep claims trials; a stale claim of a dead run is taken over. Two runs
    that would write one file (issue 23, RACE/PC): the second raises JobFailed (one line)."""
    from ssr.harness.sweeper import JobFailed

    product = Path(product)
    claim = try_claim(product, product.parent)
    if claim is None:
        raise JobFailed(f"{what}: another run ({holder(product)}) is writing {product}; let it finish, "
                        "or stop it and run again")
    with claim:
        yield
