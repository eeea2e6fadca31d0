"""BlockWorld: one task in the simulated cell, stepped one primitive action at a time.

A trial starts from ``reset(seed)``; the initial scene is a pure function of the seed (and the
env perturbations), so every method sees the same scene for a given fold and trial index.
A trial ends on success (progress 4), when the action budget runs out, after more than
``eval.no_change_limit`` consecutive grasps that changed nothing (the original's cut-off, with
its depth-difference change test, ``ssr.world.change``; a place never advances the count, any
action that changes something resets it; ``eval.no_change_counts=all`` counts every action),
when a block leaves the workspace, when the physics goes unstable, or (unstack only) when the
stack topples. All but success are failures, flagged in ``end_reason``, never silently counted.

Initial scenes follow the original (docs/original_protocol.md): blocks dropped from 0.15 m with
random roll, pitch and yaw, landing as they land (they may touch or rest on each other, and a
trial may start at progress 2 or 3). A scene is redrawn only when a block rests outside the
workspace or, a project choice, when it already starts complete (progress 4: nothing to do);
``redraws`` counts how often. ``eval.redraw_started=true`` also redraws every scene that starts
above progress 1 (the old rule). Unstack towers give every block its own random yaw and are
rebuilt until the tower stands (progress 1), as the original retries until its stack check
reads 4. ``reset(seed, clean=True)`` (the demos' rule, the original's ``touch.py``) redraws until
the scene is at progress 1 and no block rests on or leans against another;
``world.clean_test_starts`` applies that to every reset.

Placed blocks are let go with their bottom ``place_release_m`` of the task above the surface
under them (5 cm for stack and vertical_square, 1 cm for row and unstack, the original's heights);
``world.place_release=uniform`` lets every block go at 1.2 cm (the old rule).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ssr.core.config import EnvCfg, Profile, check_task
from ssr.core.geometry import X_MAX, X_MIN, in_workspace
from ssr.core.types import Action, Observation
from ssr.world import tasks
from ssr.world.camera import HeightmapCamera
from ssr.world.change import change_detected
from ssr.world.primitives import PLACE_CLEARANCE, Gripper, action_pose
from ssr.world.scene import BLOCK_COLORS, BlockSpec, Scene
from ssr.world.shift import Perturbation

INIT_MARGIN_M = 0.1       # initial blocks are dropped in the workspace shrunk by this per side
DROP_Z_M = 0.15
MAX_INIT_TRIES = 200     # eval.redraw_started: row/vertical_square drops often start at progress 2
                         # (seen: 32 redraws); the default redraws far less
UNSTABLE_SPEED = 3.0      # m/s: a block this fast after settling means the solver blew up
END_REASONS = ("success", "budget", "no_change", "left_workspace", "unstable", "topple")


def place_release_m(task: str, rule: str) -> float:
    """Height (m) of a placed block's bottom above the surface under it when it is let go:
    the task's ``place_release_m`` (``rule="original"``) or 1.2 cm for every task ("uniform")."""
    if rule == "original":
        return tasks.TASK_SPECS[task].place_release_m
    if rule == "uniform":
        return PLACE_CLEARANCE
    raise ValueError(f"world.place_release={rule!r}: valid: original, uniform")


class WorldError(RuntimeError):
    """The world could not produce a valid state (e.g. no valid initial scene for a seed)."""


@dataclass
class StepResult:
    obs: Observation
    progress: int
    grasp_success: bool | None
    place_success: bool | None
    reversal: bool
    done: bool
    success: bool
    end_reason: str | None
    transition: str = "ok"
    timings: dict = field(default_factory=dict)
    changed: bool = True            # the original's change test (ssr.world.change) for this action
    no_change_run: int = 0          # the no-change count so far (eval.no_change_counts: grasps or all)


