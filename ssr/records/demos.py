"""The demo dataset: a task's demonstrations as trial records, checked on load.

A demo is 3 grasp-place pairs from a clean start (progress 1), each pair advancing progress by
exactly one, stored as the observation before every action, the action, and the progress
before and after it. Files use the trial record format (``ssr.records``), one per demo, at
``demos/<profile>/<task>/demo_<i>.mcap``, each with a JSON sidecar ``demo_<i>.json`` (``sha256``,
``task``, ``profile``, ``seed``, ``variant``, ``source``, ``size_bytes``). Loading checks a demo like a
checkpoint: the file's sha256 against its sidecar, and the task (sidecar and record metadata)
against the task asked for; a missing, corrupt, replaced or other-task demo is refused in one
line naming the file and the command that makes it again. Recording them is ``python -m ssr.demos``.

A named demo set (``demo_set_root``: ``demos/sets/<name>/``, laid out as ``demos/``) holds other
demos of the same tasks, e.g. with human-like click noise (``ssr.world.demonstrator.ClickNoise``).
Its sidecars add ``set``, ``sigma_mm``, ``sigma_deg``, ``noise_seed`` and ``redos`` (demo seeds of
the task that gave no clean demo), and a noisy demo's record metadata says its noise. A set's
records log the step as their time (not the wall clock), so a set is remade byte for byte.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ssr.core.config import Profile, check_task
from ssr.core.provenance import REPO
from ssr.core.types import Action

DEMO_DIR = REPO / "demos"
PAIRS = 3


class DemoError(ValueError):
    """A demo set cannot serve a request (e.g. it has no step at the needed progress)."""


@dataclass
class DemoStep:
    """color (px,px,3) uint8, depth (px,px,3) float32 metres [d_t, d_t-1, d_t-2]."""

    color: np.ndarray
    depth: np.ndarray
    action: Action
    progress_before: int
    progress_after: int


@dataclass
class Demo:
    task: str
    seed: int
    variant: str
    steps: list[DemoStep] = field(default_factory=list)
    source: str = "scripted"
    sha256: str | None = None   # of the file it was loaded from (None: not from a file)
    noise: dict | None = None   # click noise of a noisy scripted demo (ClickNoise.describe + offsets); None: none

    def step_at(self, progress: int, primitive: str) -> DemoStep:
        """The step taken at ``progress`` with ``primitive``; DemoError names what is missing."""
        for s in self.steps:
            if s.progress_before == progress and s.action.primitive == primitive:
                return s
        have = sorted({s.progress_before for s in self.steps if s.action.primitive == primitive})
        raise DemoError(f"demo of {self.task} (seed {self.seed}) has no {primitive} step at progress {progress}; "
                        f"its {primitive} steps cover progress {have}")

    @property
    def annotated_actions(self) -> int:
        return len(self.steps)


def depth_stack(heights: list[np.ndarray], k: int) -> np.ndarray:
    """(px,px,3) [h_k, h_k-1, h_k-2] with the first frames repeated, as the world does."""
    return np.stack([heights[max(0, k - j)] for j in range(3)], axis=-1).astype(np.float32)


# ------------------------------------------------------------------------------ files
def demo_set_root(demo_set: str | None, root: Path = DEMO_DIR) -> Path:
    """Where a named demo set lives (``demos/sets/<name>/``, laid out as ``demos/`` itself); None:
    the default demos."""
    if demo_set is None:
        return Path(root)
    if not demo_set or "/" in demo_set or demo_set.startswith("."):
        raise DemoError(f"demo_set={demo_set!r}: a set name is one plain folder name, e.g. noise-5mm")
    return Path(root) / "sets" / demo_set


def demo_path(task: str, profile_name: str, i: int, root: Path = DEMO_DIR) -> Path:
    return Path(root) / profile_name / task / f"demo_{i}.mcap"


def sidecar_path(path: str | Path) -> Path:
    return Path(path).with_suffix(".json")


def make_command(task: str, profile_name: str, n: int | None = None, demo_set: str | None = None,
                 sigma_mm: float = 0.0, sigma_deg: float = 0.0, redo: str = "scene") -> str:
    """The command that (re)makes a task's scripted demos (of the set ``demo_set``, with its noise
    and, when it is not the default ``scene``, its redo rule)."""
    noise = "".join(f" {key}={value:g}" for key, value in (("demo_noise_mm", sigma_mm), ("demo_noise_deg", sigma_deg))
                    if value)
    rule = f" redo={redo}" if noise and redo != "scene" else ""
    return (f"python -m ssr.demos task={task}" + (f" n={n}" if n is not None else "") + f" profile={profile_name}"
            + noise + (f" set={demo_set}" if demo_set is not None else "") + rule)


def set_name(root: str | Path) -> str | None:
    """The set a demo root holds (the inverse of :func:`demo_set_root`); None: not a set's root."""
    root = Path(root)
    return root.name if root.parent.name == "sets" else None


