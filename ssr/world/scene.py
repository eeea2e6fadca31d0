"""PyBullet scene: a table, four coloured 5 cm cubes and a floating parallel-jaw gripper.

Everything is built programmatically in one DIRECT client per :class:`Scene`. Nothing ever
welds a block to the gripper: a grasp holds a block only through finger contact and friction.

Friction: Bullet multiplies the two bodies' lateral friction coefficients. Fingers and table
have coefficient 1.0 and blocks ``friction`` (0.5 by default), so a finger-block or
table-block contact has mu = 0.5 and a block-block contact mu = 0.25.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as pb
from pybullet_utils.bullet_client import BulletClient

BLOCK_COLORS = {  # Tableau palette, as in the original (docs/original_protocol.md §7)
    "red": (255, 87, 89),
    "blue": (78, 121, 167),
    "green": (89, 161, 79),
    "yellow": (237, 201, 72),
}
TABLE_RGB = (110, 110, 110)
HOME = np.array([0.0, 0.42, 0.45])  # outside the camera's view (workspace y <= 0.224)

# Gripper geometry (metres). Local frame: z up, jaws close along local +-x.
# Long fingers keep the palm above neighbouring 2-block stacks during a grasp.
MAX_OPENING = 0.09                   # jaw gap when fully open (a cube's diagonal is 0.071)
FINGER_HALF = (0.006, 0.012, 0.045)  # thickness along x, width along y, length along z
PALM_HALF = (MAX_OPENING / 2 + 2 * FINGER_HALF[0], 0.015, 0.008)
FINGER_DROP = PALM_HALF[2] + FINGER_HALF[2]  # finger centre below the palm centre
FINGER_TIP = FINGER_DROP + FINGER_HALF[2]    # palm centre -> fingertip, along -z
FINGER_FRICTION = 1.0


@dataclass
class BlockSpec:
    color: str
    size: float
    friction: float
    mass: float


class Scene:
    """Owns one PyBullet DIRECT client and the bodies in it.

    Attributes: ``p`` (the client), ``block_ids`` (list of 4 body ids, colour order
    red, blue, green, yellow), ``gripper`` (body id), ``constraint`` (gripper base constraint).
    """

    def __init__(self, sim_hz: int = 240, solver_iterations: int = 50):
        self.p = BulletClient(connection_mode=pb.DIRECT)
        self.sim_hz = sim_hz
        self.solver_iterations = solver_iterations
        self.block_ids: list[int] = []
        self.block_specs: list[BlockSpec] = []
        self.gripper = -1
        self.constraint = -1

    # ------------------------------------------------------------------ building
    def build(self, blocks: list[BlockSpec]) -> None:
        """Reset the simulation and create the table, the blocks (parked off-table) and the gripper."""
        p = self.p
        p.resetSimulation()
        p.setGravity(0, 0, -9.8)
        p.setPhysicsEngineParameter(fixedTimeStep=1.0 / self.sim_hz, numSolverIterations=self.solver_iterations,
                                    deterministicOverlappingPairs=1)
        table_col = p.createCollisionShape(pb.GEOM_BOX, halfExtents=[0.6, 0.6, 0.05])
        table_vis = p.createVisualShape(pb.GEOM_BOX, halfExtents=[0.6, 0.6, 0.05],
                                        rgbaColor=[c / 255 for c in TABLE_RGB] + [1])
        self.table = p.createMultiBody(0, table_col, table_vis, basePosition=[0, 0, -0.05])
        p.changeDynamics(self.table, -1, lateralFriction=1.0)
        self.block_ids, self.block_specs = [], list(blocks)
        for k, spec in enumerate(blocks):
            half = [spec.size / 2] * 3
            col = p.createCollisionShape(pb.GEOM_BOX, halfExtents=half)
            vis = p.createVisualShape(pb.GEOM_BOX, halfExtents=half,
                                      rgbaColor=[c / 255 for c in BLOCK_COLORS[spec.color]] + [1])
            bid = p.createMultiBody(spec.mass, col, vis, basePosition=[1.0 + 0.2 * k, 1.0, spec.size / 2])
            p.changeDynamics(bid, -1, lateralFriction=spec.friction, rollingFriction=1e-4, spinningFriction=1e-3,
                             restitution=0.0, linearDamping=0.04, angularDamping=0.04)
            self.block_ids.append(bid)
        self._build_gripper()

    def _build_gripper(self) -> None:
        p = self.p
        palm_col = p.createCollisionShape(pb.GEOM_BOX, halfExtents=PALM_HALF)
        palm_vis = p.createVisualShape(pb.GEOM_BOX, halfExtents=PALM_HALF, rgbaColor=[0.2, 0.2, 0.2, 1])
        fcol = p.createCollisionShape(pb.GEOM_BOX, halfExtents=FINGER_HALF)
        fvis = p.createVisualShape(pb.GEOM_BOX, halfExtents=FINGER_HALF, rgbaColor=[0.3, 0.3, 0.3, 1])
        # Finger joint q in [0, MAX_OPENING/2]: the inner face sits at x = +-q, so q = 0 is closed.
        self.gripper = p.createMultiBody(
            baseMass=0.5, baseCollisionShapeIndex=palm_col, baseVisualShapeIndex=palm_vis,
            basePosition=HOME.tolist(),
            linkMasses=[0.05, 0.05], linkCollisionShapeIndices=[fcol, fcol], linkVisualShapeIndices=[fvis, fvis],
            linkPositions=[[FINGER_HALF[0], 0, -FINGER_DROP], [-FINGER_HALF[0], 0, -FINGER_DROP]],
            linkOrientations=[[0, 0, 0, 1]] * 2,
            linkInertialFramePositions=[[0, 0, 0]] * 2, linkInertialFrameOrientations=[[0, 0, 0, 1]] * 2,
            linkParentIndices=[0, 0], linkJointTypes=[pb.JOINT_PRISMATIC] * 2,
            linkJointAxis=[[1, 0, 0], [-1, 0, 0]])
        for j in (0, 1):
            p.changeDynamics(self.gripper, j, lateralFriction=FINGER_FRICTION, spinningFriction=1e-3,
                             jointLowerLimit=0.0, jointUpperLimit=MAX_OPENING / 2)
            p.resetJointState(self.gripper, j, MAX_OPENING / 2)
        p.changeDynamics(self.gripper, -1, linearDamping=0.0, angularDamping=0.0)
        # The jaws are mechanically coupled, as in a real parallel gripper: finger 1 mirrors
        # finger 0 through a gear constraint (ratio -1 in PyBullet's sign convention), and only
        # finger 0 is motorised. Independent fingers would let a held block sit off-centre.
        gear = p.createConstraint(self.gripper, 0, self.gripper, 1, jointType=pb.JOINT_GEAR, jointAxis=[1, 0, 0],
                                  parentFramePosition=[0, 0, 0], childFramePosition=[0, 0, 0])
        p.changeConstraint(gear, gearRatio=-1, maxForce=500, erp=0.5)
        p.setJointMotorControl2(self.gripper, 1, pb.VELOCITY_CONTROL, force=0)
        self.constraint = p.createConstraint(self.gripper, -1, -1, -1, pb.JOINT_FIXED, [0, 0, 0], [0, 0, 0],
                                             HOME.tolist())

    # ------------------------------------------------------------------ state
    def block_poses(self) -> np.ndarray:
        """(n_blocks, 7) [x, y, z, qx, qy, qz, qw] of block centres, world frame (m)."""
        out = np.zeros((len(self.block_ids), 7))
        for i, bid in enumerate(self.block_ids):
            pos, orn = self.p.getBasePositionAndOrientation(bid)
            out[i, :3], out[i, 3:] = pos, orn
        return out

    def block_speeds(self) -> np.ndarray:
        """(n_blocks,) linear speed of each block (m/s)."""
        return np.array([np.linalg.norm(self.p.getBaseVelocity(b)[0]) for b in self.block_ids])

    def set_block_pose(self, i: int, pos, orn) -> None:
        self.p.resetBasePositionAndOrientation(self.block_ids[i], list(pos), list(orn))
        self.p.resetBaseVelocity(self.block_ids[i], [0, 0, 0], [0, 0, 0])

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            self.p.stepSimulation()

    def settle(self, max_s: float = 2.0, speed_eps: float = 5e-3) -> float:
        """Step until every block moves slower than ``speed_eps`` m/s, at most ``max_s`` sim seconds.

        Returns the simulated time spent (s)."""
        steps = 0
        while steps < max_s * self.sim_hz:
            self.step(12)
            steps += 12
            if np.all(self.block_speeds() < speed_eps):
                break
        return steps / self.sim_hz

    def close(self) -> None:
        try:
            self.p.disconnect()
        except pb.error:
            pass
