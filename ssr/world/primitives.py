"""Grasp and place primitives for the floating parallel-jaw gripper.

The gripper base follows a target pose through a force-limited constraint, and the fingers are
force-limited prismatic motors, so a grasp holds a block only by contact and friction: a grasp
far off-centre or at a bad angle can miss, push the block away, or let it slip in transit.
The empty gripper is moved instantly (nothing to carry); a loaded gripper always moves through
the physics. Heights come from the heightmap, as a real robot's would.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ssr.core.geometry import pixel_to_world, resolution, rotation_angle, world_to_pixel
from ssr.world.scene import FINGER_TIP, HOME, MAX_OPENING, Scene

DESCEND_SPEED = 0.5     # m/s
TRANSIT_SPEED = 1.2     # m/s
BASE_FORCE = 40.0       # N, constraint force that drives the gripper base
GRASP_DEPTH = 0.03      # fingertips go this far below the local top surface
MIN_TIP_Z = 0.012       # fingertips never go closer to the table than this
PLACE_CLEARANCE = 0.012 # world.place_release=uniform: every placed block is let go this far above the
                        # surface under it (the default takes each task's place_release_m)
CLEAR_Z = 0.08          # approach/transit this far above the tallest thing in view
HELD_GAP_MIN = 0.004    # jaw gap (m) above which something is between the fingers


@dataclass
class GraspOutcome:
    success: bool
    block: int | None     # index into scene.block_ids of the held block
    hold_offset: float    # fingertip height above the held block's bottom (m), from the heightmap


def local_max_height(height: np.ndarray, x: float, y: float, half_window_m: float) -> float:
    """Max of ``height`` (px,px) metres in the square of half-side ``half_window_m`` around (x, y)."""
    px = height.shape[0]
    r, c = world_to_pixel(x, y, px)
    k = int(half_window_m / resolution(px))  # floor: never reach into a neighbour 1 cm away
    r0, r1 = max(0, r - k), min(px, r + k + 1)
    c0, c1 = max(0, c - k), min(px, c + k + 1)
    if r0 >= r1 or c0 >= c1:
        return 0.0
    return float(height[r0:r1, c0:c1].max())


class Gripper:
    """Drives the scene's gripper. ``held`` is the index of the block held, or None."""

    def __init__(self, scene: Scene, finger_force: float, block_size: float,
                 place_release_m: float = PLACE_CLEARANCE):
        self.s = scene
        self.p = scene.p
        self.finger_force = finger_force
        self.block_size = block_size
        self.place_release_m = float(place_release_m)  # block bottom above the surface at release
        self.pos = HOME.copy()
        self.yaw = 0.0
        self.held: int | None = None
        self.hold_offset = 0.0
        self.sim_steps = 0

    # ------------------------------------------------------------------ low level
    def _orn(self, yaw: float):
        return self.p.getQuaternionFromEuler([0, 0, yaw])

    def _drive(self, pos, yaw) -> None:
        self.p.changeConstraint(self.s.constraint, list(pos), jointChildFrameOrientation=self._orn(yaw),
                                maxForce=BASE_FORCE)

    def _step(self, n: int = 1) -> None:
        self.s.step(n)
        self.sim_steps += n

    def teleport(self, pos, yaw: float) -> None:
        """Move the EMPTY gripper instantly (there is nothing in it to carry)."""
        assert self.held is None, "a loaded gripper must move through the physics"
        g = self.s.gripper
        self.p.resetBasePositionAndOrientation(g, list(pos), self._orn(yaw))
        self.p.resetBaseVelocity(g, [0, 0, 0], [0, 0, 0])
        self._drive(pos, yaw)
        self.pos, self.yaw = np.asarray(pos, float), float(yaw)

    def move(self, pos, yaw: float | None = None, speed: float = TRANSIT_SPEED) -> None:
        """Move the base along a straight line at ``speed`` m/s, yaw interpolated, through the physics."""
        pos = np.asarray(pos, float)
        yaw = self.yaw if yaw is None else yaw
        dyaw = (yaw - self.yaw + np.pi) % (2 * np.pi) - np.pi
        dist = float(np.linalg.norm(pos - self.pos))
        n = max(2, int(np.ceil(max(dist / speed, abs(dyaw) / 3.0) * self.s.sim_hz)))
        start, yaw0 = self.pos.copy(), self.yaw
        for i in range(1, n + 1):
            f = i / n
            self._drive(start + f * (pos - start), yaw0 + f * dyaw)
            self._step()
        self._step(8)
        self.pos, self.yaw = pos, yaw0 + dyaw

    def set_fingers(self, opening: float, steps: int) -> None:
        """Drive both jaws toward a total gap of ``opening`` metres, force-limited, for ``steps`` steps."""
        q = float(np.clip(opening / 2, 0.0, MAX_OPENING / 2))
        self.p.setJointMotorControl2(self.s.gripper, 0, self.p.POSITION_CONTROL, targetPosition=q,
                                     force=self.finger_force, maxVelocity=0.25)
        self._step(steps)

    def jaw_gap(self) -> float:
        """Current gap between the finger inner faces (m)."""
        return float(sum(self.p.getJointState(self.s.gripper, j)[0] for j in (0, 1)))

    def block_between_fingers(self) -> int | None:
        """Index of a block touching both fingers, else None."""
        touching = []
        for link in (0, 1):
            ids = {c[2] for c in self.p.getContactPoints(bodyA=self.s.gripper, linkIndexA=link)}
            touching.append(ids)
        both = touching[0] & touching[1]
        for i, bid in enumerate(self.s.block_ids):
            if bid in both:
                return i
        return None

    # ------------------------------------------------------------------ primitives
    def grasp(self, x: float, y: float, yaw: float, height: np.ndarray) -> GraspOutcome:
        """Descend at (x, y) with jaws along yaw, close, lift, and carry the block home.

        height: (px,px) current heightmap (m), used for the descent depth and clearance."""
        top = local_max_height(height, x, y, self.block_size / 2)
        tip_z = max(top - GRASP_DEPTH, MIN_TIP_Z)
        clear = max(float(height.max()) + CLEAR_Z, tip_z + 0.1)
        self.set_fingers(MAX_OPENING, 0)
        self.p.resetJointState(self.s.gripper, 0, MAX_OPENING / 2)
        self.p.resetJointState(self.s.gripper, 1, MAX_OPENING / 2)
        self.teleport([x, y, clear + FINGER_TIP], yaw)
        self.move([x, y, tip_z + FINGER_TIP], speed=DESCEND_SPEED)
        self.set_fingers(0.0, int(0.25 * self.s.sim_hz))
        self.move([x, y, clear + FINGER_TIP], speed=DESCEND_SPEED)
        block = self.block_between_fingers() if self.jaw_gap() > HELD_GAP_MIN else None
        if block is None:
            self.set_fingers(MAX_OPENING, 10)
            self.teleport(HOME, 0.0)
            return GraspOutcome(False, None, 0.0)
        self.held = block
        self.hold_offset = tip_z - max(top - self.block_size, 0.0)
        self.move(HOME, 0.0)
        if self.block_between_fingers() is None:  # slipped out on the way
            self.held = None
            self.set_fingers(MAX_OPENING, 10)
            self.teleport(HOME, 0.0)
            return GraspOutcome(False, None, 0.0)
        return GraspOutcome(True, block, self.hold_offset)

    def place(self, x: float, y: float, yaw: float, height: np.ndarray) -> bool:
        """Carry the held block above (x, y), lower it until its bottom is ``place_release_m`` above
        the surface there (as read from the heightmap), release, retreat.

        Returns False (and does not move) when nothing is held."""
        if self.held is None:
            return False
        # The centre of the footprint only: a neighbour's corner 1 cm away must not make the
        # block drop from its height.
        under = local_max_height(height, x, y, self.block_size / 2 - 0.01)
        tip_z = under + self.place_release_m + self.hold_offset
        clear = max(float(height.max()) + CLEAR_Z + self.block_size, tip_z + 0.1)
        self.move([self.pos[0], self.pos[1], clear + FINGER_TIP])
        self.move([x, y, clear + FINGER_TIP], yaw)
        self.move([x, y, tip_z + FINGER_TIP], speed=DESCEND_SPEED)
        self.set_fingers(MAX_OPENING, int(0.2 * self.s.sim_hz))
        self.held = None
        self.move([x, y, clear + FINGER_TIP], speed=DESCEND_SPEED)
        self.teleport(HOME, 0.0)
        return True


def action_pose(row: int, col: int, rot: int, n_rotations: int, px: int) -> tuple[float, float, float]:
    """Heightmap action -> (x, y, yaw): the pixel centre and the gripper yaw (rad).

    At yaw 0 the jaws close along world x; yaw turns counter-clockwise about +z."""
    x, y = pixel_to_world(row, col, px)
    return float(x), float(y), rotation_angle(rot, n_rotations)
