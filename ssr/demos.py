"""Demonstrations of a task: record (scripted or by clicking), save as MCAP, load.

A demo is 3 grasp-place pairs from a clean start (progress 1), each pair advancing progress by
exactly one, stored as the observation before every action, the action, and the progress
before and after it. Files use the trial record format (``ssr.record``), one per demo, at
``demos/<profile>/<task>/demo_<i>.mcap``, each with a JSON sidecar ``demo_<i>.json`` (``sha256``,
``task``, ``profile``, ``seed``, ``variant``, ``source``, ``size_bytes``). Loading checks a demo like a
checkpoint: the file's sha256 against its sidecar, and the task (sidecar and record metadata)
against the task asked for; a missing, corrupt, replaced or other-task demo is refused in one
line naming the file and the command that makes it again.

    python -m ssr.demos task=all n=2 [profile=cpu]     # scripted demonstrator
    python -m ssr.demos record task=row [profile=cpu]  # click on the heightmap (matplotlib)
"""
from __future__ import annotations

import json
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np

from ssr.config import TASKS, Profile, check_task, load_profile
from ssr.types import Action
from ssr.world.geometry import PRIMITIVES

REPO = Path(__file__).resolve().parent.parent
DEMO_DIR = REPO / "demos"
PAIRS = 3
MAX_SEED_TRIES = 40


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
    sha256: Optional[str] = None   # of the file it was loaded from (None: not from a file)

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


def expected_progress(task: str, k: int, primitive: str) -> int:
    """Progress after action k (0-based) of a clean demo: unstack rises on grasps, others on places."""
    pair = k // 2
    if task == "unstack":
        return min(4, pair + 2)
    return pair + 2 if primitive == "place" else pair + 1


def depth_stack(heights: list[np.ndarray], k: int) -> np.ndarray:
    """(px,px,3) [h_k, h_k-1, h_k-2] with the first frames repeated, as the world does."""
    return np.stack([heights[max(0, k - j)] for j in range(3)], axis=-1).astype(np.float32)


# ------------------------------------------------------------------------------ recording
def record_scripted(task: str, profile: Profile, seed: int, variant: str) -> Demo | None:
    """Run the oracle for 3 pairs from ``seed``; None unless every pair advanced progress by one."""
    from ssr.world.demonstrator import Oracle
    from ssr.world.env import BlockWorld

    with BlockWorld(task, profile) as world:
        obs = world.reset(seed, clean=True)  # the original filters demo scenes only
        oracle = Oracle(world, variant, seed)
        demo = Demo(task, seed, variant)
        for k in range(2 * PAIRS):
            action = oracle.act(obs)
            if action.primitive != PRIMITIVES[k % 2]:  # a grasp failed: not a clean demo
                return None
            before = world.progress
            res = world.step(action)
            if res.end_reason not in (None, "success") or res.progress != expected_progress(task, k, action.primitive):
                return None
            demo.steps.append(DemoStep(obs.color, obs.depth, action, before, res.progress))
            obs = res.obs
        demo.final = obs
    return demo


def scripted_demos(task: str, profile: Profile, n: int) -> list[Demo]:
    """n clean, varied demos of ``task`` from the demo seed range (disjoint from test seeds)."""
    from ssr.world.demonstrator import VARIANTS

    variants = VARIANTS[task]
    base = profile.eval.demo_seed_base + 1000 * TASKS.index(task)
    demos: list[Demo] = []
    seed = base
    while len(demos) < n:
        if seed - base >= MAX_SEED_TRIES * n:
            raise DemoError(f"the demonstrator produced only {len(demos)} clean demos of {task} in {seed - base} seeds")
        demo = record_scripted(task, profile, seed, variants[len(demos) % len(variants)])
        if demo is not None:
            demos.append(demo)
        seed += 1
    return demos


# ------------------------------------------------------------------------------ files
def demo_path(task: str, profile_name: str, i: int, root: Path = DEMO_DIR) -> Path:
    return Path(root) / profile_name / task / f"demo_{i}.mcap"


def sidecar_path(path: str | Path) -> Path:
    return Path(path).with_suffix(".json")


