"""Load: many lightweight scripted agents (no physics) against one coordinator, for a bounded time.

    .venv/bin/python bench/load.py                        # 200 agents, 400, then 200 under a flood; ~1 minute
    .venv/bin/python bench/load.py --agents 500 --seconds 60

Each agent is an AgentLink (its own Zenoh client session and presence token) in a thread of one
of a few worker processes; it sends one small episode (a 48x48 image) every --period seconds
through the agent's windowed delivery, and keeps what is not yet acknowledged, as an outbox would.
After --seconds it stops collecting and drains. The run reports episodes stored, episodes lost
(acknowledged but not in the store: must be 0), ack latency p50/p99, and the coordinator's peak
resident memory; then the same with twice the agents, to show how the cost grows; then the first
run again while a hostile client floods the coordinator with invalid heartbeats (bursts of
--flood of them, half on a real robot's key, half on made-up robots' keys, one burst a second),
with the status query's slowest answer during the flood: ingest and status must stay responsive.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import sqlite3
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path
from types import ModuleType

import numpy as np
import zenoh

# bench/learner.py's name would hide the learner package from every script of this folder, which
# Python puts first on the path: that one entry goes, the installed packages stay.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

from agent.link import AgentLink
from fleet.protocol import AckStatus, Battery, Episode, Grasp, Keys, encode
from fleet.protocol.messages import encode_png
from fleet.protocol.session import zenoh_config


def _sibling(name: str) -> ModuleType:
    """A script of this folder as a module (the folder itself is off the path, see above)."""
    spec = importlib.util.spec_from_file_location(name, Path(__file__).with_name(f"{name}.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


_ingest = _sibling("ingest")
free_endpoint, peak_rss_mb, wait_ready = _ingest.free_endpoint, _ingest.peak_rss_mb, _ingest.wait_ready


def _episode(robot_id: str, rng: np.random.Generator) -> tuple[str, bytes]:
    rgb = rng.integers(0, 256, (48, 48, 3), dtype=np.uint8)
    episode_id = str(uuid.uuid4())
    episode = Episode(
        episode_id=episode_id,
        robot_id=robot_id,
        home_id=f"home-{robot_id}",
        time=time.time(),
        image_png=encode_png(rgb),
        image_width=48,
        image_height=48,
        grasp=Grasp(u=24.0, v=24.0, theta_deg=0.0, angle_bin=9),
        success=bool(rng.random() < 0.3),
        battery=Battery(base=0.8, computer=0.8),
        base_pose=(0.0, 0.0, 0.0),
    )
    return episode_id, encode(episode)


def run_agents(
    endpoint: str, robots: list[str], seconds: float, period: float, drain_s: float, out: Path
) -> None:
    """A worker process: one thread per robot; writes its acked ids and latencies to `out`."""
    acked: list[str] = []
    latencies: list[float] = []
    unacked = 0
    lock = threading.Lock()
    deadline = time.monotonic() + seconds

    def agent(robot_id: str, seed: int) -> None:
        nonlocal unacked
        rng = np.random.default_rng(seed)
        link = AgentLink(robot_id, Keys(), [endpoint], on_command=lambda c: None)
        link.start()
        pending: list[tuple[str, bytes, float]] = []
        next_grasp = time.monotonic() + rng.uniform(0, period)
        try:
            link.wait_connected(30)
            while True:
                now = time.monotonic()
                if now < deadline and now >= next_grasp:
                    episode_id, payload = _episode(robot_id, rng)
                    pending.append((episode_id, payload, now))
                    next_grasp += period
                if not pending:
                    if now >= deadline:
                        break
                    time.sleep(min(0.05, max(0.0, next_grasp - now)))
                    continue
                if now > deadline + drain_s:
                    break
                window = pending[:8]
                answers = link.deliver([p for _, p, _ in window], timeout_s=10.0)
                done_at = time.monotonic()
                kept = []
                for (episode_id, payload, made), answer in zip(window, answers, strict=True):
                    if not isinstance(answer, str) and answer.status in (
                        AckStatus.STORED,
                        AckStatus.DUPLICATE,
                    ):
                        with lock:
                            acked.append(episode_id)
                            latencies.append(done_at - made)
                    else:
                        kept.append((episode_id, payload, made))
                pending = kept + pending[len(window) :]
                if kept:
                    time.sleep(0.05)
        finally:
            with lock:
                unacked += len(pending)
            link.close()

    threads = [threading.Thread(target=agent, args=(r, i)) for i, r in enumerate(robots)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    out.write_text(json.dumps({"acked": acked, "latencies": latencies, "unacked": unacked}))


def flood(endpoint: str, seconds: float, burst: int, out: Path) -> None:
    """A worker process: bursts of invalid heartbeats; the slowest status answer between them."""
    keys, slowest, sent = Keys(), 0.0, 0
    deadline = time.monotonic() + seconds
    with zenoh.open(zenoh_config("client", connect=[endpoint])) as s:
        while time.monotonic() < deadline:
            for i in range(burst):
                robot = "load0" if i % 2 == 0 else f"flood{i}"
                s.put(keys.heartbeat(robot), b"\x81\xa6schema\xc0" if i % 3 else b"\xff" * 40)
            sent += burst
            t = time.monotonic()
            replies = list(s.get(keys.coordinator_status, timeout=10.0))
            slowest = max(slowest, time.monotonic() - t if replies and replies[0].ok is not None else 10.0)
            time.sleep(1.0)
    out.write_text(json.dumps({"sent": sent, "status_s": slowest}))


def _status(endpoint: str) -> dict:
    """The coordinator's own figures (coordinator/status)."""
    with zenoh.open(zenoh_config("client", connect=[endpoint])) as s:
        replies = list(s.get(Keys().coordinator_status, timeout=10.0))
    return json.loads(replies[0].ok.payload.to_bytes()) if replies and replies[0].ok is not None else {}


