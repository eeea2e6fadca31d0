"""The scene as boxes, for the record's 3D view (``foxglove.SceneUpdate`` on ``/scene``).

:func:`scene_boxes` reads every box-shaped visual of the blocks and the gripper from PyBullet, in
the world frame (metres, z up): ``{entity id: [(pose, size, rgba), ...]}`` with pose (7,)
``[x, y, z, qx, qy, qz, qw]`` of the box centre, size (3,) full extents in metres and rgba (4,)
in 0..1. Entity ids: ``block_<colour>`` for each block (in ``scene.block_ids`` order: red,
blue, green, yellow) and ``gripper`` (palm and the two fingers, so the jaw opening shows).
"""
from __future__ import annotations

import numpy as np

Box = tuple[np.ndarray, np.ndarray, np.ndarray]


def _body_boxes(p, body: int) -> list[Box]:
    out = []
    for v in p.getVisualShapeData(body):
        link, geom, dims, local_pos, local_orn, rgba = v[1], v[2], v[3], v[5], v[6], v[7]
        if geom != p.GEOM_BOX:
            continue
        if link == -1:
            pos, orn = p.getBasePositionAndOrientation(body)
        else:
            pos, orn = p.getLinkState(body, link, computeForwardKinematics=True)[4:6]
        pos, orn = p.multiplyTransforms(pos, orn, local_pos, local_orn)
        out.append((np.array([*pos, *orn], dtype=float), np.array(dims, dtype=float), np.array(rgba, dtype=float)))
    return out


def scene_boxes(scene) -> dict[str, list[Box]]:
    """{entity id: boxes} of ``scene`` (an :class:`ssr.world.scene.Scene`) now; see the module docstring."""
    p = scene.p
    out = {f"block_{spec.color}": _body_boxes(p, bid) for spec, bid in zip(scene.block_specs, scene.block_ids)}
    out["gripper"] = _body_boxes(p, scene.gripper)
    return out
