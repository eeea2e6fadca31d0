"""Optional per-trial outputs of a sweep, implemented in other modules and imported only on demand.

- ``video=first:N`` (or ``video=all``): after a trial of the first N of a job's range, write
  ``trial_NNN.mp4`` beside ``trial_NNN.mcap`` with ``ssr.viz.video.write_trial_video(mcap, mp4)``;
  a complete trial whose mp4 is missing gets it on the next resume.
- ``view=live``: after every trial, ``ssr.viz.rerun.stream_trial(mcap)`` logs the record to a spawned
  Rerun viewer.

:func:`parse_video` and :func:`parse_view` check the syntax; :func:`check_available` says in one
line which module is missing before anything runs.
"""
from __future__ import annotations

import importlib
import re
from pathlib import Path
from typing import Callable

_VIDEO = re.compile(r"^(first:(?P<n>[0-9]+)|all)$")
VIDEO_HOOK = ("ssr.viz.video", "write_trial_video")
VIEW_HOOK = ("ssr.viz.rerun", "stream_trial")


class HookError(ValueError):
    """A video/view option that is malformed or whose module is not available."""


def parse_video(spec: str | None) -> int | None:
    """None -> None (no videos); ``first:N`` -> N (N >= 1); ``all`` -> a number above any trial count."""
    if spec is None:
        return None
    m = _VIDEO.match(str(spec))
    if not m or (m.group("n") is not None and int(m.group("n")) < 1):
        raise HookError(f"video={spec!r}: expected video=first:N (N >= 1, e.g. first:3) or video=all")
    return int(m.group("n")) if m.group("n") else 1 << 30


def parse_view(spec: str | None) -> bool:
    if spec is None:
        return False
    if spec != "live":
        raise HookError(f"view={spec!r}: the only view is view=live (stream each trial to a Rerun viewer)")
    return True


def _hook(module: str, name: str, option: str) -> Callable[..., None]:
    fn = getattr(importlib.import_module(module), name, None)  # imported late: the harness needs no viewer
    if not callable(fn):
        raise HookError(f"{option} needs {module}.{name}, which this checkout's {module} lacks; "
                        f"run without {option.split('=')[0]}= or update the code")
    return fn


def check_available(video: str | None, view: str | None) -> None:
    """Raise HookError when a requested hook's module or function is missing."""
    if parse_video(video) is not None:
        _hook(*VIDEO_HOOK, f"video={video}")
    if parse_view(view):
        _hook(*VIEW_HOOK, f"view={view}")


def video_path(mcap: Path) -> Path:
    return mcap.with_suffix(".mp4")


def write_video(mcap: Path, spec: str) -> Path:
    out = video_path(mcap)
    _hook(*VIDEO_HOOK, f"video={spec}")(mcap, out)
    return out


def stream(mcap: Path) -> None:
    """Stream one finished record to the live viewer; a viewer that cannot start is HookError
    (one line: the job fails, its records are kept)."""
    try:
        _hook(*VIEW_HOOK, "view=live")(mcap)
    except HookError:
        raise
    except Exception as e:   # the viewer's own error (ssr.viz.rerun.ViewError: no viewer, no display)
        if type(e).__name__ != "ViewError":
            raise
        raise HookError(f"view=live: {e}") from None