def one_run(
    n_agents: int, workers: int, seconds: float, period: float, tmp: Path, flood_burst: int = 0
) -> dict[str, float]:
    endpoint = free_endpoint()
    data = tmp / f"coord-{n_agents}-{'flood' if flood_burst else 'plain'}"
    coord = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "fleet",
            "coordinator",
            "up",
            "--no-require-consent",
            "--data-dir",
            str(data),
            "--listen",
            endpoint,
            "--retrain-after",
            "0",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        wait_ready(endpoint)
        robots = [f"load{i}" for i in range(n_agents)]
        outs = [tmp / f"worker-{n_agents}-{w}.json" for w in range(workers)]
        procs = [
            subprocess.Popen(
                [
                    sys.executable,
                    __file__,
                    "--worker",
                    endpoint,
                    "--robots",
                    ",".join(robots[w::workers]),
                    "--seconds",
                    str(seconds),
                    "--period",
                    str(period),
                    "--out",
                    str(outs[w]),
                ]
            )
            for w in range(workers)
        ]
        flood_out = tmp / f"flood-{n_agents}-{flood_burst}.json"
        if flood_burst:
            procs.append(
                subprocess.Popen(
                    [
                        sys.executable,
                        __file__,
                        "--flood-worker",
                        endpoint,
                        "--seconds",
                        str(seconds),
                        "--flood",
                        str(flood_burst),
                        "--out",
                        str(flood_out),
                    ]
                )
            )
        for p in procs:
            p.wait()
        rss = peak_rss_mb(coord.pid)
        status = _status(endpoint)
    finally:
        coord.terminate()
        coord.wait(timeout=30)
    results = [json.loads(o.read_text()) for o in outs]
    acked = {e for r in results for e in r["acked"]}
    latencies = np.array([x for r in results for x in r["latencies"]])
    with sqlite3.connect(data / "fleet.db") as db:
        stored = {row[0] for row in db.execute("SELECT episode_id FROM episodes")}
    return {
        "agents": n_agents,
        "stored": len(stored),
        "lost": len(acked - stored),
        "unacked": sum(r["unacked"] for r in results),
        "p50_ms": 1000 * float(np.percentile(latencies, 50)) if len(latencies) else float("nan"),
        "p99_ms": 1000 * float(np.percentile(latencies, 99)) if len(latencies) else float("nan"),
        "rate": len(stored) / seconds,
        "rss_mb": rss,
        "coord_p99_ms": status.get("ack_ms_p99") or float("nan"),
        **({"flood": json.loads(flood_out.read_text())} if flood_burst else {}),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--agents", type=int, default=200, help="agents in the first run (the second has twice as many)"
    )
    ap.add_argument("--seconds", type=float, default=10.0, help="how long each run collects")
    ap.add_argument("--period", type=float, default=1.0, help="seconds between one agent's episodes")
    ap.add_argument("--workers", type=int, default=4, help="processes the agents are spread over")
    ap.add_argument(
        "--flood",
        type=int,
        default=10_000,
        help="invalid heartbeats per burst in the flood run (0: no flood run)",
    )
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    ap.add_argument("--flood-worker", help=argparse.SUPPRESS)
    ap.add_argument("--robots", help=argparse.SUPPRESS)
    ap.add_argument("--out", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        return run_agents(
            args.worker, args.robots.split(","), args.seconds, args.period, drain_s=30.0, out=Path(args.out)
        )
    if args.flood_worker:
        return flood(args.flood_worker, args.seconds, args.flood, Path(args.out))
    print(
        f"each agent: one 48x48 episode every {args.period:g} s for {args.seconds:g} s, "
        f"then drain; {args.workers} worker processes"
    )
    print(
        f"{'agents':>7} {'stored':>7} {'lost':>5} {'unacked':>8} {'stored/s':>9} "
        f"{'ack p50':>9} {'ack p99':>9} {'in coord':>9} {'coord peak RSS':>15}"
    )
    rows = []
    with tempfile.TemporaryDirectory(prefix="fleet-load-") as tmp:
        runs = [(args.agents, 0), (2 * args.agents, 0)] + ([(args.agents, args.flood)] if args.flood else [])
        for n, burst in runs:
            r = one_run(n, args.workers, args.seconds, args.period, Path(tmp), flood_burst=burst)
            rows.append(r)
            print(
                (
                    f"{r['agents']:>7} {r['stored']:>7} {r['lost']:>5} {r['unacked']:>8} "
                    f"{r['rate']:>9.0f} {r['p50_ms']:>7.1f}ms {r['p99_ms']:>7.1f}ms "
                    f"{r['coord_p99_ms']:>7.1f}ms {r['rss_mb']:>12.0f} MB"
                )
                + (
                    (
                        f"   under a flood of {r['flood']['sent']:,} invalid heartbeats: "
                        f"slowest status answer {1000 * r['flood']['status_s']:.0f} ms"
                    )
                    if burst
                    else ""
                )
            )
    a, b = rows[:2]
    print(
        f"ratio 2x agents / 1x: stored {b['stored'] / max(a['stored'], 1):.2f}, "
        f"ack p99 {b['p99_ms'] / a['p99_ms']:.2f} "
        f"(in the coordinator {b['coord_p99_ms'] / a['coord_p99_ms']:.2f}), "
        f"coordinator RSS {b['rss_mb'] / a['rss_mb']:.2f}"
    )
    print(
        "ack p99: as the agents wait for it; in coord: "
        "from the delivery's arrival at the coordinator to its ack (its status query)"
    )
    if len(rows) > 2:
        print(
            f"ratio flood / no flood ({args.agents} agents): ack p99 {rows[2]['p99_ms'] / a['p99_ms']:.2f}, "
            f"stored {rows[2]['stored'] / max(a['stored'], 1):.2f}"
        )
    if any(r["lost"] for r in rows):
        raise SystemExit("episodes were lost")


if __name__ == "__main__":
    main()
