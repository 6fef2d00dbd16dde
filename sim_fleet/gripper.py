"""A crude parallel-jaw gripper: a palm held by a fixed constraint and two prismatic fingers.

The grasp is the paper's planar primitive: above the point at angle yaw, descend to a fixed
height, close, lift.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import pybullet as p

PALM_HALF = (0.015, 0.08, 0.01)
FINGER_HALF = (0.012, 0.006, 0.045)
# Fingers start this far from the palm centre: 5.6 cm between their inner faces. Narrower than
# most objects are long, so a grasp must close across an object's short side: its outcome depends
# on the angle against what the camera sees, and a random grasp succeeds about as rarely as the
# paper's random grasps in homes (bench/sim.py).
FINGER_Y = 0.034
FINGER_TRAVEL = FINGER_Y - 0.004
PARK = (5.0, 5.0, 1.0)
# Palm height at the bottom of the descent: finger tips about 1 cm above the floor.
GRASP_PALM_Z = 0.01 + 2 * FINGER_HALF[2] + PALM_HALF[2]
APPROACH_Z = 0.25
LIFT_Z = 0.3


class Gripper:
    def __init__(self, client: int) -> None:
        self.client = client
        c = dict(physicsClientId=client)
        palm = p.createCollisionShape(p.GEOM_BOX, halfExtents=PALM_HALF, **c)
        finger = p.createCollisionShape(p.GEOM_BOX, halfExtents=FINGER_HALF, **c)
        palm_v = p.createVisualShape(p.GEOM_BOX, halfExtents=PALM_HALF, rgbaColor=[0.2, 0.2, 0.2, 1], **c)
        finger_v = p.createVisualShape(p.GEOM_BOX, halfExtents=FINGER_HALF, rgbaColor=[0.3, 0.3, 0.3, 1], **c)
        drop = -(PALM_HALF[2] + FINGER_HALF[2])
        self.body = p.createMultiBody(
            baseMass=0.5,
            baseCollisionShapeIndex=palm,
            baseVisualShapeIndex=palm_v,
            basePosition=PARK,
            linkMasses=[0.05, 0.05],
            linkCollisionShapeIndices=[finger, finger],
            linkVisualShapeIndices=[finger_v, finger_v],
            linkPositions=[[0, FINGER_Y, drop], [0, -FINGER_Y, drop]],
            linkOrientations=[[0, 0, 0, 1]] * 2,
            linkInertialFramePositions=[[0, 0, 0]] * 2,
            linkInertialFrameOrientations=[[0, 0, 0, 1]] * 2,
            linkParentIndices=[0, 0],
            linkJointTypes=[p.JOINT_PRISMATIC] * 2,
            linkJointAxis=[[0, -1, 0], [0, 1, 0]],
            **c,
        )
        for link in (0, 1):
            p.changeDynamics(self.body, link, lateralFriction=1.0, spinningFriction=0.01, **c)
        self.hold = p.createConstraint(self.body, -1, -1, -1, p.JOINT_FIXED, [0, 0, 0], [0, 0, 0], PARK, **c)
        self.park()

    def _set_fingers(self, opening: float, force: float = 40.0) -> None:
        for link in (0, 1):
            p.setJointMotorControl2(
                self.body,
                link,
                p.POSITION_CONTROL,
                targetPosition=opening,
                force=force,
                maxVelocity=0.5,
                physicsClientId=self.client,
            )

    def park(self) -> None:
        c = dict(physicsClientId=self.client)
        p.resetBasePositionAndOrientation(self.body, PARK, [0, 0, 0, 1], **c)
        p.changeConstraint(self.hold, PARK, [0, 0, 0, 1], maxForce=500, **c)
        for link in (0, 1):
            p.resetJointState(self.body, link, 0.0, **c)
        self._set_fingers(0.0)

    def grasp(self, x: float, y: float, yaw: float, step: Callable[[int], None]) -> None:
        """Descend at (x, y) with the fingers closing across `yaw`, close, lift. Leaves it lifted."""
        c = dict(physicsClientId=self.client)
        # The fingers close along the palm's y axis; turn it onto the grasp direction.
        orn = p.getQuaternionFromEuler([0, 0, yaw - math.pi / 2])
        p.resetBasePositionAndOrientation(self.body, [x, y, APPROACH_Z], orn, **c)
        for link in (0, 1):
            p.resetJointState(self.body, link, 0.0, **c)
        self._set_fingers(0.0)
        for z in _ramp(APPROACH_Z, GRASP_PALM_Z, 16):
            p.changeConstraint(self.hold, [x, y, z], orn, maxForce=300, **c)
            step(1)
        step(4)
        self._set_fingers(FINGER_TRAVEL)
        step(30)
        for z in _ramp(GRASP_PALM_Z, LIFT_Z, 24):
            p.changeConstraint(self.hold, [x, y, z], orn, maxForce=300, **c)
            step(1)
        step(12)


def _ramp(a: float, b: float, n: int) -> list[float]:
    return [a + (b - a) * (i + 1) / n for i in range(n)]
