"""What aiming a grasp at the floor under its pixel, instead of at the surface the pixel shows,
would cost in each home: the parallax of a tilted camera, in image pixels.

    .venv/bin/python bench/parallax.py                 # homes 1-6 of seed 0, 20 scenes each
    .venv/bin/python bench/parallax.py --seed 1 --scenes 60

For the random policy's grasp pixels, the surface point the pixel shows comes from the exact
depth; the floor point is where the pixel's ray meets the floor. A gripper sent down over the
floor point meets objects at the height of that surface where the pixel `floor_to_pixel(floor
point, surface height)` shows them: its offset from the commanded pixel is the shift a floor-aiming
robot would make in that home whatever its calibration (the simulator aimed so until the depth
aim in sim_fleet/robot.py; docs/learning.md, section 17). Printed per home beside its camera's
tilt: the mean offset (du, dv) and its mean length, on object pixels and over all grasps.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

from agent.policy import RandomGraspPolicy
from sim_fleet.bias import RobotBias
from sim_fleet.homes import make_home
from sim_fleet.robot import SimRobot, SimRobotConfig


def floor_aim_offsets(home_id: str, seed: int, scenes: int) -> tuple[float, float, np.ndarray, np.ndarray]:
    """The home's camera tilt and height, and the floor aim's pixel offsets: on objects, and all."""
    home = make_home(home_id, seed)
    config = SimRobotConfig(seed=seed, scene_every=1, depth_noise_m=0.0, depth_dropout=0.0)
    robot = SimRobot("r", home, RobotBias(), config=config)
    policy = RandomGraspPolicy(seed)
    on_objects, every = [], []
    try:
        for _ in range(scenes):
            obs = robot.observe()
            cam = robot.world.camera
            _, _, seg = cam.render(robot.world.client, robot.world.light)
            for _ in range(10):
                choice = policy.choose(obs, "r")
                u, v = choice.u, choice.v
                i, j = int(v), int(u)
                surface = cam.pixel_to_point(u, v, float(obs.depth[i, j]))
                floor = cam.pixel_to_floor(u, v)
                offset = np.subtract(cam.floor_to_pixel(floor, float(surface[2])), (u, v))
                every.append(offset)
                if (seg[i, j] & ((1 << 24) - 1)) in robot.world.in_scene:
                    on_objects.append(offset)
    finally:
        robot.close()
    return home.camera_tilt_deg, home.camera_height_m, np.array(on_objects), np.array(every)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seed", type=int, default=0, help="seed of the homes")
    ap.add_argument("--homes", type=int, default=6, help="homes home-1 ... home-N")
    ap.add_argument("--scenes", type=int, default=20, help="scenes per home, 10 random grasps each")
    args = ap.parse_args()
    print(f"the floor aim's offset from the commanded pixel (px; v down), seed {args.seed}:")
    for k in range(1, args.homes + 1):
        tilt, height, objects, every = floor_aim_offsets(f"home-{k}", args.seed, args.scenes)
        mean_o, mean_a = objects.mean(axis=0), every.mean(axis=0)
        print(
            f"  home-{k}: tilt {tilt:4.1f} deg, camera {height:.2f} m | on objects ({len(objects)}): "
            f"mean ({mean_o[0]:+.1f}, {mean_o[1]:+.1f}), length {np.linalg.norm(objects, axis=1).mean():.1f}"
            f" | all grasps ({len(every)}): mean ({mean_a[0]:+.1f}, {mean_a[1]:+.1f})"
        )


if __name__ == "__main__":
    main()