def make_command(task: str, profile_name: str, n: Optional[int] = None) -> str:
    """The command that (re)makes a task's scripted demos."""
    return f"python -m ssr.demos task={task}" + (f" n={n}" if n is not None else "") + f" profile={profile_name}"


def _write_sidecar(demo: Demo, path: Path, profile_name: str) -> dict:
    from ssr.provenance import sha256_file

    meta = {"sha256": sha256_file(path), "task": demo.task, "profile": profile_name, "seed": int(demo.seed),
            "variant": demo.variant, "source": demo.source, "size_bytes": path.stat().st_size}
    tmp = sidecar_path(path).with_suffix(".json.tmp")
    tmp.write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
    os.replace(tmp, sidecar_path(path))
    return meta


def save_demo(demo: Demo, path: Path, profile: Profile) -> Path:
    from ssr.record import TrialWriter

    progress_seq = [s.progress_after for s in demo.steps]
    meta = {"trial": {"kind": "demo", "method": "demonstrator", "task": demo.task, "seed": demo.seed,
                      "variant": demo.variant, "source": demo.source, "profile": profile.name},
            "config": {"world": vars(profile.world)}}
    with TrialWriter(path, meta) as w:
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
    _write_sidecar(demo, Path(path), profile.name)
    return path


def load_demo(path: str | Path, task: Optional[str] = None, make_cmd: Optional[str] = None,
              profile_name: Optional[str] = None) -> Demo:
    """Read one demo file, checked against its sidecar (sha256, and ``task`` / ``profile_name``
    when given).

    Raises DemoError in one line naming the file and ``make_cmd`` (the command that makes it
    again) when the file or its sidecar is missing, corrupt, replaced, or of another task."""
    from ssr.provenance import sha256_file
    from ssr.record import RecordError, read_trial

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
        raise DemoError(f"demo {path} has sha256 {actual[:12]}... but its sidecar says {str(meta.get('sha256'))[:12]}...: "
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
        raise DemoError(f"demo {path} records task {trial.get('task')!r} but its sidecar says {meta.get('task')!r}{again}")
    colors, heights = rec.images["/live/color"], rec.images["/live/depth"]
    hs = [heights[k] for k in sorted(heights)]
    demo = Demo(trial["task"], int(trial["seed"]), trial.get("variant", "default"), source=trial.get("source", "scripted"),
                sha256=actual)
    for k, st in enumerate(rec.steps):
        a = st["action"]
        demo.steps.append(DemoStep(colors[k], depth_stack(hs, k), Action(a["primitive"], a["rot"], a["row"], a["col"]),
                                   int(st["progress_before"]), int(st["progress_after"])))
    return demo


def load_demos(task: str, profile_name: str, n: int, root: Path = DEMO_DIR) -> list[Demo]:
    """The first n demos of ``task``; a missing file names the command that makes it."""
    check_task(task)
    out = []
    for i in range(n):
        path = demo_path(task, profile_name, i, root)
        if not path.exists():
            raise DemoError(f"demo {path} not found; create it with: {make_command(task, profile_name, n)}")
        out.append(load_demo(path, task, make_command(task, profile_name, n), profile_name))
    return out


# ------------------------------------------------------------------------------ clicking
class ClickRecorder:
    """Record a demo by clicking actions on the colour heightmap, as in the paper.

    Each click executes one primitive at the clicked pixel with the current rotation (keys
    0-9 pick the rotation index, as a fraction of the profile's R), alternating grasp and place
    as the world dictates. ``click(row, col)`` is the headless entry point the GUI calls.
    """

    def __init__(self, task: str, profile: Profile, seed: int):
        from ssr.world.env import BlockWorld

        self.world = BlockWorld(task, profile)
        self.obs = self.world.reset(seed, clean=True)  # demo scenes start clean (touch.py)
        self.demo = Demo(task, seed, "clicked", source="clicked")
        self.rot = 0
        self.done = False

    def set_rotation(self, rot: int) -> None:
        Action("grasp", rot, 0, 0).validate(self.world.n_rot, self.world.px)
        self.rot = rot

    def click(self, row: int, col: int):
        """Execute the next primitive at (row, col); returns the StepResult."""
        if self.done:
            raise DemoError("the demo is complete; save it or start a new one")
        action = Action(self.obs.primitive, self.rot, int(row), int(col)).validate(self.world.n_rot, self.world.px)
        before = self.world.progress
        res = self.world.step(action)
        self.demo.steps.append(DemoStep(self.obs.color, self.obs.depth, action, before, res.progress))
        self.obs = res.obs
        self.done = len(self.demo.steps) >= 2 * PAIRS
        if self.done:
            self.demo.final = self.obs
        return res

    def run_gui(self) -> Demo:  # pragma: no cover - needs a display
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots()
        im = ax.imshow(self.obs.color, origin="lower")

        def redraw():
            im.set_data(self.obs.color)
            ax.set_title(f"{self.world.task}: {self.obs.primitive} next, rot {self.rot}, progress {self.obs.progress}")
            fig.canvas.draw_idle()

        def on_click(ev):
            if ev.inaxes is ax and ev.xdata is not None and not self.done:
                self.click(int(round(ev.ydata)), int(round(ev.xdata)))
                redraw()
                if self.done:
                    plt.close(fig)

        def on_key(ev):
            if ev.key and ev.key.isdigit() and int(ev.key) < self.world.n_rot:
                self.rot = int(ev.key)
                redraw()

        fig.canvas.mpl_connect("button_press_event", on_click)
        fig.canvas.mpl_connect("key_press_event", on_key)
        redraw()
        plt.show()
        return self.demo


# ------------------------------------------------------------------------------ CLI
def _parse(argv: list[str]) -> tuple[list[str], dict[str, str]]:
    pos, kw = [], {}
    for a in argv:
        if "=" in a:
            k, v = a.split("=", 1)
            kw[k] = v
        else:
            pos.append(a)
    unknown = set(kw) - {"task", "n", "profile", "seed", "out"}
    if unknown:
        raise SystemExit(f"error: unknown option(s) {sorted(unknown)}; valid: task=, n=, profile=, seed=, out=")
    return pos, kw


def _int(kw: dict[str, str], key: str, default: int, lo: int) -> int:
    try:
        value = int(kw.get(key, default))
    except ValueError:
        raise SystemExit(f"error: {key}={kw[key]!r} is not an integer") from None
    if value < lo:
        raise SystemExit(f"error: {key}={value}: must be >= {lo}")
    return value


def main(argv: list[str] | None = None) -> int:
    from tqdm import tqdm

    pos, kw = _parse(sys.argv[1:] if argv is None else argv)
    if pos not in ([], ["record"]):
        raise SystemExit(f"error: unknown command {' '.join(pos)!r}; use `python -m ssr.demos task=... n=...` or "
                         "`python -m ssr.demos record task=...`")
    try:
        profile = load_profile(kw.get("profile", "cpu"))
        task_arg = kw.get("task", "all")
        tasks = list(TASKS) if task_arg == "all" else [check_task(task_arg)]
    except ValueError as e:
        raise SystemExit(f"error: {str(e).splitlines()[0]}" + (", all" if "unknown task" in str(e) else "")) from None
    root = Path(kw.get("out", DEMO_DIR))
    if root.exists() and not root.is_dir():
        raise SystemExit(f"error: out={root} is a file; give a folder")
    if pos[:1] == ["record"]:
        rec = ClickRecorder(tasks[0], profile, _int(kw, "seed", profile.eval.demo_seed_base + 999, 0))
        demo = rec.run_gui()
        path = save_demo(demo, demo_path(demo.task, profile.name, _int(kw, "n", 0, 0), root), profile)
        print(path)
        return 0
    n = _int(kw, "n", profile.eval.n_demos, 1)
    for task in tqdm(tasks, desc="demos", unit="task"):
        for i, demo in enumerate(scripted_demos(task, profile, n)):
            path = save_demo(demo, demo_path(task, profile.name, i, root), profile)
            tqdm.write(f"{path}  seed={demo.seed} variant={demo.variant} progress={[s.progress_after for s in demo.steps]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