def remake_command(task: str, profile_name: str, n: int | None, root: str | Path) -> str:
    """:func:`make_command` for the demos under ``root``; for a set, with the noise any of the set's
    sidecars records (the task's own first), else a note to add it, and the redo rule it names (a
    noisy set's sidecar without one was made by the first rule, ``redo=seed``)."""
    name = set_name(root)
    if name is None:
        return make_command(task, profile_name, n)
    sides = sorted(Path(root).glob(f"{profile_name}/{task}/demo_*.json")) + sorted(
        Path(root).glob(f"{profile_name}/*/demo_*.json"))
    for side in sides:
        try:
            meta = json.loads(side.read_text())
            noise = {k: float(meta[k]) for k in ("sigma_mm", "sigma_deg")}
            redo = str(meta.get("redo", "seed"))
        except (OSError, ValueError, TypeError, KeyError):
            continue
        return make_command(task, profile_name, n, name, **noise, redo=redo)
    return make_command(task, profile_name, n, name) + " (add the demo_noise_mm= and demo_noise_deg= it was made with)"


def _write_sidecar(demo: Demo, path: Path, profile_name: str, extra: dict | None = None) -> dict:
    from ssr.core.provenance import sha256_file

    meta = {"sha256": sha256_file(path), "task": demo.task, "profile": profile_name, "seed": int(demo.seed),
            "variant": demo.variant, "source": demo.source, "size_bytes": path.stat().st_size, **(extra or {})}
    tmp = sidecar_path(path).with_suffix(".json.tmp")
    tmp.write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
    os.replace(tmp, sidecar_path(path))
    return meta


def save_demo(demo: Demo, path: Path, profile: Profile, sidecar_extra: dict | None = None,
              step_clock: bool = False) -> Path:
    """Write ``demo`` as a record at ``path`` and its sidecar beside it (plus ``sidecar_extra``: a
    set's keys). ``step_clock``: log times from the step, not the wall clock (a set's demos, so
    that they are reproducible byte for byte); off, a demo writes the record it always did."""
    from ssr.records import TrialWriter

    progress_seq = [s.progress_after for s in demo.steps]
    trial = {"kind": "demo", "method": "demonstrator", "task": demo.task, "seed": demo.seed,
             "variant": demo.variant, "source": demo.source, "profile": profile.name}
    if demo.noise is not None:
        trial["noise"] = demo.noise
    meta = {"trial": trial, "config": {"world": vars(profile.world)}}
    with TrialWriter(path, meta, step_clock=step_clock) as w:
        for k, s in enumerate(demo.steps):
            w.log_observation(k, s.color, s.depth[..., 0])
            w.log_step(k, {"action": s.action.to_dict(), "primitive": s.action.primitive,
                           "progress_before": s.progress_before, "progress_after": s.progress_after})
        final = getattr(demo, "final", None)
        if final is not None:
            w.log_observation(len(demo.steps), final.color, final.depth[..., 0])
        w.log_summary({"method": "demonstrator", "fold": demo.task, "task": demo.task, "env": "sim", "trial": 0,
                       "seed": demo.seed, "success": progress_seq[-1] >= 4, "n_actions": len(demo.steps),
                       "ideal_actions": len(demo.steps), "max_progress": max(progress_seq),
                       "progress_seq": progress_seq, "had_reversal": False, "train_steps": 0,
                       "annotated_actions": len(demo.steps), "variant": demo.variant})
    _write_sidecar(demo, Path(path), profile.name, sidecar_extra)
    return path


