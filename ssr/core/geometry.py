"""The one place that maps heightmap pixels, rotation indices and world coordinates.

World frame (docs/architecture.md): metres, table top at z = 0, z up, the workspace is
x, y in [-0.224, 0.224]. Heightmap row indexes world y and column indexes world x,
both increasing with the coordinate; pixel (row, col) covers the square whose centre is
``(x, y) = (X_MIN + (col + 0.5) * res, Y_MIN + (row + 0.5) * res)`` with ``res = SIDE_M / px``.
"""
from __future__ import annotations

import numpy as np

SIDE_M = 0.448  # workspace side (m)
X_MIN = Y_MIN = -SIDE_M / 2
X_MAX = Y_MAX = SIDE_M / 2
PRIMITIVES = ("grasp", "place")


def resolution(px: int) -> float:
    """Metres per pixel for a heightmap of ``px`` x ``px`` pixels."""
    return SIDE_M / px


def pixel_to_world(row, col, px: int):
    """Pixel centre (row, col) -> world (x, y) in metres. Works on scalars or arrays."""
    res = resolution(px)
    return X_MIN + (np.asarray(col) + 0.5) * res, Y_MIN + (np.asarray(row) + 0.5) * res


def world_to_pixel(x, y, px: int):
    """World (x, y) in metres -> the (row, col) of the pixel containing it (may be outside [0, px))."""
    res = resolution(px)
    col = np.floor((np.asarray(x) - X_MIN) / res).astype(int)
    row = np.floor((np.asarray(y) - Y_MIN) / res).astype(int)
    return row, col


def rotation_angle(rot: int, n_rotations: int) -> float:
    """Rotation index -> gripper yaw in radians, R rotations evenly over 360 degrees."""
    return 2 * np.pi * rot / n_rotations


def nearest_rotation(angle: float, n_rotations: int) -> int:
    """Yaw in radians -> nearest rotation index in [0, n_rotations)."""
    return int(np.round(angle / (2 * np.pi) * n_rotations)) % n_rotations


def in_workspace(x, y, margin: float = 0.0):
    """True where (x, y) lies inside the workspace shrunk by ``margin`` metres per side."""
    x, y = np.asarray(x), np.asarray(y)
    return (x >= X_MIN + margin) & (x <= X_MAX - margin) & (y >= Y_MIN + margin) & (y <= Y_MAX - margin)


def action_xy(n_rotations: int, px: int) -> np.ndarray:
    """(A, 2) metric (x, y) of every flattened action coordinate, A = R * px * px, order (rot, row, col)."""
    rows, cols = np.meshgrid(np.arange(px), np.arange(px), indexing="ij")
    x, y = pixel_to_world(rows, cols, px)
    xy = np.stack([x, y], axis=-1).reshape(1, px * px, 2)
    return np.broadcast_to(xy, (n_rotations, px * px, 2)).reshape(-1, 2).astype(np.float64)


def flat_index(rot: int, row: int, col: int, px: int) -> int:
    """(rot, row, col) -> flat action index in [0, R * px * px)."""
    return (int(rot) * px + int(row)) * px + int(col)


def unflat_index(index: int, px: int) -> tuple[int, int, int]:
    """Flat action index -> (rot, row, col)."""
    rot, rem = divmod(int(index), px * px)
    row, col = divmod(rem, px)
    return rot, row, col


def face_yaw(quat) -> float:
    """Yaw (rad, in [0, pi/2)) of a cube's side faces, from its [qx, qy, qz, qw] orientation.

    Takes whichever local axis is most horizontal-and-level (the two not pointing up) and
    returns its heading modulo 90 degrees, so it is meaningful whichever face the cube rests on."""
    x, y, z, w = np.asarray(quat, dtype=float) / np.linalg.norm(quat)
    rot = np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])
    side = np.argsort(np.abs(rot[2]))[0]  # the local axis with the smallest world-z component
    return float(np.arctan2(rot[1, side], rot[0, side]) % (np.pi / 2))
