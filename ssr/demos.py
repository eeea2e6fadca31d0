"""Record a task's demonstrations: the scripted demonstrator, or clicks on the heightmap.

    python -m ssr.demos task=all n=2 [profile=cpu]     # scripted demonstrator
    python -m ssr.demos task=all n=2 demo_noise_mm=5 demo_noise_deg=5 set=noise-5mm   # human-like clicks
    python -m ssr.demos record task=row [profile=cpu]  # click on the heightmap (matplotlib)

The files and their checks are the demo dataset, ``ssr.records.demos``. Noisy demos
(``ssr.world.demonstrator.ClickNoise``) go to a named set only, never over the default demos.
"""
from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from ssr.core.config import TASKS, Profile, check_task, load_profile
from ssr.core.geometry import PRIMITIVES
from ssr.core.keyvalue import UsageError, at_least, key_values
from ssr.core.types import Action
from ssr.records.demos import (
    DEMO_DIR,
    PAIRS,
    Demo,
    DemoError,
    DemoStep,
    demo_path,
    demo_set_root,
    make_command,
    save_demo,
)
from ssr.world.tasks import TASK_SPECS

if TYPE_CHECKING:
    from ssr.world.demonstrator import ClickNoise  # imported late at run time: it brings pybullet

MAX_SEED_TRIES = 40    # seeds tried per demo asked for
MAX_CLICK_TRIES = 40   # clickings of one scene (redo=scene)
REDO_RULES = ("scene", "seed")   # how a noisy demo that fails the task check is redone (docs/demo_noise.md)


def expected_progress(task: str, k: int, primitive: str) -> int:
    """Progress after action k (0-based) of a clean demo: it rises on the task's ``advances_on``
    primitive (unstack: grasps; the others: places)."""
    pair = k // 2
    if TASK_SPECS[task].advances_on == "grasp":
        return min(4, pair + 2)
    return pair + 2 if primitive == "place" else pair + 1