def load_demo(path: str | Path, task: str | None = None, make_cmd: str | None = None,
              profile_name: str | None = None) -> Demo:
    """Read one demo file, checked against its sidecar (sha256, and ``task`` / ``profile_name``
    when given).

    Raises DemoError in one line naming the file and ``make_cmd`` (the command that makes it
    again) when the file or its sidecar is missing, corrupt, replaced, or of another task."""
    from ssr.core.provenance import sha256_file
    from ssr.records import RecordError, read_trial

    path = Path(path)
    again = f"; make it again with: {make_cmd}" if make_cmd else ""
    side = sidecar_path(path)
    try:
        meta = json.loads(side.read_text())
        if not isinstance(meta, dict):
            raise ValueError("not a JSON object")
    except FileNotFoundError:
        raise DemoError(f"demo {path} has no sidecar {side.name} (its sha256 and task){again}") from None
    except (OSError, ValueError) as e:
        raise DemoError(f"demo sidecar {side} is unreadable ({e}){again}") from None
    actual = sha256_file(path)
    if meta.get("sha256") != actual:
        raise DemoError(f"demo {path} has sha256 {actual[:12]}... "
                        f"but its sidecar says {str(meta.get('sha256'))[:12]}...: "
                        f"the file is corrupt or was replaced{again}")
    if task is not None and meta.get("task") != task:
        raise DemoError(f"demo {path} is a demo of {meta.get('task')!r} (its sidecar says so), not of {task!r}{again}")
    if profile_name is not None and meta.get("profile") != profile_name:
        raise DemoError(f"demo {path} was made for profile {meta.get('profile')!r}, not {profile_name!r}{again}")
    try:
        rec = read_trial(path)
    except RecordError as e:
        raise DemoError(f"demo {path} is unreadable ({str(e).split(': ', 1)[-1].split(';')[0]}){again}") from None
    trial = rec.metadata.get("trial", {})
    if trial.get("kind") != "demo":
        raise DemoError(f"{path} is not a demo record (metadata kind={trial.get('kind')!r}){again}")
    if trial.get("task") != meta.get("task"):
        raise DemoError(f"demo {path} records task {trial.get('task')!r} "
                        f"but its sidecar says {meta.get('task')!r}{again}")
    colors, heights = rec.images["/live/color"], rec.images["/live/depth"]
    hs = [heights[k] for k in sorted(heights)]
    demo = Demo(trial["task"], int(trial["seed"]), trial.get("variant", "default"),
                source=trial.get("source", "scripted"), sha256=actual, noise=trial.get("noise"))
    for k, st in enumerate(rec.steps):
        a = st["action"]
        demo.steps.append(DemoStep(colors[k], depth_stack(hs, k), Action(a["primitive"], a["rot"], a["row"], a["col"]),
                                   int(st["progress_before"]), int(st["progress_after"])))
    return demo


def load_demos(task: str, profile_name: str, n: int, root: Path = DEMO_DIR, px: int | None = None) -> list[Demo]:
    """The first n demos of ``task`` under ``root`` (the default demos, or a set's
    :func:`demo_set_root`); a missing file names the command that makes it (that set's). ``px``: the
    heightmap side the run uses (a profile that overrides heightmap_px cannot act from demos
    recorded at another)."""
    check_task(task)
    out = []
    cmd = remake_command(task, profile_name, n, root)
    for i in range(n):
        path = demo_path(task, profile_name, i, root)
        if not path.exists():
            raise DemoError(f"demo {path} not found; create it with: {cmd}")
        demo = load_demo(path, task, cmd, profile_name)
        have = demo.steps[0].depth.shape[0] if demo.steps else px
        if px is not None and have != px:
            raise DemoError(f"demo {path} was recorded at {have} px, but the run's heightmap_px is {px}; "
                            f"record demos at that size (set heightmap_px in a profile, then: {cmd})")
        out.append(demo)
    return out


