"""Record a task's demonstrations: the scripted demonstrator, or clicks on the heightmap.

    python -m ssr.demos task=all n=2 [profile=cpu]     # scripted demonstrator
    python -m ssr.demos record task=row [profile=cpu]  # click on the heightmap (matplotlib)

The files and their checks are the demo dataset, ``ssr.records.demos``.
"""
from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

from ssr.core.config import TASKS, Profile, check_task, load_profile
from ssr.core.geometry import PRIMITIVES
from ssr.core.keyvalue import UsageError, at_least, key_values
from ssr.core.types import Action
from ssr.records.demos import DEMO_DIR, PAIRS, Demo, DemoError, DemoStep, demo_path, save_demo
from ssr.world.tasks import TASK_SPECS

MAX_SEED_TRIES = 40


def expected_progress(task: str, k: int, primitive: str) -> int:
    """Progress after action k (0-based) of a clean demo: it rises on the task's ``advances_on``
    primitive (unstack: grasps; the others: places)."""
    pair = k // 2
    if TASK_SPECS[task].advances_on == "grasp":
        return min(4, pair + 2)
    return pair + 2 if primitive == "place" else pair + 1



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
    variants = TASK_SPECS[task].variants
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
@dataclass
class DemosArgs:
    """``python -m ssr.demos [record] key=value ...`` (``ssr.core.keyvalue``)."""

    task: str = "all"            # a task, or all
    n: int | None = None      # demos per task (default: the profile's eval.n_demos); record: the index
    profile: str = "cpu"
    seed: int | None = None   # record: the scene seed (default: the demo seed range's last)
    out: str | None = None    # the demo folder (default: demos/)


def main(argv: list[str] | None = None) -> int:
    from tqdm import tqdm

    try:
        pos, args = key_values(sys.argv[1:] if argv is None else argv, DemosArgs)
        at_least("n", args.n, 0 if pos == ["record"] else 1)
        at_least("seed", args.seed, 0)
    except UsageError as e:
        raise SystemExit(f"error: {e}") from None
    if pos not in ([], ["record"]):
        raise SystemExit(f"error: unknown command {' '.join(pos)!r}; use `python -m ssr.demos task=... n=...` or "
                         "`python -m ssr.demos record task=...`")
    try:
        profile = load_profile(args.profile)
        tasks = list(TASKS) if args.task == "all" else [check_task(args.task)]
    except ValueError as e:
        raise SystemExit(f"error: {str(e).splitlines()[0]}" + (", all" if "unknown task" in str(e) else "")) from None
    root = Path(args.out) if args.out is not None else DEMO_DIR
    if root.exists() and not root.is_dir():
        raise SystemExit(f"error: out={root} is a file; give a folder")
    if pos == ["record"]:
        rec = ClickRecorder(tasks[0], profile, profile.eval.demo_seed_base + 999 if args.seed is None else args.seed)
        demo = rec.run_gui()
        path = save_demo(demo, demo_path(demo.task, profile.name, args.n or 0, root), profile)
        print(path)
        return 0
    n = profile.eval.n_demos if args.n is None else args.n
    for task in tqdm(tasks, desc="demos", unit="task", disable=None):   # None: no bar unless stderr is a terminal
        for i, demo in enumerate(scripted_demos(task, profile, n)):
            path = save_demo(demo, demo_path(task, profile.name, i, root), profile)
            progress = [s.progress_after for s in demo.steps]
            tqdm.write(f"{path}  seed={demo.seed} variant={demo.variant} progress={progress}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
