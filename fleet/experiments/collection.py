"""Collecting an experiment's datasets through the real system: simulated robots run as agents,
publish over Zenoh to a coordinator, which stores them; the experiment then reads the store.

Shared by the experiments, so that every figure they report comes from episodes that took the
fleet's own path, not from the simulator called directly.
"""

from __future__ import annotations

import sqlite3
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from fleet.store.database import open_engine, session_factory, sqlite_url
from fleet.store.export import records
from fleet.supervisor import LocalFleet
from learner.data import EpisodeRecord

# Batteries that charge in a minute of fleet time: robots that start together drain together, and
# with the paper's hour on the dock all of them sat charging at once for a third of the run
# (measured: 22 episodes/s stored against 40 with quick charging). The datasets do not depend on it.
COLLECTION_BATTERY = {
    "base_hours": 1.5,
    "computer_hours": 3.0,
    "base_per_grasp": 0.0005,
    "charge_hours": 0.02,
}


@dataclass(frozen=True)
class Job:
    """One simulated robot: its id, the `sim` driver's options (home, bias), and how many grasps."""

    robot_id: str
    options: dict
    episodes: int


def collect_through_fleet(
    jobs: Sequence[Job], work_dir: Path, endpoint: str, seed: int, progress: Callable[[str], None]
) -> Path:
    """Run every job's robot with the random policy until it has made its grasps; the store's folder."""
    data = work_dir / "store"
    with LocalFleet(work_dir / "run", endpoint) as local:
        local.register(data, {job.robot_id: job.options["home"]["id"] for job in jobs})
        local.start_coordinator(data, ["--retrain-after", "0"])
        for job in jobs:
            local.start_agent(
                job.robot_id,
                "sim",
                job.options | {"seed": seed, "clock_speed": 60.0, "battery": COLLECTION_BATTERY},
                [
                    "--collect",
                    "--max-episodes",
                    str(job.episodes),
                    "--exit-when-done",
                    "--policy-seed",
                    str(seed),
                ],
            )
        t0, last = time.time(), 0.0
        while len(local.exited()) < len(jobs):
            time.sleep(1.0)
            if time.time() - last > 120:
                last = time.time()
                progress(
                    f"  collecting: {stored(data)} of {sum(job.episodes for job in jobs)} "
                    f"episodes stored after {(last - t0) / 60:.1f} min"
                )
        failed = {k: v for k, v in local.exited().items() if v != 0}
        if failed:
            raise RuntimeError(f"collection failed: {failed}; see {work_dir / 'run'}")
    return data


def store_records(data: Path) -> tuple[list[EpisodeRecord], Path]:
    """Every episode of the store in `data`, and its blob folder."""
    engine = open_engine(sqlite_url(data / "fleet.db"))
    try:
        return list(records(session_factory(engine))), data / "blobs"
    finally:
        engine.dispose()


def stored(data: Path) -> int:
    """Episodes in the store so far (0 before it exists)."""
    try:
        with sqlite3.connect(data / "fleet.db", timeout=5) as con:
            return con.execute("SELECT COUNT(*) FROM episodes").fetchone()[0]
    except sqlite3.Error:
        return 0