# ------------------------------------------------------------------------------ recording
def record_scripted(task: str, profile: Profile, seed: int, variant: str,
                    noise: ClickNoise | None = None, click: int = 0) -> Demo | None:
    """Run the oracle for 3 pairs from ``seed``; None unless every pair advanced progress by one.
    With active ``noise`` each of its actions is clicked with that noise (draws of the scene's
    ``click``-th clicking, ``ClickNoise.seed_of``), and the noisy action is the one executed and
    recorded; ``demo.noise["offsets"]`` keeps each action's realised [d_row, d_col, d_rot] (pixels,
    rotation steps), as the kept demos are the lucky draws."""
    from ssr.world.demonstrator import Oracle
    from ssr.world.env import BlockWorld

    rng = noise.rng(seed, click) if noise is not None and noise.active else None
    with BlockWorld(task, profile) as world:
        obs = world.reset(seed, clean=True)  # the original filters demo scenes only
        oracle = Oracle(world, variant, seed)
        demo = Demo(task, seed, variant,
                    noise={**noise.describe(seed, click), "offsets": []} if rng is not None else None)
        for k in range(2 * PAIRS):
            action = oracle.act(obs)
            if action.primitive != PRIMITIVES[k % 2]:  # a grasp failed: not a clean demo
                return None
            if rng is not None:
                clicked = noise.perturb(action, rng, world.px, world.n_rot)
                demo.noise["offsets"].append([clicked.row - action.row, clicked.col - action.col,
                                              (clicked.rot - action.rot + world.n_rot // 2) % world.n_rot
                                              - world.n_rot // 2])
                action = clicked
            before = world.progress
            res = world.step(action)
            if res.end_reason not in (None, "success") or res.progress != expected_progress(task, k, action.primitive):
                return None
            demo.steps.append(DemoStep(obs.color, obs.depth, action, before, res.progress))
            obs = res.obs
        demo.final = obs
    return demo


def check_redo(redo: str) -> str:
    if redo not in REDO_RULES:
        raise DemoError(f"redo={redo!r}: valid: {', '.join(REDO_RULES)} (how a noisy demo that fails the "
                        "task check is redone: on its own scene with fresh clicks, or from the next seed)")
    return redo


def scripted_set(task: str, profile: Profile, n: int, noise: ClickNoise | None = None,
                 redo: str = "scene") -> tuple[list[Demo], list[int]]:
    """n clean, varied demos of ``task`` from the demo seed range (disjoint from test seeds), and the
    seeds tried that gave no clean demo (each redone from the next seed).

    redo (with active ``noise``): ``scene`` keeps the noiseless set's scenes and variants and clicks
    each again, with fresh draws, until its noisy demo passes the task check (the count of failed
    clicks is ``demo.noise["failed_clicks"]``), so a noisy set differs from the noiseless one in its
    clicks only; ``seed`` (the first rule) redoes a failed noisy demo from the next seed."""
    check_redo(redo)
    if noise is not None and noise.active and redo == "scene":
        clean, failed = scripted_set(task, profile, n)
        return [_clicked_again(task, profile, d.seed, d.variant, noise) for d in clean], failed
    variants = TASK_SPECS[task].variants
    base = profile.eval.demo_seed_base + 1000 * TASKS.index(task)
    demos: list[Demo] = []
    failed: list[int] = []
    seed = base
    while len(demos) < n:
        if seed - base >= MAX_SEED_TRIES * n:
            hint = "; lower demo_noise_mm / demo_noise_deg" if noise is not None and noise.active else ""
            raise DemoError(f"the demonstrator produced only {len(demos)} clean demos of {task} "
                            f"in {seed - base} seeds{hint}")
        demo = record_scripted(task, profile, seed, variants[len(demos) % len(variants)], noise)
        if demo is not None:
            demos.append(demo)
        else:
            failed.append(seed)
        seed += 1
    return demos, failed


def _clicked_again(task: str, profile: Profile, seed: int, variant: str, noise: ClickNoise) -> Demo:
    """The noisy demo of a clean scene, clicked until it passes the task check (``redo=scene``)."""
    for click in range(MAX_CLICK_TRIES):
        demo = record_scripted(task, profile, seed, variant, noise, click)
        if demo is not None:
            demo.noise.update(redo="scene", failed_clicks=click)
            return demo
    raise DemoError(f"the demonstrator's noisy clicks failed {task}'s scene {seed} {MAX_CLICK_TRIES} times; "
                    "lower demo_noise_mm / demo_noise_deg, or use redo=seed")


def scripted_demos(task: str, profile: Profile, n: int, noise: ClickNoise | None = None,
                   redo: str = "scene") -> list[Demo]:
    """n clean, varied demos of ``task`` (:func:`scripted_set` without the failed seeds)."""
    return scripted_set(task, profile, n, noise, redo)[0]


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
    demo_noise_mm: float = 0.0   # click noise sigma on grasp and place points, mm (needs set=)
    demo_noise_deg: float = 0.0  # click noise sigma on the gripper angle, degrees (needs set=)
    set: str | None = None    # a named demo set: <out>/sets/<set>/ (default: none, the demos themselves)
    redo: str = "scene"       # a noisy demo that fails the task check: clicked again on its scene, or seed: next seed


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
    from ssr.world.demonstrator import ClickNoise

    try:
        noise = ClickNoise(args.demo_noise_mm, args.demo_noise_deg)
    except ValueError as e:
        raise SystemExit(f"error: {e}") from None
    if noise.active and pos == ["record"]:
        raise SystemExit("error: demo_noise_mm= and demo_noise_deg= noise the scripted demonstrator; "
                         "a clicked demo has a person's own")
    try:
        check_redo(args.redo)
    except DemoError as e:
        raise SystemExit(f"error: {e}") from None
    if noise.active and args.set is None:
        name = f"noise-{noise.sigma_mm:g}mm" + (f"-{noise.sigma_deg:g}deg" if noise.sigma_deg != noise.sigma_mm else "")
        raise SystemExit("error: noisy demos go to a named set, never over the default demos; add set=NAME, e.g.: "
                         + make_command(args.task, profile.name, args.n, name, noise.sigma_mm, noise.sigma_deg,
                                        args.redo))
    base = Path(args.out) if args.out is not None else DEMO_DIR
    if base.exists() and not base.is_dir():
        raise SystemExit(f"error: out={base} is a file; give a folder")
    try:
        root = demo_set_root(args.set, base)
    except DemoError as e:
        raise SystemExit(f"error: {str(e).replace('demo_set=', 'set=', 1)}") from None
    if pos == ["record"]:
        rec = ClickRecorder(tasks[0], profile, profile.eval.demo_seed_base + 999 if args.seed is None else args.seed)
        demo = rec.run_gui()
        extra = None if args.set is None else {"set": args.set}
        path = save_demo(demo, demo_path(demo.task, profile.name, args.n or 0, root), profile, extra,
                         step_clock=args.set is not None)
        print(path)
        return 0
    n = profile.eval.n_demos if args.n is None else args.n
    for task in tqdm(tasks, desc="demos", unit="task", disable=None):   # None: no bar unless stderr is a terminal
        try:
            demos, failed = scripted_set(task, profile, n, noise, args.redo)
        except DemoError as e:
            raise SystemExit(f"error: {e}") from None
        for i, demo in enumerate(demos):
            rule = {"redo": args.redo} if noise.active else {}   # a noisy set's sidecars name their redo rule
            extra = None if args.set is None else {"set": args.set, **rule, **(demo.noise or noise.describe(demo.seed)),
                                                   "redos": len(failed), "failed_seeds": failed}
            path = save_demo(demo, demo_path(task, profile.name, i, root), profile, extra,
                             step_clock=args.set is not None)
            progress = [s.progress_after for s in demo.steps]
            tqdm.write(f"{path}  seed={demo.seed} variant={demo.variant} progress={progress}")
        if args.set is not None:
            tqdm.write(f"{task}: {len(failed)} redo(s) (demo seeds without a clean demo: {failed})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
