"""Export throughput and memory: synthetic episodes in a temporary store, exported as HF Parquet
and as a LeRobotDataset.

    .venv/bin/python bench/export.py                      # default: 4,000 episodes, 64x64 images, both
    .venv/bin/python bench/export.py --episodes 100000 --format lerobot   # the scale streaming is for

It builds the store directly (rows through SQLAlchemy Core, image files written without fsync:
the build is not what is measured), a quarter of the episodes first, and measures:
  hf       `fleet export OUT --format hf` in a process of its own, on the quarter and then on
           the whole store, with that process's peak resident memory each time: a streaming
           export holds a row group, so the two figures should match whatever the store's size;
  folder   (with hf) `fleet export OUT` (episodes.jsonl and image copies) on the whole store;
  lerobot  `fleet export OUT --format lerobot` the same way, on the quarter and on the whole store;
           then once more, killed (SIGKILL: nothing closes its files) once half of the whole
           run's data files are recorded complete, and run again to resume: the two runs' times
           beside the whole run's, and whether the resumed export's files are byte for byte the
           whole run's (a store whose images fill one data file, under 100 MB, has nothing to
           resume: about 8,000 episodes or more at 64x64);
  floor    reading the same image files and nothing else, the I/O no export avoids;
  imports  the time and peak memory of a process that only imports what each export does (its
           start-up).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import re
import subprocess
import sys
import tempfile
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
# bench/learner.py's name would hide the learner package from every script of this folder, which
# Python puts first on the path: that one entry goes, the installed packages stay.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

from fleet.store.database import open_engine, sqlite_url
from fleet.store.export_state import STATE
from fleet.store.schema import EpisodeRow, Home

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
import fleet.cli, {modules}
print(f"peak_rss_kb={{resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}}")
"""
# What each export's process imports besides fleet.cli.
MODULES = {
    "hf": "fleet.store.hf_export, datasets, pyarrow.parquet",
    "lerobot": "fleet.store.lerobot_export, datasets, pyarrow.parquet, cv2, pandas",
}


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
            db.execute(EpisodeRow.__table__.insert(), rows)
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


@dataclass(frozen=True)
class Run:
    """One `fleet export` process: its seconds, its peak RSS in MB, what it printed."""

    seconds: float
    rss: float
    stdout: str


def fleet_export(data: Path, out: Path, *args: str) -> Run:
    """`fleet export` in its own process."""
    t0 = time.perf_counter()
    result = subprocess.run(_command(data, out, *args), capture_output=True, text=True, check=True, cwd=REPO)
    seconds = time.perf_counter() - t0
    return Run(seconds, _peak_mb(result.stderr), result.stdout)


def _command(data: Path, out: Path, *args: str) -> list[str]:
    return [sys.executable, "-c", CHILD, "export", str(out), "--data-dir", str(data), *args]


def _peak_mb(text: str) -> float:
    (line,) = [x for x in text.splitlines() if x.startswith("peak_rss_kb=")]
    return int(line.split("=")[1]) / 1024


@dataclass(frozen=True)
class Resumed:
    killed: float  # seconds the interrupted run ran
    parts: int  # data files it had recorded complete
    run: Run  # the run that resumed
    kept: int  # the data files that run says it kept


def interrupted_then_resumed(data: Path, out: Path, parts: int, *args: str) -> Resumed:
    """`fleet export --format lerobot`, killed once its state file records `parts` data files
    complete, then run again."""
    t0 = time.perf_counter()
    child = subprocess.Popen(
        _command(data, out, "--format", "lerobot", *args),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        cwd=REPO,
    )
    while _recorded(out) < parts:
        if child.poll() is not None:
            raise RuntimeError(f"the export ended (exit {child.returncode}) before it could be interrupted")
        time.sleep(0.05)
    child.kill()
    child.wait()
    killed, recorded = time.perf_counter() - t0, _recorded(out)
    run = fleet_export(data, out, "--format", "lerobot", *args)
    kept = re.search(r"(\d+) kept from the earlier run", run.stdout)
    return Resumed(killed, recorded, run, int(kept.group(1)) if kept else 0)


def _recorded(out: Path) -> int:
    """The data files the state file of the LeRobot export in `out` records complete."""
    state = out / STATE
    return len(json.loads(state.read_text()).get("parts", [])) if state.exists() else 0


def _digests(out: Path) -> dict[str, str]:
    """sha256 of every file of a LeRobot export's data and episodes folders (hidden ones too)."""
    paths = [p for folder in ("data", "meta/episodes") for p in sorted((out / folder).glob("*/*"))]
    return {str(p.relative_to(out)): hashlib.sha256(p.read_bytes()).hexdigest() for p in paths}


