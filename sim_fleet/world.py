"""One robot's physics world: a pybullet client (DIRECT) with a home's floor, clutter and objects.

Each simulated robot owns one World, so robots never share a physics client. Objects of the home
are loaded once and re-scattered for each new scene.
"""

from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import cv2
import numpy as np
import pybullet as p
import pybullet_data

from sim_fleet.camera import Camera, CameraPose
from sim_fleet.gripper import LIFT_Z, Gripper
from sim_fleet.homes import HomeSpec, floor_texture

TIME_STEP = 1.0 / 120.0
SCATTER_HALF_M = 0.13  # objects land within this distance of the camera's target point
SUCCESS_RISE_M = 0.1  # an object this much higher after the lift was grasped
# An object moving slower than this (m/s, rad/s) is at rest: what the camera sees is what the grasp meets.
REST_SPEED = 0.01
REST_SPIN = 0.1
MAX_SETTLE_STEPS = 480  # 4 simulated seconds: a body still rolling then is left as it is


class World:
    def __init__(
        self, home: HomeSpec, seed: int, image_size: int, objects_per_scene: tuple[int, int] = (3, 5)
    ) -> None:
        self.home = home
        self.image_size = image_size
        self.objects_per_scene = objects_per_scene
        self.rng = np.random.default_rng(seed)
        self.client = p.connect(p.DIRECT)
        c = dict(physicsClientId=self.client)
        p.setAdditionalSearchPath(pybullet_data.getDataPath(), **c)
        p.setGravity(0, 0, -9.81, **c)
        p.setTimeStep(TIME_STEP, **c)
        p.setPhysicsEngineParameter(numSolverIterations=10, deterministicOverlappingPairs=1, **c)
        self.floor = p.loadURDF("plane.urdf", **c)
        p.changeDynamics(self.floor, -1, lateralFriction=0.8, **c)
        self._texture_floor()
        self.clutter_ids: list[int] = []
        self.objects = [
            p.loadURDF(
                os.path.join("random_urdfs", f"{i:03d}", f"{i:03d}.urdf"),
                _parking(k),
                globalScaling=home.object_scale,
                **c,
            )
            for k, i in enumerate(home.object_ids)
        ]
        # Mass and inertia as the URDF gives them: setting the mass again would make pybullet
        # recompute the inertia from the collision shape (about a third of the URDF's).
        self.dynamics = {body: p.getDynamicsInfo(body, -1, **c)[:3:2] for body in self.objects}
        for body in self.objects:
            p.changeDynamics(
                body, -1, lateralFriction=1.0, rollingFriction=0.001, spinningFriction=0.001, **c
            )
        self._park_all()
        self.gripper = Gripper(self.client)
        self.camera: Camera | None = None
        self.in_scene: list[int] = []
        self.base_pose = (0.0, 0.0, 0.0)
        self.light = dict(
            lightDirection=list(home.light_direction),
            lightColor=list(home.light_color),
            lightAmbientCoeff=home.light_ambient,
            lightDiffuseCoeff=home.light_diffuse,
            lightSpecularCoeff=0.1,
        )

    def _texture_floor(self) -> None:
        c = dict(physicsClientId=self.client)
        texture = floor_texture(self.home)
        folder = Path(tempfile.gettempdir()) / "fleet-textures"
        folder.mkdir(exist_ok=True)
        path = folder / f"{self.home.home_id}-{self.home.seed_material:x}.png"
        if not path.exists():
            tmp = path.with_suffix(f".{os.getpid()}.png")
            cv2.imwrite(str(tmp), cv2.cvtColor(texture, cv2.COLOR_RGB2BGR))
            os.replace(tmp, path)
        p.changeVisualShape(
            self.floor, -1, textureUniqueId=p.loadTexture(str(path), **c), rgbaColor=[1, 1, 1, 1], **c
        )

    def step(self, n: int) -> None:
        for _ in range(n):
            p.stepSimulation(physicsClientId=self.client)

    def new_scene(self) -> None:
        """Move the base within its 2 m area, lay out clutter, scatter a few objects in view."""
        c = dict(physicsClientId=self.client)
        bx, by = self.rng.uniform(-1.0, 1.0, 2)
        yaw = float(self.rng.uniform(-math.pi, math.pi))
        self.base_pose = (float(bx), float(by), yaw)
        self.camera = Camera(
            CameraPose.mounted((bx, by), yaw, self.home.camera_height_m, self.home.camera_tilt_deg),
            self.image_size,
            self.image_size,
        )
        centre = np.array(self.camera.pose.target[:2])
        rot = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
        for body in self.clutter_ids:
            p.removeBody(body, **c)
        self.clutter_ids = []
        for x, y, w, h, r, g, b in self.home.clutter:
            shape = p.createVisualShape(
                p.GEOM_BOX, halfExtents=[w / 2, h / 2, 0.001], rgbaColor=[r, g, b, 1], **c
            )
            pos = centre + rot @ np.array([x, y])
            self.clutter_ids.append(
                p.createMultiBody(
                    0, -1, shape, [pos[0], pos[1], 0.001], p.getQuaternionFromEuler([0, 0, yaw]), **c
                )
            )
        self.gripper.park()
        self._park_all()
        lo, hi = self.objects_per_scene
        chosen = self.rng.choice(len(self.objects), size=int(self.rng.integers(lo, hi + 1)), replace=False)
        self.in_scene = [self.objects[i] for i in chosen]
        for k, body in enumerate(self.in_scene):
            mass, inertia = self.dynamics[body]
            p.changeDynamics(body, -1, mass=mass, localInertiaDiagonal=inertia, **c)
            xy = centre + self.rng.uniform(-SCATTER_HALF_M, SCATTER_HALF_M, 2)
            orn = p.getQuaternionFromEuler([0, 0, float(self.rng.uniform(-math.pi, math.pi))])
            p.resetBasePositionAndOrientation(body, [xy[0], xy[1], 0.06 + 0.1 * k], orn, **c)
            p.resetBaseVelocity(body, [0, 0, 0], [0, 0, 0], **c)
        self.settle()

    def _park_all(self) -> None:
        """Every object out of the scene, static (mass 0): parked objects cost the physics nothing."""
        c = dict(physicsClientId=self.client)
        for k, body in enumerate(self.objects):
            p.changeDynamics(body, -1, mass=0.0, **c)
            p.resetBasePositionAndOrientation(body, _parking(k), [0, 0, 0, 1], **c)

    def settle(self) -> int:
        """Step until every object in the scene is at rest; returns the steps taken.

        A picture taken while something still falls or rolls shows a scene the grasp never
        meets: its outcome would depend on what the camera cannot see.
        """
        c = dict(physicsClientId=self.client)
        taken = 0
        while taken < MAX_SETTLE_STEPS:
            self.step(8)
            taken += 8
            speeds = [p.getBaseVelocity(b, **c) for b in self.in_scene]
            if all(
                np.linalg.norm(lin) < REST_SPEED and np.linalg.norm(ang) < REST_SPIN for lin, ang in speeds
            ):
                break
        return taken

    def render(self) -> tuple[np.ndarray, np.ndarray, list[tuple[float, float, float, float]]]:
        """RGB, depth and the boxes of the objects in view (the sim's own simple detector)."""
        assert self.camera is not None
        rgb, depth, seg = self.camera.render(self.client, self.light)
        boxes = []
        for body in self.in_scene:
            vs, us = np.nonzero((seg & ((1 << 24) - 1)) == body)
            if len(us) >= 4:
                boxes.append((float(us.min()), float(vs.min()), float(us.max() + 1), float(vs.max() + 1)))
        return rgb, depth, boxes

    def grasp_at(self, x: float, y: float, yaw: float, *, settle: bool) -> bool:
        """Execute the planar grasp at world (x, y); True when an object rose clear of the floor.

        `settle`: let what the grasp moved or dropped come to rest, for the next picture of this
        scene. Without one (the scene is replaced next, or the physics restored) the steps are
        saved: settling after every grasp was about a fifth of a collecting robot's physics. Not
        bit for bit the same as settling: the physics' history leaks into the next scene by
        micrometres of depth (its pictures and outcomes were the same in a check of 10 grasps).
        """
        c = dict(physicsClientId=self.client)
        before = {b: p.getBasePositionAndOrientation(b, **c)[0][2] for b in self.in_scene}
        self.gripper.grasp(x, y, yaw, self.step)
        lifted = [
            b
            for b in self.in_scene
            if p.getBasePositionAndOrientation(b, **c)[0][2] - before[b] > SUCCESS_RISE_M
        ]
        success = bool(lifted) and all(
            p.getBasePositionAndOrientation(b, **c)[0][2] < LIFT_Z + 0.1 for b in lifted
        )
        self.gripper.park()
        if settle:
            self.settle()
        return success

    @contextmanager
    def saved(self) -> Iterator[None]:
        """Whatever the physics does inside is undone on leaving (pybullet saveState/restoreState)."""
        state = p.saveState(physicsClientId=self.client)
        try:
            yield
        finally:
            p.restoreState(state, physicsClientId=self.client)
            p.removeState(state, physicsClientId=self.client)

    def close(self) -> None:
        if self.client >= 0:
            p.disconnect(physicsClientId=self.client)
            self.client = -1


def _parking(k: int) -> list[float]:
    """Where unused objects wait: on the floor, far from the scene and from each other (cheap to simulate)."""
    return [30.0 + 0.5 * k, 30.0, 0.1]
