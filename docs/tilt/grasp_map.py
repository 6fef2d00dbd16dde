"""Where on an object's silhouette a grasp succeeds, at a camera tilt: the simulator's own answer.

    .venv/bin/python docs/tilt/grasp_map.py 2 40     # tilt in degrees, scenes
    .venv/bin/python docs/tilt/grasp_map.py 22 40

An accurate robot (no bias, no jitter; its depth sensor's noise on) in home-1 of seed 0, its camera
tilted as asked. For each object whose visible silhouette lies at least 12 px inside the image,
grasps are tried (in saved physics states, undone after) at the silhouette's centroid moved by -8
to +8 px along the image's v axis, and apart along its u axis, at four angles; a point counts as a
success when one of them lifts an object. Each object hides a strip of floor on its side away
from the camera's nadir, so a grasp just past it on that side reaches the floor beyond: from a
tilt of half the view's height (15 degrees), where the nadir leaves the image, every object hides
floor above it and the map leans towards +v (docs/learning.md, section 19). The lean is measured
per object, as its success 4 to 8 px below the centroid minus 4 to 8 px above it, and the same
along u (right minus left), with a 95% bootstrap interval over objects. Three to five minutes per
tilt for 20 scenes, seven to nine for 40, on a busy 2-core machine.
"""

from __future__ import annotations

import dataclasses
import sys
import time

import numpy as np

from sim_fleet.bias import RobotBias
from sim_fleet.homes import make_home
from sim_fleet.robot import SimRobot

OFFSETS_PX = np.arange(-8, 9, 2)
ANGLES_DEG = (0, 45, 90, 135)
MARGIN_PX = 12  # an object this close to the image's edge is left out (its moved points would leave it)
FAR = np.abs(OFFSETS_PX) >= 4  # the offsets the lean compares


def lean(maps: np.ndarray, rng: np.random.Generator) -> tuple[float, float, float]:
    """(objects, offsets) 0/1 successes -> the mean lean towards + and its 95% bootstrap interval."""
    per_object = maps[:, FAR & (OFFSETS_PX > 0)].mean(axis=1) - maps[:, FAR & (OFFSETS_PX < 0)].mean(axis=1)
    means = [per_object[rng.integers(len(per_object), size=len(per_object))].mean() for _ in range(2000)]
    lo, hi = np.percentile(means, [2.5, 97.5])
    return float(per_object.mean()), float(lo), float(hi)


def main(tilt_deg: float, scenes: int) -> None:
    home = dataclasses.replace(make_home("home-1", 0), camera_tilt_deg=tilt_deg)
    robot = SimRobot("r1", home, RobotBias(jitter_m=0.0))
    along_v: list[list[bool]] = []
    along_u: list[list[bool]] = []
    t0 = time.time()
    for _ in range(scenes):
        robot._grasps_in_scene = robot.config.scene_every  # a new scene at the next picture
        robot.observe()
        world = robot.world
        _, _, seg = world.camera.render(world.client, world.light)
        side = seg.shape[0]
        for body in world.in_scene:
            vs, us = np.nonzero((seg & ((1 << 24) - 1)) == body)
            if (
                len(us) < 20
                or min(us.min(), vs.min()) < MARGIN_PX
                or max(us.max(), vs.max()) > side - 1 - MARGIN_PX
            ):
                continue
            uc, vc = us.mean(), vs.mean()
            along_v.append([])
            along_u.append([])
            for d in OFFSETS_PX:
                along_v[-1].append(any(robot.trial(uc, vc + d, a) for a in ANGLES_DEG))
                along_u[-1].append(any(robot.trial(uc + d, vc, a) for a in ANGLES_DEG))
    robot.close()
    v_map, u_map = np.array(along_v, float), np.array(along_u, float)
    print(f"tilt {tilt_deg:g} degrees: {len(v_map)} objects in {scenes} scenes, {time.time() - t0:.0f} s")
    print("| offset from the silhouette's centroid | success, moved along v | success, moved along u |")
    print("| --- | --- | --- |")
    for d, hv, hu in zip(OFFSETS_PX, v_map.mean(axis=0), u_map.mean(axis=0), strict=True):
        print(f"| {d:+d} px | {hv:.2f} | {hu:.2f} |")
    rng = np.random.default_rng(0)
    for axis, m in (("v (4-8 px below minus above)", v_map), ("u (4-8 px right minus left)", u_map)):
        mean, lo, hi = lean(m, rng)
        print(f"lean towards +{axis}: {mean:+.2f} [{lo:+.2f}, {hi:+.2f}]")


if __name__ == "__main__":
    main(float(sys.argv[1]), int(sys.argv[2]))
