"""Export throughput and memory: synthetic episodes in a temporary store, exported as HF Parquet.

    .venv/bin/python bench/export.py                      # default: 4,000 episodes, 64x64 images
    .venv/bin/python bench/export.py --episodes 100000    # the scale the streaming is for

It builds the store directly (rows through SQLAlchemy Core, image files written without fsync:
the build is not what is measured), a quarter of the episodes first, and measures:
  hf       `fleet export OUT --format hf` in a process of its own, on the quarter and then on
           the whole store, with that process's peak resident memory each time: a streaming
           export holds a row group, so the two figures should match whatever the store's size;
  folder   `fleet export OUT` (episodes.jsonl and image copies) on the whole store;
  floor    reading the same image files and nothing else, the I/O no export avoids;
  imports  the time and peak memory of a process that only imports what `fleet export --format hf`
           does (its start-up).
"""

from __future__ import annotations

import argparse
import hashlib
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
# bench/learner.py's name would hide the learner package from every script of this folder, which
# Python puts first on the path: that one entry goes, the installed packages stay.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

from fleet.store.database import open_engine, sqlite_url
from fleet.store.schema import Episode, Home

HOMES, ROBOTS = 4, 8
# Runs `fleet` with the given arguments, then reports its own peak resident memory on stderr.
CHILD = """
import resource, sys
from fleet.cli import app
sys.argv = ["fleet", *sys.argv[1:]]
try:
    app()
except SystemExit as exit:
    if exit.code:
        raise
print(f"peak_rss_kb={resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}", file=sys.stderr)
"""
IMPORTS_ONLY = """
import resource
import fleet.cli, fleet.store.hf_export, datasets, pyarrow.parquet
print(f"peak_rss_kb={resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}")
"""


def build(root: Path, first: int, n: int, side: int) -> int:
    """Episodes first..first+n-1 of the synthetic fleet into the store at `root`; their image bytes."""
    engine = open_engine(sqlite_url(root / "fleet.db"))
    rng = np.random.default_rng(first)
    total = 0
    with engine.begin() as db:
        if first == 0:
            consent = {"consent_by": "bench", "consent_at": 1.0, "consent_scope": ["collect", "train"]}
            homes = [{"home_id": f"home-{h}", "name": f"home-{h}", "created_at": 0.0} for h in range(HOMES)]
            db.execute(Home.__table__.insert(), [h | consent for h in homes])
        for start in range(first, first + n, 1000):
            rows = []
            for i in range(start, min(start + 1000, first + n)):
                rgb = rng.integers(0, 256, (side, side, 3), dtype=np.uint8)  # distinct: every blob is read
                png = cv2.imencode(".png", rgb, [cv2.IMWRITE_PNG_COMPRESSION, 1])[1].tobytes()
                sha = hashlib.sha256(png).hexdigest()
                path = root / "blobs" / sha[:2] / sha
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_bytes(png)
                total += len(png)
                rows.append(_row(i, sha, side, rng))
            db.execute(Episode.__table__.insert(), rows)
    engine.dispose()
    return total


def _row(i: int, sha: str, side: int, rng: np.random.Generator) -> dict:
    u, v = (float(x) for x in rng.uniform(0, side - 1, 2))
    return {
        "episode_id": str(uuid.UUID(int=i, version=4)),
        "robot_id": f"r{i % ROBOTS}",
        "home_id": f"home-{i % ROBOTS % HOMES}",
        "session_id": f"s{i // 500}",
        "model_version": None,
        "time": float(i),
        "received_at": 1.8e9 + i * 1e-3,
        "image_sha256": sha,
        "image_width": side,
        "image_height": side,
        "u": u,
        "v": v,
        "theta_deg": -90.0 + 10 * (i % 18),
        "angle_bin": i % 18,
        "world_xyz": [0.1, 0.2, 0.0],
        "success": bool(i % 4 == 0),
        "flagged": False,
        "battery_base": 0.8,
        "battery_computer": 0.7,
        "base_pose": [0.0, 0.0, 0.0],
        "ground_truth": {
            "executed_u": u + 1,
            "executed_v": v,
            "patch_index": i % 9,
            "executed_world_xyz": None,
        },
    }


def fleet_export(data: Path, out: Path, *args: str) -> tuple[float, float]:
    """(seconds, peak RSS in MB) of `fleet export` in its own process."""
    t0 = time.perf_counter()
    result = subprocess.run(
        [sys.executable, "-c", CHILD, "export", str(out), "--data-dir", str(data), *args],
        capture_output=True,
        text=True,
        check=True,
        cwd=REPO,
    )
    seconds = time.perf_counter() - t0
    return seconds, _peak_mb(result.stderr)


def _peak_mb(text: str) -> float:
    (line,) = [x for x in text.splitlines() if x.startswith("peak_rss_kb=")]
    return int(line.split("=")[1]) / 1024


def read_floor(data: Path) -> float:
    """Seconds to read every image file once."""
    t0 = time.perf_counter()
    for path in (data / "blobs").rglob("*"):
        if path.is_file():
            path.read_bytes()
    return time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--episodes", type=int, default=4000)
    parser.add_argument("--side", type=int, default=64, help="image side in pixels (noise: incompressible)")
    parser.add_argument("--shard-size", type=int, default=5000)
    parser.add_argument("--row-group-size", type=int, default=256)
    args = parser.parse_args()
    quarter = args.episodes // 4
    shards = ("--shard-size", str(args.shard_size), "--row-group-size", str(args.row_group_size))
    with tempfile.TemporaryDirectory(prefix="fleet-bench-export-") as tmp:
        data = Path(tmp) / "coord"
        t0 = time.perf_counter()
        size = build(data, 0, quarter, args.side)
        t_small, rss_small = fleet_export(data, Path(tmp) / "hf-quarter", "--format", "hf", *shards)
        size += build(data, quarter, args.episodes - quarter, args.side)
        built = time.perf_counter() - t0 - t_small
        t_hf, rss_hf = fleet_export(data, Path(tmp) / "hf", "--format", "hf", *shards)
        t_folder, rss_folder = fleet_export(data, Path(tmp) / "folder")
        floor = read_floor(data)
        t_start = time.perf_counter()
        only = subprocess.run(
            [sys.executable, "-c", IMPORTS_ONLY], capture_output=True, text=True, check=True
        )
        start_up, imports = time.perf_counter() - t_start, _peak_mb(only.stdout)
        parquet = sum(p.stat().st_size for p in (Path(tmp) / "hf" / "data").glob("*.parquet"))
    n, mb = args.episodes, size / 1e6
    print(
        f"{n} episodes, {args.side}x{args.side} images ({size / n / 1000:.1f} KB each), "
        f"built in {built:.0f} s"
    )
    print(
        f"hf       {n / t_hf:8.0f} episodes/s  {mb / t_hf:6.1f} MB/s  (`fleet export --format hf`, "
        f"process start included; {parquet / 1e6:.0f} MB of Parquet; "
        f"{n / (t_hf - start_up):.0f} episodes/s after the {start_up:.1f} s of imports)"
    )
    print(
        f"folder   {n / t_folder:8.0f} episodes/s  {mb / t_folder:6.1f} MB/s  (`fleet export`, image copies)"
    )
    print(f"floor    {n / floor:8.0f} episodes/s  {mb / floor:6.1f} MB/s  (reading the image files alone)")
    print(
        f"hf peak RSS: {rss_small:.0f} MB exporting {quarter} episodes, {rss_hf:.0f} MB exporting {n}; "
        f"folder {rss_folder:.0f} MB; the imports alone {imports:.0f} MB"
    )


if __name__ == "__main__":
    main()
