"""Does closing on an off-centre top block topple an unstack tower here? (issue 9; paper Sec. C.3,
"Real Unstack": the original's simulated gripper pressed off-centre blocks down as it closed.)

``python -m ssr.bench topple [towers=N] [profile=cpu]`` builds N seeded unstack towers (per-block
yaws, as the test scenes) and, for each tower, grasps the top block with the jaws offset from its
centre by ``d`` along the closing direction ("across") or along the jaws ("along"), with the jaw
yaw off the block's face by 0, 22.5 or 45 degrees. The grasp is the world's real primitive
(descend, close by force-limited friction, lift), called with continuous offsets rather than the
action grid. After it, the blocks below the top one are compared with where they started:

- ``disturbed``: a lower block moved more than 1 cm or tilted more than 10 degrees;
- ``toppled``: a lower block fell off the tower (it is more than 3 cm lower than it started);
- ``grasped``: the grasp held a block.
Each figure is the share of grasps, per offset, pooled over yaws and towers.
"""
from __future__ import annotations

import numpy as np

from ssr.core.config import load_profile
from ssr.world import tasks
from ssr.world.env import BlockWorld

OFFSETS_M = (0.0, 0.005, 0.01, 0.015, 0.02, 0.025)
YAW_ERRORS_DEG = (0.0, 22.5, 45.0)


def _block_yaw(q: np.ndarray) -> float:
    x, y, z, w = q
    return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


def bench_topple(profile_name: str = "cpu", towers: int = 5) -> dict:
    from tqdm import tqdm

    profile = load_profile(profile_name)
    world = BlockWorld("unstack", profile)
    cells: dict[str, dict[str, list]] = {}
    jobs = [(t, d, axis, e) for t in range(towers) for d in OFFSETS_M for axis in ("across", "along")
            for e in YAW_ERRORS_DEG if not (d == 0.0 and axis == "along")]
    for t, d, axis, err in tqdm(jobs, desc="topple", unit="grasp", leave=False, disable=None):
        world.reset(profile.eval.seed_base + 2000 + t)          # the unstack fold's test scenes
        before = world.block_poses()
        top = int(np.argmax(before[:, 2]))
        yaw = _block_yaw(before[top, 3:]) + np.radians(err)
        # jaws close along world x at yaw 0 (ssr.world.primitives.action_pose)
        closing = np.array([np.cos(yaw), np.sin(yaw)])
        along = np.array([-np.sin(yaw), np.cos(yaw)])
        x, y = before[top, :2] + d * (closing if axis == "across" else along)
        out = world.gripper.grasp(float(x), float(y), float(yaw), world.observe().height)
        world.scene.settle(1.0)
        after = world.block_poses()
        lower = [i for i in range(len(before)) if i != top and i != out.block]
        moved = np.linalg.norm(after[lower, :3] - before[lower, :3], axis=1)
        tilt = tasks.tilt_deg(after[lower, 3:])
        key = f"{axis} {d * 100:.1f} cm"
        c = cells.setdefault(key, {"disturbed": [], "toppled": [], "grasped": []})
        c["disturbed"].append(bool(np.any(moved > 0.01) or np.any(tilt > 10)))
        c["toppled"].append(bool(np.any(before[lower, 2] - after[lower, 2] > 0.03)))
        c["grasped"].append(bool(out.success))
    world.close()
    return {"profile": profile_name, "towers": towers, "yaw_errors_deg": list(YAW_ERRORS_DEG),
            "friction": profile.world.friction, "finger_force_n": profile.world.finger_force_n,
            "cells": {k: {m: float(np.mean(v)) for m, v in c.items()} | {"n": len(c["grasped"])}
                      for k, c in cells.items()}}
