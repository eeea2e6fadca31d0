"""Top-down orthographic colour and height maps of the workspace (TinyRenderer, CPU).

The projection covers exactly the 0.448 m workspace, so image pixel centres coincide with the
heightmap pixel centres of :mod:`ssr.core.geometry` (checked by tests/test_world.py).

TinyRenderer trap (docs/library_notes.md): it reads near/far out of the projection
matrix as if it were a perspective one (near = P[14]/(P[10]-1), far = P[14]/(P[10]+1)), and
culls everything when ``far - near > 2``. So the eye sits 1 m above the table with near 0.01 and
far 1.5, and depth is linearised with the perspective formula using the *extracted* planes,
which is exact.
"""
from __future__ import annotations

import numpy as np
import pybullet as pb

from ssr.core.geometry import SIDE_M

EYE_Z = 1.0
NEAR, FAR = 0.01, 1.5
LIGHT_DIR = [0.3, -0.4, 1.0]


def _ortho(half: float, near: float, far: float) -> list[float]:
    """Column-major 4x4 glOrtho matrix for a square of side 2*half."""
    m = np.array([
        [1 / half, 0, 0, 0],
        [0, 1 / half, 0, 0],
        [0, 0, -2 / (far - near), -(far + near) / (far - near)],
        [0, 0, 0, 1],
    ])
    return m.T.reshape(-1).tolist()


class HeightmapCamera:
    """Renders (color (px,px,3) uint8, height (px,px) float32 metres above the table).

    Row r of the outputs is world y increasing, column c is world x increasing
    (the geometry contract); ``offset_xy`` shifts the camera (the shifted env's extrinsic error).
    """

    def __init__(self, px: int, offset_xy=(0.0, 0.0)):
        self.px = px
        self.offset = np.asarray(offset_xy, dtype=float)
        # TinyRenderer samples each pixel at its corner, not its centre (measured: coverage was
        # shifted by half a pixel); move the camera half a pixel so samples land on the centres.
        cx, cy = self.offset + 0.5 * SIDE_M / px
        eye, target = [cx, cy, EYE_Z], [cx, cy, 0.0]
        self.view = pb.computeViewMatrix(eye, target, [0, 1, 0])
        self.proj = _ortho(SIDE_M / 2, NEAR, FAR)
        # The planes TinyRenderer actually uses, read back the way it reads them.
        self._near = self.proj[14] / (self.proj[10] - 1)
        self._far = self.proj[14] / (self.proj[10] + 1)

    def render(self, client) -> tuple[np.ndarray, np.ndarray]:
        _, _, rgba, depth, _ = client.getCameraImage(
            self.px, self.px, viewMatrix=self.view, projectionMatrix=self.proj,
            renderer=pb.ER_TINY_RENDERER, shadow=0, lightDirection=LIGHT_DIR,
            flags=pb.ER_NO_SEGMENTATION_MASK)
        rgba = np.asarray(rgba, dtype=np.uint8).reshape(self.px, self.px, 4)
        depth = np.asarray(depth, dtype=np.float64).reshape(self.px, self.px)
        dist = self._far * self._near / (self._far - (self._far - self._near) * depth)
        height = np.clip(EYE_Z - dist, 0.0, None).astype(np.float32)
        # Image row 0 is the top of the picture, i.e. world +y: flip so rows increase with y.
        return np.ascontiguousarray(rgba[::-1, :, :3]), np.ascontiguousarray(height[::-1])
