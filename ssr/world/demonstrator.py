"""Scripted demonstrator (the oracle): solves each task from the true block poses.

It plans a target layout once per trial (which block goes where, in what order), then each
call grasps the first block not yet at its target, or places the held block at its target.
A block that misses its target is simply grasped again; if the plan's anchor is disturbed the
plan is rebuilt. It acts only through the world's grasp and place primitives, so physics can
make it fail like any other policy.

Each task has its script, a planner in ``SCRIPTS``. Variants (``variant=``, listed in the task's
``TaskSpec.variants``): stack/row/unstack use "default"; vertical_square has "rows_first"
(place the second table block, then the two upper blocks) and "stacks_first" (one stack, then
the second table block, then its upper block). Block order, anchor and direction come from
``seed``, so two demos of a task differ.

``ClickNoise`` makes its clicks human-like: Gaussian noise on the grasp and place points and on the
gripper angle, applied to the action it returns (``python -m ssr.demos ... demo_noise_mm=``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ssr.core.geometry import (
    X_MAX,
    X_MIN,
    face_yaw,
    in_workspace,
    nearest_rotation,
    resolution,
    rotation_angle,
    world_to_pixel,
)
from ssr.core.types import Action, Observation
from ssr.world.scene import FINGER_HALF, MAX_OPENING
from ssr.world.tasks import TASK_SPECS

GAP_M = 0.07            # centre-to-centre spacing of row neighbours (2 cm between faces: room for
                        # a 45-degree rotation grid's misalignment)
AT_TARGET_M = 0.015     # a block within this (xy and z) of its target is done
CLEAR_SLOT_M = 0.075   # a slot closer than this to a block centre is obstructed
FREE_SPOT_M = 0.10      # unstacked blocks go at least this far from every other block

Plan = list[tuple[int, np.ndarray]]     # (block index, target centre xyz in metres) in placing order
Anchor = tuple[int, np.ndarray]         # (block index, its xyz when planned); moved: plan again


class Oracle:
    """``act(obs) -> Action`` for ``world`` (a BlockWorld). Call ``reset(seed)`` each trial."""

    def __init__(self, world, variant: str = "default", seed: int = 0):
        variants = TASK_SPECS[world.task].variants
        if variant not in variants:
            raise ValueError(f"unknown variant {variant!r} for {world.task}; valid: {', '.join(variants)}")
        self.world = world
        self.variant = variant
        self.reset(seed)

    def reset(self, seed: int) -> None:
        self.rng = np.random.default_rng([int(seed), 7])
        self.plan: Plan | None = None
        self.anchor: Anchor | None = None
        self.rel_yaw = 0.0
        self.last_place: tuple[int, np.ndarray, np.ndarray] | None = None  # (block, target, aim)
        self.correction: dict[tuple[int, tuple], np.ndarray] = {}          # (block, target) -> xy offset

    # ------------------------------------------------------------------ planning
    def _poses(self) -> np.ndarray:
        return self.world.block_poses()

    def _make_plan(self, poses: np.ndarray) -> None:
        order = [int(i) for i in self.rng.permutation(len(poses))]
        self.plan, self.anchor = SCRIPTS[self.world.task](self, poses, order)

    # One script per task (SCRIPTS): (poses (n, 7), a random block order) -> (plan, anchor).
    def _plan_stack(self, poses: np.ndarray, order: list[int]) -> tuple[Plan, Anchor]:
        size = self.world.cfg.block_size_m
        base, _, movers = self._layout(poses, order, 0)
        a = poses[base, :3].copy()
        return [(b, a + [0, 0, size * (k + 1)]) for k, b in enumerate(movers)], (base, a)

    def _plan_row(self, poses: np.ndarray, order: list[int]) -> tuple[Plan, Anchor]:
        base, d, movers = self._layout(poses, order, 3)
        a = poses[base, :3].copy()
        return [(b, a + np.r_[d * GAP_M * (k + 1), 0]) for k, b in enumerate(movers)], (base, a)

    def _plan_unstack(self, poses: np.ndarray, order: list[int]) -> tuple[Plan, Anchor]:
        size, n = self.world.cfg.block_size_m, len(poses)
        tower = sorted(range(n), key=lambda i: -poses[i, 2])[:-1]  # top first, bottom block stays
        placed: list[np.ndarray] = []
        plan: Plan = []
        for i in tower:
            spot = self._free_spot(poses, placed, exclude=set(tower))
            placed.append(spot)
            plan.append((i, np.array([spot[0], spot[1], size / 2])))
        bottom = min(range(n), key=lambda i: poses[i, 2])
        return plan, (bottom, poses[bottom, :3].copy())

    def _plan_vertical_square(self, poses: np.ndarray, order: list[int]) -> tuple[Plan, Anchor]:
        size = self.world.cfg.block_size_m
        base, d, (b_table, up_a, up_b) = self._layout(poses, order, 1)
        a = poses[base, :3].copy()
        spot_b = a + np.r_[d * GAP_M, 0]
        on_a, on_b = a + [0, 0, size], spot_b + [0, 0, size]
        if self.variant == "rows_first":
            return [(b_table, spot_b), (up_a, on_a), (up_b, on_b)], (base, a)
        return [(up_a, on_a), (b_table, spot_b), (up_b, on_b)], (base, a)

    def _layout(self, poses, order, n_slots):
        """Choose (anchor block, unit xy direction, movers in slot order) for ``n_slots`` table slots.

        Prefers a layout whose slots are in view and clear of every other block; a block that
        still obstructs a slot is assigned to that slot, so grasping it clears the way."""
        if n_slots == 0:
            return order[0], np.array([1.0, 0.0]), order[1:]
        start = self.rng.uniform(0, 2 * np.pi)
        best = None
        for base in order:
            for k in range(16):
                ang = start + k * np.pi / 8
                d = np.array([np.cos(ang), np.sin(ang)])
                slots = [poses[base, :2] + d * GAP_M * (j + 1) for j in range(n_slots)]
                if not all(in_workspace(sl[0], sl[1], 0.06) for sl in slots):
                    continue
                clear = min(np.linalg.norm(sl - poses[i, :2]) for sl in slots for i in order if i != base)
                if best is None or clear > best[0] + 1e-9:
                    best = (clear, base, d, slots)
            if best is not None and best[0] > CLEAR_SLOT_M:
                break
        if best is None:
            raise RuntimeError("no row layout fits in the workspace")
        _, base, d, slots = best
        movers = [i for i in order if i != base]
        assigned = [None] * n_slots
        for j, sl in enumerate(slots):
            near = [i for i in movers if i not in assigned and np.linalg.norm(poses[i, :2] - sl) < CLEAR_SLOT_M]
            if near:
                assigned[j] = near[0]
        rest = iter([i for i in movers if i not in assigned])
        slot_movers = [a if a is not None else next(rest) for a in assigned]
        return base, d, slot_movers + [i for i in movers if i not in slot_movers]

    def _free_spot(self, poses, placed, exclude) -> np.ndarray:
        centre_xy = [poses[i, :2] for i in range(len(poses)) if i not in exclude]
        tower_xy = poses[list(exclude)[0], :2]
        for _ in range(200):
            xy = self.rng.uniform(X_MIN + 0.06, X_MAX - 0.06, size=2)
            near = [tower_xy] + centre_xy + list(placed)
            if min(np.linalg.norm(xy - q) for q in near) >= FREE_SPOT_M:
                return xy
        raise RuntimeError("no free spot for unstacking; the workspace is too crowded")

    def _at(self, pose: np.ndarray, target: np.ndarray) -> bool:
        return bool(np.linalg.norm(pose[:2] - target[:2]) < AT_TARGET_M and abs(pose[2] - target[2]) < AT_TARGET_M)

    def _anchor_disturbed(self, poses) -> bool:
        i, p = self.anchor
        return not self._at(poses[i], p)

    # ------------------------------------------------------------------ acting
    def act(self, obs: Observation) -> Action:
        poses = self._poses()
        self._learn_from_last_place(poses)
        if self.plan is None or (not obs.holding and self._anchor_disturbed(poses)):
            self._make_plan(poses)
        held = self.world.gripper.held
        if obs.holding and held is not None:
            target = next((t for b, t in self.plan if b == held), None)
            if target is None:  # holding a block the plan does not need: put it somewhere free
                target = np.r_[self._free_spot(poses, [], exclude={held}), 0.025]
            return self._place(poses, held, target)
        for b, t in self.plan:
            if not self._at(poses[b], t):
                return self._grasp(poses, b)
        # Everything is at its target but progress is not 4 (e.g. a slightly loose row): re-plan.
        self._make_plan(poses)
        return self._grasp(poses, self.plan[0][0])

    def _grasp(self, poses, b: int) -> Action:
        px, R = self.world.px, self.world.n_rot
        psi = face_yaw(poses[b, 3:])
        tip_z = poses[b, 2] + 0.025 - 0.03
        rot = self._clearest_rot(poses, poses[b, :2], [psi, psi + np.pi / 2], skip={b}, tip_z=tip_z)
        self.rel_yaw = ((psi - rotation_angle(rot, R)) + np.pi / 4) % (np.pi / 2) - np.pi / 4
        row, col = world_to_pixel(poses[b, 0], poses[b, 1], px)
        return Action("grasp", rot, int(np.clip(row, 0, px - 1)), int(np.clip(col, 0, px - 1)))

    def _learn_from_last_place(self, poses) -> None:
        """After a place that missed, aim the next place of that block off by the miss (a person
        re-placing a block corrects the same way); corrections accumulate, capped at 3 cm."""
        if self.last_place is None:
            return
        b, target, aim = self.last_place
        self.last_place = None
        miss = target[:2] - poses[b, :2]
        if np.linalg.norm(miss) > AT_TARGET_M / 2 and np.linalg.norm(miss) < 0.06:
            key = (b, tuple(np.round(target, 3)))
            corr = self.correction.get(key, np.zeros(2)) + miss
            self.correction[key] = corr * min(1.0, 0.03 / max(np.linalg.norm(corr), 1e-9))

    def _place(self, poses, held: int, target: np.ndarray) -> Action:
        px = self.world.px
        anchor_yaw = face_yaw(poses[self.anchor[0], 3:])
        want = anchor_yaw - self.rel_yaw
        rot = self._clearest_rot(poses, target[:2], [want, want + np.pi / 2], skip={held}, tip_z=target[2] - 0.02)
        aim = target[:2] + self.correction.get((held, tuple(np.round(target, 3))), np.zeros(2))
        self.last_place = (held, np.asarray(target, float), aim)
        row, col = world_to_pixel(aim[0], aim[1], px)
        return Action("place", rot, int(np.clip(row, 0, px - 1)), int(np.clip(col, 0, px - 1)))

    def _clearest_rot(self, poses, xy, yaws, skip, tip_z) -> int:
        """Among the candidate jaw yaws, the grid rotation whose open fingers are farthest from other blocks."""
        R = self.world.n_rot
        reach = MAX_OPENING / 2 + FINGER_HALF[0]
        best, best_clear = None, -np.inf
        for yaw in yaws:
            rot = nearest_rotation(yaw, R)
            ang = rotation_angle(rot, R)
            fingers = [np.asarray(xy) + s * reach * np.array([np.cos(ang), np.sin(ang)]) for s in (-1, 1)]
            obstacles = [poses[i, :2] for i in range(len(poses)) if i not in skip and poses[i, 2] + 0.025 > tip_z]
            clear = min([np.linalg.norm(f - o) for f in fingers for o in obstacles] + [1.0])
            if clear > best_clear + 1e-9:
                best, best_clear = rot, clear
        return best


NOISE_STREAM = 11   # click noise draws from default_rng([scene seed, NOISE_STREAM]), a stream of its own:
                    # the plan's draws ([seed, 7]) and so the scripted layout stay as without noise


@dataclass(frozen=True)
class ClickNoise:
    """A person's click error: Gaussian noise of ``sigma_mm`` on each of a point's x and y, and of
    ``sigma_deg`` on the gripper yaw. All zero: no noise (the demos are the scripted ones, exactly)."""

    sigma_mm: float = 0.0
    sigma_deg: float = 0.0

    def __post_init__(self):
        for key, value in (("demo_noise_mm", self.sigma_mm), ("demo_noise_deg", self.sigma_deg)):
            if not math.isfinite(value) or value < 0:
                raise ValueError(f"{key}={value}: a noise sigma is a finite number >= 0 (0: no noise)")

    @property
    def active(self) -> bool:
        return self.sigma_mm > 0 or self.sigma_deg > 0

    @staticmethod
    def seed_of(scene_seed: int, click: int = 0) -> list[int]:
        """The noise RNG's seed (numpy SeedSequence entropy) for a demo from ``scene_seed``: its
        first clicking ``[scene, 11]``, the k-th redo of the same scene (``redo=scene``) ``[scene, 11, k]``."""
        return [int(scene_seed), NOISE_STREAM] + ([int(click)] if click else [])

    def rng(self, scene_seed: int, click: int = 0) -> np.random.Generator:
        return np.random.default_rng(self.seed_of(scene_seed, click))

    def describe(self, scene_seed: int, click: int = 0) -> dict:
        """What a demo's sidecar and record say about its noise."""
        return {"sigma_mm": float(self.sigma_mm), "sigma_deg": float(self.sigma_deg),
                "noise_seed": self.seed_of(scene_seed, click)}

    def perturb(self, action: Action, rng: np.random.Generator, px: int, n_rotations: int) -> Action:
        """``action`` clicked with noise: (row, col) moved by N(0, sigma_mm) converted to pixels of a
        ``px`` heightmap, rounded to the nearest pixel and clipped to the grid; the yaw turned by
        N(0, sigma_deg) and snapped to the nearest of ``n_rotations``. Three standard normals per
        call whatever the sigmas, so sets at other sigmas from one seed share their draws."""
        z = rng.standard_normal(3)
        sigma_px = self.sigma_mm / 1000.0 / resolution(px)

        def moved(index: int, z_k: float) -> int:
            return int(np.clip(np.rint(index + sigma_px * z_k), 0, px - 1))

        yaw = rotation_angle(action.rot, n_rotations) + math.radians(self.sigma_deg) * z[2]
        return Action(action.primitive, nearest_rotation(yaw, n_rotations), moved(action.row, z[0]),
                      moved(action.col, z[1]))


SCRIPTS: dict[str, Callable[[Oracle, np.ndarray, list[int]], tuple[Plan, Anchor]]] = {
    "stack": Oracle._plan_stack,
    "row": Oracle._plan_row,
    "unstack": Oracle._plan_unstack,
    "vertical_square": Oracle._plan_vertical_square,
}
