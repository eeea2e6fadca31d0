"""What every training run here shares: the loop, the resume state and stop requests.

A :class:`TrainingRun` counts its work in units (SPOT-Q: environment actions; TransporterNet:
optimiser steps). :meth:`TrainingRun.loop` does one unit at a time until ``units_total()``,
writes the resume state every ``checkpoint_every_s`` seconds of wall time, and stops cleanly,
with the state saved, when ``stop()`` says so (a signal, see :func:`stop_on_signals`). Resume
states are whole-file atomic (``ssr.core.checkpoints.atomic_torch_save``: each writer has its
own temporary file, so two writers of one path never remove each other's).
"""
from __future__ import annotations

import signal
import sys
import time
from abc import ABC, abstractmethod
from contextlib import contextmanager
from pathlib import Path
from typing import Callable, Iterator

from ssr.core.checkpoints import atomic_torch_save


class ResumeError(RuntimeError):
    """A resume file that cannot be continued (unreadable, another run, another config)."""


def save_state(path: Path, state: dict) -> None:
    """``torch.save(state)`` to ``path`` atomically (``atomic_torch_save``)."""
    atomic_torch_save(path, state)


def load_state(path: Path) -> dict:
    """The state saved at ``path`` (tensors and plain data only); ResumeError in one line when unreadable."""
    import torch

    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # corrupt zip / pickle: torch raises several types
        raise ResumeError(f"resume file {path} is unreadable ({type(e).__name__}: {e}); "
                          "delete it to train from scratch") from e


@contextmanager
def stop_on_signals(note: str = "saving the resume state after this step") -> Iterator[Callable[[], bool]]:
    """Within the block, SIGINT and SIGTERM set a flag instead of raising; yields ``stop()``."""
    flag = {"stop": False}

    def on_signal(signum, _frame):
        flag["stop"] = True
        print(f"\nsignal {signum}: {note}", file=sys.stderr)

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield lambda: flag["stop"]
    finally:
        for s, h in old.items():
            signal.signal(s, h)


RESUME_FILE = "resume.pt"   # a run's resume state, in its run_dir


class TrainingRun(ABC):
    """A resumable training run: subclasses say what one unit of work is and what their state is."""

    run_dir: Path
    checkpoint_every_s: float

    @property
    def resume_path(self) -> Path:
        return Path(self.run_dir) / RESUME_FILE

    @abstractmethod
    def units_done(self) -> int: ...

    @abstractmethod
    def units_total(self) -> int: ...

    @abstractmethod
    def train_step(self) -> None:
        """Do one unit of work (one action, one optimiser step)."""

    @abstractmethod
    def save_resume(self) -> None:
        """Write the resume state (through :func:`save_state`)."""

    def after_step(self) -> None:
        """Per-unit bookkeeping after the progress bar moved (validation, the bar's postfix)."""

    def loop(self, bar, stop: Callable[[], bool] = lambda: False) -> bool:
        """Train to ``units_total()``; True when there, False when ``stop()`` ended it early.
        The resume state is saved every ``checkpoint_every_s``; the caller saves it once more after
        the loop, either way (a finished run has more to record first). Not on an exception: the
        state may be mid-step, and the last periodic one stands."""
        last_save = time.monotonic()
        while self.units_done() < self.units_total():
            if stop():
                return False
            self.train_step()
            bar.update(1)
            self.after_step()
            if time.monotonic() - last_save >= self.checkpoint_every_s:
                self.save_resume()
                last_save = time.monotonic()
        return True
