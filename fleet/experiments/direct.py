"""Episodes straight from simulated robots into a learner folder, without agents or a coordinator.

The diagnosis experiments (is the simulator learnable at all? what does the oracle reach?) ask
questions of the simulator and the learner alone; going through the fleet would only add time.
Jobs run in separate processes (one pybullet client each); each writes its images into one
content-addressed `blobs/` folder (the learner's folder layout) and returns its records.
"""

from __future__ import annotations

import hashlib
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import cv2

from agent.policy import RandomGraspPolicy
from learner.angles import bin_of_angle
from learner.data import EpisodeRecord, write_records
from sim_fleet.bias import RobotBias
from sim_fleet.homes import make_home
from sim_fleet.robot import SimRobot, SimRobotConfig


@dataclass(frozen=True)
class Job:
    robot_id: str
    home_id: str
    episodes: int
    bias: RobotBias = field(default_factory=RobotBias)
    kind: str = "home"
    novel_objects: bool = False
    seed: int = 0
    home_seed: int = 0


def put_png(blobs: Path, rgb) -> str:  # noqa: ANN001 (HxWx3 uint8)
    """Store the image as PNG under its sha256 (atomic rename: parallel writers may race)."""
    ok, png = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    data = png.tobytes()
    sha = hashlib.sha256(data).hexdigest()
    path = blobs / sha[:2] / sha
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_bytes(data)
        os.replace(tmp, path)
    return sha


def run_job(job: Job, blobs: Path) -> list[EpisodeRecord]:
    """`job.episodes` random grasps of one robot in one home, as learner records."""
    home = make_home(job.home_id, job.home_seed, kind=job.kind, novel_objects=job.novel_objects)
    robot = SimRobot(job.robot_id, home, job.bias, config=SimRobotConfig(seed=job.seed))
    policy = RandomGraspPolicy([job.seed, sum(map(ord, job.robot_id)), 7])
    out = []
    try:
        for i in range(job.episodes):
            obs = robot.observe()
            choice = policy.choose(obs, job.robot_id)
            result = robot.grasp(choice.u, choice.v, choice.theta_deg)
            h, w = obs.rgb.shape[:2]
            eu, ev = result.executed_uv
            out.append(EpisodeRecord(
                episode_id=f"{job.robot_id}-{job.home_id}-{job.seed}-{i}", robot_id=job.robot_id, home_id=job.home_id,
                image_sha256=put_png(blobs, obs.rgb), image_width=w, image_height=h, u=choice.u, v=choice.v,
                angle_bin=bin_of_angle(choice.theta_deg), success=result.success, time=robot.now(),
                true_patch=result.patch_index, executed_u=eu, executed_v=ev,
            ))
    finally:
        robot.close()
    return out


def collect(jobs: list[Job], folder: Path, processes: int = 2) -> list[EpisodeRecord]:
    """Run the jobs (in parallel processes) into `folder` (episodes.jsonl and blobs/)."""
    folder = Path(folder)
    blobs = folder / "blobs"
    blobs.mkdir(parents=True, exist_ok=True)
    records: list[EpisodeRecord] = []
    with ProcessPoolExecutor(max(1, processes)) as pool:
        for part in pool.map(run_job, jobs, [blobs] * len(jobs)):
            records += part
    write_records(folder / "episodes.jsonl", records)
    return records


def split_jobs(job: Job, parts: int) -> list[Job]:
    """One job as `parts` jobs of other seeds (so they can run in parallel), the same episodes in all."""
    from dataclasses import replace

    sizes = [job.episodes // parts + (1 if k < job.episodes % parts else 0) for k in range(parts)]
    return [replace(job, episodes=n, seed=job.seed * 1000 + k) for k, n in enumerate(sizes) if n]
