"""A small synthetic grasping world with a known per-robot pixel shift, for learning tests.

Each scene has one bright disc. A grasp succeeds when the robot's *executed* point (commanded +
its shift) lands within `radius` pixels of the disc's centre. Commands are scattered around the
disc the same way for every robot, so the patch alone cannot tell a success: only a model that
knows each robot's shift explains the labels.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import cv2
import numpy as np

from learner.data import EpisodeRecord, write_records
from learner.patches import candidate_offsets

# Pixels: patches 0, 1, 3, 6. Most robots are accurate, as in a fleet of roughly calibrated
# robots: with as many biased robots as accurate ones, stage 1's GPN is a mixture of shifted
# detectors, and the model can settle on an equally good fit in which a biased robot's mode
# stands in for an accurate one (seen while building this test).
SHIFTS = {"r0": (0, 0), "r1": (8, 0), "r2": (0, 8), "r3": (-8, -8), "r4": (0, 0), "r5": (0, 0), "r6": (0, 0)}


def make_dataset(
    folder: Path,
    n: int,
    size: int = 64,
    seed: int = 0,
    radius: float = 5.0,
    spread: float = 10.0,
    robots: dict[str, tuple[int, int]] = SHIFTS,
    drift: dict[str, tuple[float, float]] | None = None,
    scale: dict[str, float] | None = None,
    tint: dict[str, tuple[int, int, int]] | None = None,
) -> list[EpisodeRecord]:
    """`n` episodes at times 0 .. n-1 s; a robot in `drift` adds to its shift in proportion to
    the time, reaching its drift (pixels) at the last episode; one in `scale` adds that share of
    the command's distance from the image centre (a calibration's scale error); one in `tint` adds
    that colour to its background (a camera of its own, which tells its images apart)."""
    drift, scale, tint = drift or {}, scale or {}, tint or {}
    rng = np.random.default_rng(seed)
    blobs = folder / "blobs"
    records = []
    offsets = candidate_offsets(8)
    names = sorted(robots)
    for i in range(n):
        robot = names[i % len(names)]
        du, dv = drift.get(robot, (0.0, 0.0))
        su, sv = robots[robot][0] + du * i / max(n - 1, 1), robots[robot][1] + dv * i / max(n - 1, 1)
        cu, cv_ = rng.uniform(20, size - 20, 2)
        img = np.full((size, size, 3), 40, np.uint8)
        img += rng.integers(0, 20, img.shape, dtype=np.uint8)
        img += np.array(tint.get(robot, (0, 0, 0)), np.uint8)
        cv2.circle(img, (int(round(cu)), int(round(cv_))), 5, (230, 230, 230), -1)
        # Commands scatter around the disc the same way whatever the robot.
        u = float(np.clip(cu + rng.uniform(-spread, spread), 0, size - 1))
        v = float(np.clip(cv_ + rng.uniform(-spread, spread), 0, size - 1))
        k = scale.get(robot, 0.0)
        su, sv = su + k * (u - size / 2), sv + k * (v - size / 2)
        eu, ev = u + su, v + sv
        success = bool(np.hypot(eu - cu, ev - cv_) <= radius)
        ok, png = cv2.imencode(".png", cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        data = png.tobytes()
        sha = hashlib.sha256(data).hexdigest()
        path = blobs / sha[:2] / sha
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)
        true_patch = int(np.argmin(np.linalg.norm(offsets - [su, sv], axis=1)))
        records.append(
            EpisodeRecord(
                f"e{i:06d}",
                robot,
                "home-s",
                sha,
                size,
                size,
                u,
                v,
                int(rng.integers(18)),
                success,
                time=float(i),
                true_patch=true_patch,
                executed_u=eu,
                executed_v=ev,
            )
        )
    write_records(folder / "episodes.jsonl", records)
    return records
