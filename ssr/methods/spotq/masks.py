"""SPOT-Q safe-action masks (``docs/original_protocol.md`` §5, "Masks").

A mask says where a primitive may act on the heightmap; it is the same for every rotation.
Object pixels are those higher than ``OBJECT_HEIGHT_M`` above the table.

- grasp: object pixels dilated by a 3x3 square (the original's ``ceil(0 / res) = 0`` kernel,
  which OpenCV treats as its default 3x3 rectangle).
- place: object pixels dilated by a square kernel whose SIDE is ``k = ceil(place_dilation_m / res)``
  pixels, as in the original (``kernel = ones((k, k))`` passed to ``cv2.dilate``; checked against
  the public source: the metric value is the kernel width, not a radius). Here the kernel is made
  odd and centred, radius ``max(1, k // 2)``, so the mask is symmetric; at 2 mm/px 0.05 m gives
  the original's 25 x 25 kernel (12 px = 2.4 cm around the blocks), at 7 mm/px (64 px) a 9 x 9 one.
  A dilation of 0.0 gives the same 3x3 square as grasp (stack).
- place with ``place_dilation_m=None``: no mask at all (the SSR-era code does not mask unstack
  places), so every pixel is allowed.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.ndimage import binary_dilation

from ssr.core.geometry import PRIMITIVES, resolution

OBJECT_HEIGHT_M = 0.02  # a pixel higher than this holds an object


def dilation_radius_px(place_dilation_m: float, px: int) -> int:
    """Place-mask dilation radius in pixels (>= 1) on a ``px``-wide heightmap.

    The original kernel side is ``k = ceil(place_dilation_m / res)`` with ``res = 0.448 / px`` m;
    the radius is ``max(1, k // 2)`` (0 m gives 1, a 3x3 square).
    """
    if place_dilation_m < 0:
        raise ValueError(f"place_dilation_m={place_dilation_m} must be >= 0 or None")
    # Round away float noise first so 0.05 m at exactly 2 mm/px is 25 px, not 26.
    side = math.ceil(round(place_dilation_m / resolution(px), 9))
    return max(1, side // 2)


def action_mask(height: np.ndarray, primitive: str, place_dilation_m: float | None, px: int) -> np.ndarray:
    """Where ``primitive`` may act, as a (px, px) bool array (True = allowed).

    height: (px, px) float heights above the table in metres (``Observation.height``).
    primitive: "grasp" or "place".
    place_dilation_m: the task's place dilation (``conf/task/<task>.yaml``); None = no place mask.
        Ignored for grasps.
    px: heightmap side in pixels; must match ``height``.

    An empty mask (no object pixel: an empty table, or every block out of view) is returned as
    all True. The mask exists to keep the learner off obviously useless actions, not to leave it
    with no action at all: a masked argmax over nothing is undefined, and the trainer and
    policies must still act (and the world then ends or resets the trial).
    """
    h = np.asarray(height)
    if h.shape != (px, px):
        raise ValueError(f"height must have shape ({px}, {px}); got {h.shape}")
    if primitive not in PRIMITIVES:
        raise ValueError(f"unknown primitive {primitive!r}; valid: {', '.join(PRIMITIVES)}")
    if primitive == "place" and place_dilation_m is None:
        return np.ones((px, px), dtype=bool)
    radius = 1 if primitive == "grasp" else dilation_radius_px(place_dilation_m, px)
    objects = h > OBJECT_HEIGHT_M
    if not objects.any():
        return np.ones((px, px), dtype=bool)
    kernel = np.ones((2 * radius + 1, 2 * radius + 1), dtype=bool)
    return binary_dilation(objects, structure=kernel)
