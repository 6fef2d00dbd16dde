"""What collecting through the fleet costs beside the simulator alone, on the same robots.

    .venv/bin/python bench/collection.py                    # 4 robots x 100 grasps, both ways
    .venv/bin/python bench/collection.py --robots 10 --grasps 360

The experiments collect their datasets through the real system (fleet/experiments/collection.py):
one agent process per simulated robot publishing over Zenoh to a coordinator that validates and
stores every episode. This script collects the same robots' grasps (homes, biases, seeds, the
random policy's seed, the battery) twice, the simulator alone first:

  direct  the robots in as many processes, each importing and calling the simulator and the
          policy and nothing else (no encoding, no outbox, no network, no store);
  fleet   `collect_through_fleet`, as the experiments do: agents, coordinator, store;

and prints episodes per second machine-wide for each and their ratio, the CPU milliseconds per
episode of each (its child processes together, from their resource usage once they have exited;
this process's own share, the polling and the store's registration, is left out), the
coordinator's part of the fleet's, and whether every robot's successes agree both ways (the same
grasps). Both include each process's start: imports, physics clients, the coordinator's store.
"""

from __future__ import annotations

import argparse
import multiprocessing
import resource
import sqlite3
import sys
import tempfile
import threading
import time
from pathlib import Path

import psutil

# bench/learner.py's name would hide the learner package from every script of this folder, which
# Python puts first on the path: that one entry goes, the installed packages stay.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

# Only what the direct processes need is imported here: they import this file again (spawn), and
# the fleet's modules (torch, SQLAlchemy, Zenoh) would count against the simulator alone.
from agent.policy import RandomGraspPolicy
from sim_fleet.bias import RobotBias
from sim_fleet.driver import make_robot

ENDPOINT = "tcp/127.0.0.1:7493"
SIM = {"clock_speed": 60.0}  # the driver options collect_through_fleet adds besides seed and battery


def robots(n: int) -> dict[str, dict]:
    """Half accurate and half biased robots over three homes, as a small fleet has them: id -> options."""
    biased = RobotBias(offset_m=(0.02, -0.01), jitter_m=0.002)
    return {
        f"r{i + 1}": {
            "home": {"id": f"home-{i % 3 + 1}", "kind": "home"},
            "bias": (RobotBias(jitter_m=0.002) if i % 2 == 0 else biased).to_table(),
        }
        for i in range(n)
    }


def children_cpu() -> float:
    """CPU seconds of every child process this one has waited for."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def direct_robot(robot_id: str, options: dict, grasps: int, seed: int) -> int:
    """One robot's grasps with the simulator and the policy alone; its successes."""
    robot = make_robot(robot_id, options)
    # The agent's own policy seed (agent/agent.py), so that both ways make the same grasps.
    policy = RandomGraspPolicy([seed, *robot_id.encode()])
    successes = 0
    try:
        for _ in range(grasps):
            choice = policy.choose(robot.observe(), robot_id)
            successes += robot.grasp(choice.u, choice.v, choice.theta_deg).success
    finally:
        robot.close()
    return successes


def run_direct(fleet: dict[str, dict], grasps: int, seed: int, battery: dict) -> tuple[float, float, dict]:
    """Wall seconds, the children's CPU seconds and each robot's successes."""
    cpu0, t0 = children_cpu(), time.perf_counter()
    args = [
        (rid, opts | SIM | {"seed": seed, "battery": battery}, grasps, seed) for rid, opts in fleet.items()
    ]
    with multiprocessing.get_context("spawn").Pool(len(fleet)) as pool:
        successes = pool.starmap(direct_robot, args)
        pool.close()
        pool.join()
    return time.perf_counter() - t0, children_cpu() - cpu0, dict(zip(fleet, successes, strict=True))


class CoordinatorCpu(threading.Thread):
    """The coordinator child's CPU seconds, read 20 times a second while it lives (its shutdown,
    after the last reading, is left out)."""

    def __init__(self) -> None:
        super().__init__(daemon=True)
        self.done = threading.Event()
        self.seconds = float("nan")

    def run(self) -> None:
        while not self.done.wait(0.05):
            for child in psutil.Process().children():
                try:
                    if "coordinator" in child.cmdline():
                        times = child.cpu_times()
                        self.seconds = times.user + times.system
                except psutil.Error:
                    pass


def run_fleet(fleet: dict[str, dict], grasps: int, seed: int, work: Path) -> tuple[float, float, float, dict]:
    """Wall seconds, the children's CPU seconds, the coordinator's part, each robot's successes."""
    from fleet.experiments.collection import Job, collect_through_fleet

    cpu0, t0 = children_cpu(), time.perf_counter()
    watch = CoordinatorCpu()
    watch.start()
    try:
        data = collect_through_fleet(
            [Job(rid, opts, grasps) for rid, opts in fleet.items()], work, ENDPOINT, seed, print
        )
    finally:
        watch.done.set()
        watch.join()
    wall, cpu = time.perf_counter() - t0, children_cpu() - cpu0
    with sqlite3.connect(data / "fleet.db") as con:
        rows = con.execute(
            "SELECT robot_id, COUNT(*), SUM(success) FROM episodes GROUP BY robot_id"
        ).fetchall()
    return wall, cpu, watch.seconds, {rid: (int(n), int(s)) for rid, n, s in rows}


def main() -> None:
    from fleet.experiments.collection import COLLECTION_BATTERY

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--robots", type=int, default=4, help="simulated robots (one process each, both ways)")
    ap.add_argument("--grasps", type=int, default=100, help="grasps each robot makes")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    fleet, n = robots(args.robots), args.robots * args.grasps
    print(f"{args.robots} robots x {args.grasps} grasps, {psutil.cpu_count()} cores; direct, then the fleet")
    d_wall, d_cpu, d_successes = run_direct(fleet, args.grasps, args.seed, COLLECTION_BATTERY)
    with tempfile.TemporaryDirectory(prefix="fleet-bench-collection-") as tmp:
        f_wall, f_cpu, c_cpu, f_stored = run_fleet(fleet, args.grasps, args.seed, Path(tmp))
    f_n = sum(count for count, _ in f_stored.values())
    print(
        f"direct: {n} grasps in {d_wall:.1f} s: {n / d_wall:.1f} episodes/s; "
        f"{1000 * d_cpu / n:.0f} ms CPU each"
    )
    print(
        f"fleet:  {f_n} episodes stored in {f_wall:.1f} s: {f_n / f_wall:.1f} episodes/s; "
        f"{1000 * f_cpu / max(f_n, 1):.0f} ms CPU each, of which the coordinator's "
        f"{1000 * c_cpu / max(f_n, 1):.0f}"
    )
    print(
        f"ratio fleet/direct: {f_wall / d_wall:.2f}x the wall time, "
        f"{(f_cpu / max(f_n, 1)) / (d_cpu / n):.2f}x the CPU per episode"
    )
    same = {rid: (args.grasps, s) for rid, s in d_successes.items()} == f_stored
    print(
        "successes per robot, direct / fleet: "
        + ", ".join(f"{rid} {d_successes[rid]}/{f_stored.get(rid, (0, 0))[1]}" for rid in fleet)
        + ("" if same else "  (NOT the same grasps both ways)")
    )


if __name__ == "__main__":
    main()
