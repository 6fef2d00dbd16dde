"""What collecting through the fleet costs beside the simulator alone, on the same robots.

    .venv/bin/python bench/collection.py                    # 4 robots x 100 grasps, both ways
    .venv/bin/python bench/collection.py --robots 10 --grasps 360

The experiments collect their datasets through the real system (fleet/experiments/collection.py):
one agent process per simulated robot publishing over Zenoh to a coordinator that validates and
stores every episode. This script collects the same robots' grasps (homes, biases, seeds, the
random policy, the battery) twice, one after the other:

  fleet   `collect_through_fleet`, as the experiments do: agents, coordinator, store;
  direct  the same robots in as many processes, each calling the simulator and the policy and
          nothing else (no encoding, no outbox, no network, no store);

and prints episodes per second machine-wide for each, their ratio, the CPU seconds per episode
of each (all processes together, from the children's resource usage) and the coordinator's share.
"""

from __future__ import annotations

import argparse
import multiprocessing
import resource
import sys
import tempfile
import threading
import time
from pathlib import Path

import psutil

# bench/learner.py's name would hide the learner package from every script of this folder, which
# Python puts first on the path: that one entry goes, the installed packages stay.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

from agent.policy import RandomGraspPolicy
from fleet.experiments.collection import COLLECTION_BATTERY, Job, collect_through_fleet, stored
from sim_fleet.bias import RobotBias
from sim_fleet.driver import make_robot

ENDPOINT = "tcp/127.0.0.1:7493"


def jobs_for(robots: int, grasps: int) -> list[Job]:
    """Half accurate and half biased robots over three homes, as a small fleet has them."""
    biased = RobotBias(offset_m=(0.02, -0.01), jitter_m=0.002)
    return [
        Job(
            f"r{i + 1}",
            {
                "home": {"id": f"home-{i % 3 + 1}", "kind": "home"},
                "bias": (RobotBias(jitter_m=0.002) if i % 2 == 0 else biased).to_table(),
            },
            grasps,
        )
        for i in range(robots)
    ]


def children_cpu() -> float:
    """CPU seconds of every child process this one has waited for."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def direct_robot(job: Job, seed: int) -> int:
    """One robot's grasps with the simulator and the policy alone; the successes."""
    options = job.options | {"seed": seed, "clock_speed": 60.0, "battery": COLLECTION_BATTERY}
    robot = make_robot(job.robot_id, options)
    # The agent's own policy seed (agent/agent.py), so that both ways make the same grasps.
    policy = RandomGraspPolicy([seed, *job.robot_id.encode()])
    successes = 0
    try:
        for _ in range(job.episodes):
            choice = policy.choose(robot.observe(), job.robot_id)
            successes += robot.grasp(choice.u, choice.v, choice.theta_deg).success
    finally:
        robot.close()
    return successes


def run_direct(jobs: list[Job], seed: int) -> tuple[float, float]:
    """Wall seconds and children's CPU seconds of the direct collection."""
    cpu0, t0 = children_cpu(), time.perf_counter()
    with multiprocessing.get_context("spawn").Pool(len(jobs)) as pool:
        pool.starmap(direct_robot, [(job, seed) for job in jobs])
        pool.close()
        pool.join()
    return time.perf_counter() - t0, children_cpu() - cpu0


def run_fleet(jobs: list[Job], seed: int, work: Path) -> tuple[float, float, float, int]:
    """Wall seconds, children's CPU seconds, the coordinator's CPU seconds, episodes stored."""
    cpu0, t0 = children_cpu(), time.perf_counter()
    coordinator = CoordinatorCpu()
    coordinator.start()
    try:
        data = collect_through_fleet(jobs, work, ENDPOINT, seed, print)
    finally:
        coordinator.done.set()
        coordinator.join()
    return time.perf_counter() - t0, children_cpu() - cpu0, coordinator.seconds, stored(data)


class CoordinatorCpu(threading.Thread):
    """The coordinator child's CPU seconds, read while it lives (its last reading stays)."""

    def __init__(self) -> None:
        super().__init__(daemon=True)
        self.done = threading.Event()
        self.seconds = 0.0

    def run(self) -> None:
        while not self.done.wait(0.5):
            for child in psutil.Process().children():
                try:
                    if "coordinator" in child.cmdline():
                        times = child.cpu_times()
                        self.seconds = times.user + times.system
                except psutil.Error:
                    pass


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--robots", type=int, default=4, help="simulated robots (one process each, both ways)")
    ap.add_argument("--grasps", type=int, default=100, help="grasps each robot makes")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    jobs = jobs_for(args.robots, args.grasps)
    n = args.robots * args.grasps
    print(f"{args.robots} robots x {args.grasps} grasps, {psutil.cpu_count()} cores; direct, then the fleet")
    d_wall, d_cpu = run_direct(jobs, args.seed)
    with tempfile.TemporaryDirectory(prefix="fleet-bench-collection-") as tmp:
        f_wall, f_cpu, c_cpu, f_n = run_fleet(jobs, args.seed, Path(tmp))
    print(
        f"direct: {n} grasps in {d_wall:.1f} s: {n / d_wall:.1f} episodes/s; "
        f"{1000 * d_cpu / n:.0f} ms CPU each"
    )
    print(
        f"fleet:  {f_n} episodes stored in {f_wall:.1f} s: {f_n / f_wall:.1f} episodes/s; "
        f"{1000 * f_cpu / max(f_n, 1):.0f} ms CPU each, the coordinator's {1000 * c_cpu / max(f_n, 1):.0f} ms"
    )
    print(
        f"ratio fleet/direct: {f_wall / d_wall:.2f}x the wall time, "
        f"{(f_cpu / max(f_n, 1)) / (d_cpu / n):.2f}x the CPU per episode "
        "(both include each process's start: imports, physics clients, the coordinator's store)"
    )


if __name__ == "__main__":
    main()