def read_floor(data: Path) -> float:
    """Seconds to read every image file once."""
    t0 = time.perf_counter()
    for path in (data / "blobs").rglob("*"):
        if path.is_file():
            path.read_bytes()
    return time.perf_counter() - t0


def imports(format: str) -> tuple[float, float]:
    """(seconds, peak RSS in MB) of a process that only imports what the export `format` does."""
    t0 = time.perf_counter()
    only = subprocess.run(
        [sys.executable, "-c", IMPORTS_ONLY.format(modules=MODULES[format])],
        capture_output=True,
        text=True,
        check=True,
    )
    return time.perf_counter() - t0, _peak_mb(only.stdout)


def _parquet_mb(folder: Path) -> float:
    return sum(p.stat().st_size for p in folder.rglob("*.parquet")) / 1e6


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--episodes", type=int, default=4000)
    parser.add_argument("--side", type=int, default=64, help="image side in pixels (noise: incompressible)")
    parser.add_argument("--format", choices=("hf", "lerobot", "both"), default="both")
    parser.add_argument("--shard-size", type=int, default=5000, help="hf")
    parser.add_argument("--row-group-size", type=int, default=256)
    args = parser.parse_args()
    formats = ("hf", "lerobot") if args.format == "both" else (args.format,)
    n, quarter = args.episodes, args.episodes // 4
    options = {
        "hf": (
            "--format",
            "hf",
            "--shard-size",
            str(args.shard_size),
            "--row-group-size",
            str(args.row_group_size),
        ),
        "lerobot": ("--format", "lerobot", "--row-group-size", str(args.row_group_size)),
    }
    with tempfile.TemporaryDirectory(prefix="fleet-bench-export-") as tmp:
        data, root = Path(tmp) / "coord", Path(tmp)
        t0 = time.perf_counter()
        size = build(data, 0, quarter, args.side)
        small = {f: fleet_export(data, root / f"{f}-quarter", *options[f]) for f in formats}
        size += build(data, quarter, n - quarter, args.side)
        built = time.perf_counter() - t0 - sum(r.seconds for r in small.values())
        whole = {f: fleet_export(data, root / f, *options[f]) for f in formats}
        print(
            f"{n} episodes, {args.side}x{args.side} images ({size / n / 1000:.1f} KB each), "
            f"built in {built:.0f} s"
        )
        mb = size / 1e6
        for f in formats:
            start_up, rss_imports = imports(f)
            t = whole[f].seconds
            print(
                f"{f:8} {n / t:8.0f} episodes/s  {mb / t:6.1f} MB/s  (`fleet export --format {f}`, process "
                f"start included; {_parquet_mb(root / f / 'data'):.0f} MB of Parquet; "
                f"{n / (t - start_up):.0f} episodes/s after the {start_up:.1f} s of imports)"
            )
            print(
                f"{f} peak RSS: {small[f].rss:.0f} MB exporting {quarter} episodes, {whole[f].rss:.0f} MB "
                f"exporting {n}; the imports alone {rss_imports:.0f} MB"
            )
        if "hf" in formats:
            folder = fleet_export(data, root / "folder")
            print(
                f"folder   {n / folder.seconds:8.0f} episodes/s  {mb / folder.seconds:6.1f} MB/s  "
                f"(`fleet export`, image copies; peak RSS {folder.rss:.0f} MB)"
            )
        if "lerobot" in formats:
            print(_resume_line(data, root, whole["lerobot"].seconds, options["lerobot"][2:]))
        floor = read_floor(data)
        print(
            f"floor    {n / floor:8.0f} episodes/s  {mb / floor:6.1f} MB/s  (reading the image files alone)"
        )


def _resume_line(data: Path, root: Path, whole: float, options: tuple[str, ...]) -> str:
    """The LeRobot export killed half-way and resumed, against the whole run in `root`/lerobot."""
    parts = _recorded(root / "lerobot")
    if parts < 2:
        return f"lerobot resume: not measured, the store fills {parts} data file (nothing to resume)"
    out = root / "lerobot-resumed"
    r = interrupted_then_resumed(data, out, parts // 2, *options)
    same = _digests(out) == _digests(root / "lerobot")
    return (
        f"lerobot resume: killed after {r.killed:.1f} s with {r.parts} of {parts} data files complete; "
        f"the run that resumed kept {r.kept} and took {r.run.seconds:.1f} s (peak RSS {r.run.rss:.0f} MB): "
        f"{r.killed + r.run.seconds:.1f} s in all against {whole:.1f} s for a whole run; its files "
        f"{'are' if same else 'are NOT'} byte for byte the whole run's"
    )


if __name__ == "__main__":
    main()