class BlockWorld:
    """The simulated cell for one task. See the module docstring for the trial protocol."""

    def __init__(self, task: str, profile: Profile, env_cfg: EnvCfg | None = None):
        self.task = check_task(task)
        self.spec = tasks.TASK_SPECS[self.task]
        self.profile = profile
        self.cfg = profile.world
        self.env_cfg = env_cfg or EnvCfg()
        self.px, self.n_rot = self.cfg.heightmap_px, self.cfg.n_rotations
        self.scene = Scene(self.cfg.sim_hz, self.cfg.solver_iterations)
        self.seed: int | None = None
        self.place_release_m = place_release_m(self.task, self.cfg.place_release)

    # ------------------------------------------------------------------ trial start
    def reset(self, seed: int, clean: bool = False) -> Observation:
        """Build the initial scene for ``seed`` and return the first observation.

        clean: also redraw until no block rests on or leans against another (demo scenes)."""
        self.seed = int(seed)
        clean = clean or self.cfg.clean_test_starts
        rng = np.random.default_rng([self.seed, 0])
        self.shift = Perturbation(self.env_cfg, np.random.default_rng([self.seed, 1]))
        specs = [BlockSpec(c, self.cfg.block_size_m + self.shift.block_size_delta(i),
                           self.cfg.friction * self.shift.friction_scale(i), self.cfg.block_mass_kg)
                 for i, c in enumerate(BLOCK_COLORS)]
        self.camera = HeightmapCamera(self.px, self.shift.camera_offset)
        for tries in range(MAX_INIT_TRIES):
            self.scene.build(specs)
            self.gripper = Gripper(self.scene, self.cfg.finger_force_n, self.cfg.block_size_m,
                                   self.place_release_m)
            if self.spec.start == "tower":
                self._init_tower(rng)
            else:
                self._init_scatter(rng)
            if self._valid_initial_state(clean):
                break
        else:
            raise WorldError(f"no valid initial scene for task {self.task} seed {seed} in {MAX_INIT_TRIES} tries")
        self.redraws = tries
        self.n_actions = 0
        self.no_change_run = 0
        self.progress = self.current_progress()
        self.history: list[np.ndarray] = []
        self._obs = self._render()
        return self._obs

    def _init_scatter(self, rng: np.random.Generator) -> None:
        lo, hi = X_MIN + INIT_MARGIN_M, X_MAX - INIT_MARGIN_M
        for i in range(len(self.scene.block_ids)):
            xy = rng.uniform(lo, hi, size=2)
            orn = self.scene.p.getQuaternionFromEuler(rng.uniform(-np.pi, np.pi, size=3).tolist())
            self.scene.set_block_pose(i, [xy[0], xy[1], DROP_Z_M], orn)
            self.scene.step(int(0.3 * self.cfg.sim_hz))
        self.scene.settle(3.0)

    def _init_tower(self, rng: np.random.Generator) -> None:
        """A 4-block tower at one random (x, y), blocks in random order, zero roll and pitch; each
        block its own uniform yaw (original), or one tower yaw + N(0, 0.05 rad) (``shared``)."""
        lo, hi = X_MIN + INIT_MARGIN_M, X_MAX - INIT_MARGIN_M
        xy = rng.uniform(lo, hi, size=2)
        yaw = rng.uniform(-np.pi, np.pi)
        shared = self.cfg.unstack_tower_yaw == "shared"
        z = 0.0
        for k, i in enumerate(rng.permutation(len(self.scene.block_ids))):
            size = self.scene.block_specs[i].size
            block_yaw = yaw + rng.normal(0, 0.05) if shared else rng.uniform(-np.pi, np.pi)
            orn = self.scene.p.getQuaternionFromEuler([0, 0, block_yaw])
            self.scene.set_block_pose(int(i), [xy[0], xy[1], z + size / 2 + 0.0005], orn)
            z += size + 0.001
        self.scene.settle(2.0)

    def _valid_initial_state(self, clean: bool) -> bool:
        """Every block inside the workspace (original), and a progress the trial can start from:
        below 4 (project choice: a complete scene leaves nothing to do); exactly 1 for a tower start
        (unstack: the original rebuilds a tower until it stands), for ``clean`` (demos: also no
        block resting on or leaning against another, except in a tower) and under
        ``eval.redraw_started`` (old)."""
        poses = self.scene.block_poses()
        if not np.all(in_workspace(poses[:, 0], poses[:, 1], 0.02)):
            return False
        tower = self.spec.start == "tower"
        if clean and not tower and not (np.all(poses[:, 2] < 0.035) and np.all(tasks.tilt_deg(poses[:, 3:]) < 10)):
            return False  # a block landed on another, or leans: not a clean start
        start = tasks.progress(self.task, poses)
        if clean or tower or self.profile.eval.redraw_started:
            return start == tasks.MIN_PROGRESS
        return start < tasks.MAX_PROGRESS

    # ------------------------------------------------------------------ observing
    def block_poses(self) -> np.ndarray:
        """(4, 7) block centre poses [x, y, z, qx, qy, qz, qw] in the world frame."""
        return self.scene.block_poses()

    def current_progress(self) -> int:
        return tasks.progress(self.task, self.scene.block_poses())

    def _render(self) -> Observation:
        color, height = self.camera.render(self.scene.p)
        color, height = self.shift.apply_to_images(color, height, self.seed, self.n_actions)
        self.history.append(height)
        d = [self.history[max(0, len(self.history) - 1 - k)] for k in range(3)]
        return Observation(color=color, depth=np.stack(d, axis=-1).astype(np.float32), progress=self.progress,
                           holding=self.gripper.held is not None,
                           info={"seed": self.seed, "n_actions": self.n_actions, "task": self.task})

    def observe(self) -> Observation:
        """The observation before the next action (cached; rendering happens after each step)."""
        return self._obs

    # ------------------------------------------------------------------ acting
    def step(self, action: Action) -> StepResult:
        """Execute one primitive. Invalid indices raise ValueError naming the valid range."""
        if self.seed is None:
            raise RuntimeError("call reset(seed) before step()")
        action.validate(self.n_rot, self.px)
        t0 = time.perf_counter()
        x, y, yaw = action_pose(action.row, action.col, action.rot, self.n_rot, self.px)
        height = self._obs.height
        grasp_ok = place_ok = None
        if action.primitive == "grasp":
            # A grasp while already holding is a failed action: the held block stays held.
            grasp_ok = False if self.gripper.held is not None else self.gripper.grasp(x, y, yaw, height).success
        else:
            held = self.gripper.held
            placed = self.gripper.place(x, y, yaw, height)  # False, without moving, when nothing is held
            place_ok = False
            if placed:
                self.scene.settle(1.0)
                bx, by = self.scene.block_poses()[held, :2]
                place_ok = bool(np.hypot(bx - x, by - y) < self.cfg.block_size_m)
        if action.primitive == "grasp" and not grasp_ok:
            self.scene.settle(0.5)
        t_phys = time.perf_counter() - t0
        self.n_actions += 1
        prev = self.progress
        self.progress = self.current_progress()
        succeeded = grasp_ok if action.primitive == "grasp" else place_ok
        transition = tasks.classify_transition(self.task, prev, self.progress, action.primitive, bool(succeeded))
        t1 = time.perf_counter()
        self._obs = self._render()
        changed = bool(grasp_ok) or change_detected(height, self._obs.height)
        if changed:
            self.no_change_run = 0
        elif action.primitive == "grasp" or self.profile.eval.no_change_counts == "all":
            self.no_change_run += 1   # original: only a grasp that changed nothing counts
        end_reason = self._end_reason(transition)
        timings = {"physics_s": t_phys, "render_s": time.perf_counter() - t1,
                   "sim_steps": self.gripper.sim_steps}
        self.gripper.sim_steps = 0
        return StepResult(obs=self._obs, progress=self.progress, grasp_success=grasp_ok, place_success=place_ok,
                          reversal=transition == "reversal", done=end_reason is not None,
                          success=end_reason == "success", end_reason=end_reason, transition=transition,
                          timings=timings, changed=changed, no_change_run=self.no_change_run)

    def _end_reason(self, transition: str) -> str | None:
        poses = self.scene.block_poses()
        free = [i for i in range(len(poses)) if i != self.gripper.held]
        if not np.all(np.isfinite(poses)) or np.any(self.scene.block_speeds()[free] > UNSTABLE_SPEED):
            return "unstable"
        if not np.all(in_workspace(poses[free, 0], poses[free, 1])) or np.any(poses[free, 2] < -0.01):
            return "left_workspace"
        if transition == "topple":
            return "topple"
        if self.progress >= tasks.MAX_PROGRESS:
            return "success"
        limit = self.profile.eval.no_change_limit
        if limit is not None and self.no_change_run > limit:
            return "no_change"
        if self.n_actions >= self.cfg.max_trial_actions:
            return "budget"
        return None

    def close(self) -> None:
        self.scene.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
