"""Building valid wire messages for tests."""

from __future__ import annotations

import uuid

import numpy as np

from fleet.protocol import Battery, Episode, Grasp, Heartbeat, RobotState
from fleet.protocol.messages import encode_png


def make_episode(
    robot_id: str = "r1", home_id: str = "home-a", size: int = 64, seed: int = 0, **overrides: object
) -> Episode:
    rng = np.random.default_rng(seed)
    rgb = rng.integers(0, 256, (size, size, 3), dtype=np.uint8)
    fields: dict[str, object] = dict(
        episode_id=str(uuid.UUID(int=int(rng.integers(0, 2**63)) | (1 << 70), version=4)),
        robot_id=robot_id,
        home_id=home_id,
        time=1000.0,
        image_png=encode_png(rgb),
        image_width=size,
        image_height=size,
        grasp=Grasp(u=size / 2, v=size / 3, theta_deg=-90.0, angle_bin=0),
        success=False,
        battery=Battery(base=0.8, computer=0.9),
        base_pose=(0.0, 0.0, 0.0),
    )
    fields.update(overrides)
    return Episode(**fields)


def make_heartbeat(robot_id: str = "r1", **overrides: object) -> Heartbeat:
    fields: dict[str, object] = dict(
        robot_id=robot_id,
        time=1000.0,
        battery=Battery(base=0.7, computer=0.6),
        state=RobotState.IDLE,
        home_id="home-a",
    )
    fields.update(overrides)
    return Heartbeat(**fields)


def new_id() -> str:
    return str(uuid.uuid4())
