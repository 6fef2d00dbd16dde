"""Ingest throughput: ~100 KB episodes from N agents into a real coordinator, stored and acked.

    .venv/bin/python bench/ingest.py                  # default: 16 agents, 2 x 1500 episodes
    .venv/bin/python bench/ingest.py --agents 32 --episodes 5000
    .venv/bin/python bench/ingest.py --postgresql --ingest-workers 1,2,4   # scale-out on PostgreSQL

It measures, in the same run:
  ingest   episodes from N agent links (agent/link.py: one Zenoh client session each, a window
           of queries in flight each, like an agent's delivery loop) into `fleet coordinator up`
           in its own process;
  network  the same payloads, same links and window, to a queryable that replies at once (no storage);
  storage  the same blobs and rows written durably through the coordinator's EpisodeStore, in
           batches as big as the ingest could gather (agents x window, at most its batch cap),
           with no network;
and prints each, the ratio of ingest to the slower floor, and the coordinator's peak resident
memory after the first half and after the whole run (the store doubles in between).

With --ingest-workers it measures scale-out instead: a router process, then 1, 2, 4... coordinator
processes sharing one store (the first leads, the rest run --roles ingest) and one blob folder,
the agents on the router; episodes/s for each count. --postgresql runs a private PostgreSQL
server for it (Debian's postgresql package), or give --db URL of your own.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import inspect
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from types import ModuleType

import numpy as np
import psutil
import zenoh

# bench/learner.py's name would hide the learner package from every script of this folder, which
# Python puts first on the path: that one entry goes, the installed packages stay.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

from agent.agent import AgentConfig
from agent.link import AgentLink
from fleet.coordinator.ingest import IngestPipeline
from fleet.protocol import Ack, AckStatus, Battery, Episode, Grasp, Keys, decode, encode
from fleet.protocol.messages import encode_png
from fleet.protocol.session import zenoh_config
from fleet.store.blobs import BlobStore
from fleet.store.database import open_engine, sqlite_url
from fleet.store.episodes import EpisodeStore

REPO = Path(__file__).resolve().parents[1]
KEYS = Keys()
INGEST_BATCH_MAX = inspect.signature(IngestPipeline).parameters["batch_max"].default


def make_payloads(n: int, side: int, robots: int) -> list[tuple[str, bytes]]:
    """n distinct episodes (distinct images too, so every blob is really written).

    Set-up, not measured: the PNGs are encoded two at a time (OpenCV lets go of the GIL), and the
    episodes are built without validation (`model_construct`), since the coordinator validates
    each one on receipt, which is part of what is measured."""
    rng = np.random.default_rng(0)
    images = (rng.integers(0, 256, (side, side, 3), dtype=np.uint8) for _ in range(n))
    with ThreadPoolExecutor(2) as pool:
        pngs = list(pool.map(encode_png, images))
    out = []
    for i, png in enumerate(pngs):
        robot = f"r{i % robots}"
        episode = Episode.model_construct(
            episode_id=str(uuid.uuid4()),
            robot_id=robot,
            home_id=f"home-{i % robots % 3}",
            time=float(i),
            image_png=png,
            image_width=side,
            image_height=side,
            grasp=Grasp(u=side / 2, v=side / 2, theta_deg=0.0, angle_bin=9),
            success=bool(i % 4 == 0),
            battery=Battery(base=0.8, computer=0.7),
            base_pose=(0.0, 0.0, 0.0),
        )
        out.append((robot, encode(episode)))
    return out


def send_all(
    links: list[AgentLink], payloads: list[tuple[str, bytes]], window: int, expect_ack: bool
) -> float:
    """Send every payload through its robot's agent link, `window` in flight; return the seconds."""
    errors: list[str] = []

    def work(link: AgentLink, chunk: list[bytes]) -> None:
        while chunk:
            answers = link.deliver(chunk[:window], timeout_s=30.0)
            done = 0
            for answer in answers:
                if isinstance(answer, str):
                    break  # busy or no answer yet: retry from here, as an agent's outbox would
                # A duplicate was committed by an earlier try whose answer came too late.
                if expect_ack and answer.status is AckStatus.REJECTED:
                    errors.append(answer.reason)
                done += 1
            chunk = chunk[done:]
            if done < len(answers):
                time.sleep(0.01)

    by_robot = {link.robot_id: [p for robot, p in payloads if robot == link.robot_id] for link in links}
    threads = [threading.Thread(target=work, args=(link, by_robot[link.robot_id])) for link in links]
    t0 = time.perf_counter()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    elapsed = time.perf_counter() - t0
    if errors:
        raise SystemExit(f"{len(errors)} episodes were refused, first: {errors[0]}")
    return elapsed


@contextlib.contextmanager
def agent_links(endpoint: str, n: int) -> Iterator[list[AgentLink]]:
    """One agent link (client session, presence token) per simulated agent, open for the whole run.

    (Zenoh keeps the buffers of a closed connection: reopening sessions per phase would show
    per-connection memory, not the memory of the store.)
    """
    links = [AgentLink(f"r{i}", KEYS, [endpoint], on_command=lambda command: None) for i in range(n)]
    try:
        for link in links:
            link.start()
        for link in links:
            if not link.wait_connected(timeout=30):
                raise SystemExit(f"{link.robot_id} could not connect to {endpoint}")
        yield links
    finally:
        for link in links:
            link.close()


def wait_ready(endpoint: str, timeout: float = 30.0) -> None:
    """Until the server answers (the coordinator's status queryable, or the echo server)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            with zenoh.open(zenoh_config("client", connect=[endpoint], connect_timeout_ms=500)) as s:
                for key in (KEYS.coordinator_status, KEYS.episodes("probe")):
                    reply = next(iter(s.get(key, payload=b"probe", timeout=2.0)), None)
                    if reply is not None and reply.ok is not None:
                        return
        except zenoh.ZError:
            pass
        time.sleep(0.2)
    raise SystemExit("server did not come up")


def peak_rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def echo_server(endpoint: str) -> None:
    """The network floor's server: replies to every episode query at once, stores nothing."""
    ack = encode(Ack(episode_id="", status=AckStatus.STORED))
    with zenoh.open(zenoh_config("router", listen=[endpoint])) as s:
        q = s.declare_queryable(KEYS.all_robots("episodes"), lambda query: query.reply(query.key_expr, ack))
        sys.stdin.read()  # until the parent closes our stdin
        q.undeclare()


def free_endpoint() -> str:
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{sock.getsockname()[1]}"


def scale_out(args: argparse.Namespace, payloads: list[tuple[str, bytes]], size_kb: float) -> None:
    """Episodes/s through 1, 2, 4... ingest workers on one database, behind one router."""
    counts = [int(x) for x in args.ingest_workers.split(",")]
    server = None
    if args.postgresql and args.db is None:
        PostgresServer = _test_helper("pg_server").PostgresServer

        server = PostgresServer(int(free_endpoint().rsplit(":", 1)[1]))
    print(
        f"{'workers':>8} {'episodes/s':>11} {'MB/s':>7} {'vs 1 worker':>12}   store: "
        f"{'PostgreSQL' if args.postgresql or args.db else 'SQLite'}"
    )
    first = None
    try:
        for n in counts:
            with tempfile.TemporaryDirectory(prefix="fleet-bench-scale-") as tmp:
                url = args.db or (
                    server.new_database() if server else sqlite_url(Path(tmp) / "shared" / "fleet.db")
                )
                router = free_endpoint()
                procs = [
                    subprocess.Popen(
                        [sys.executable, "-m", "fleet", "router", "up", "--listen", router],
                        stdout=subprocess.DEVNULL,
                        stderr=subprocess.DEVNULL,
                    )
                ]
                try:
                    for w in range(n):
                        extra = ["--roles", "ingest"] if w else []
                        procs.append(
                            subprocess.Popen(
                                [
                                    sys.executable,
                                    "-m",
                                    "fleet",
                                    "coordinator",
                                    "up",
                                    "--no-require-consent",
                                    "--data-dir",
                                    f"{tmp}/shared",
                                    "--db",
                                    url,
                                    "--connect",
                                    router,
                                    "--retrain-after",
                                    "0",
                                    "--shard",
                                    f"{w}/{n}",
                                    *extra,
                                ],
                                stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL,
                            )
                        )
                    wait_ready(router)
                    time.sleep(1.0 + 0.5 * n)  # every worker's queryable declared
                    with agent_links(router, args.agents) as links:
                        rate = len(payloads) / send_all(links, payloads, args.window, expect_ack=True)
                finally:
                    for p in reversed(procs):
                        p.terminate()
                    for p in procs:
                        p.wait(timeout=30)
            first = first or rate
            print(f"{n:>8} {rate:>11.0f} {rate * size_kb / 1000:>7.1f} {rate / first:>11.2f}x")
    finally:
        if server is not None:
            server.stop()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--agents", type=int, default=16, help="concurrent senders (agents)")
    ap.add_argument("--episodes", type=int, default=1500, help="episodes per half of the run")
    ap.add_argument(
        "--window",
        type=int,
        default=AgentConfig.delivery_window,
        help="episodes in flight per agent (the agent's default)",
    )
    ap.add_argument("--side", type=int, default=184, help="image side in pixels (184: ~100 KB PNG of noise)")
    ap.add_argument(
        "--ingest-workers", help="measure scale-out instead: comma-separated worker counts, e.g. 1,2,4"
    )
    ap.add_argument(
        "--postgresql",
        action="store_true",
        help="with --ingest-workers: a private PostgreSQL server as the store",
    )
    ap.add_argument("--db", help="with --ingest-workers: the store's SQLAlchemy URL (an empty database)")
    ap.add_argument("--echo-server", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.echo_server:
        return echo_server(args.echo_server)

    payloads = make_payloads(2 * args.episodes, args.side, robots=args.agents)
    mb = sum(len(p) for _, p in payloads) / 1e6
    size_kb = 1000 * mb / len(payloads)
    print(
        f"{len(payloads)} episodes of {size_kb:.0f} KB from {args.agents} agents, "
        f"{args.window} in flight each"
    )
    if args.ingest_workers:
        return scale_out(args, payloads, size_kb)

    with tempfile.TemporaryDirectory(prefix="fleet-bench-") as tmp:
        # 1. ingest through the real coordinator process, in two halves
        endpoint = free_endpoint()
        coord = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "fleet",
                "coordinator",
                "up",
                "--no-require-consent",
                "--data-dir",
                f"{tmp}/coord",
                "--listen",
                endpoint,
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            cwd=tmp,
        )
        try:
            wait_ready(endpoint)
            half = len(payloads) // 2
            with agent_links(endpoint, args.agents) as links:
                t1 = send_all(links, payloads[:half], args.window, expect_ack=True)
                rss1 = peak_rss_mb(coord.pid)
                t2 = send_all(links, payloads[half:], args.window, expect_ack=True)
                rss2 = peak_rss_mb(coord.pid)
            cpu = psutil.Process(coord.pid).cpu_times()
            coord_cpu_ms = 1000 * (cpu.user + cpu.system) / len(payloads)
        finally:
            coord.terminate()
            coord.wait(timeout=30)
        ingest = len(payloads) / (t1 + t2)

        # 2. network floor: same payloads, same concurrency, nothing stored
        endpoint = free_endpoint()
        echo = subprocess.Popen([sys.executable, __file__, "--echo-server", endpoint], stdin=subprocess.PIPE)
        try:
            wait_ready(endpoint)
            with agent_links(endpoint, args.agents) as links:
                network = len(payloads) / send_all(links, payloads, args.window, expect_ack=False)
        finally:
            echo.stdin.close()
            echo.wait(timeout=30)

        # 3. storage floor: the same blobs and rows, durably, in the ingest's biggest batches, no network
        engine = open_engine(sqlite_url(Path(tmp) / "floor" / "fleet.db"))
        store = EpisodeStore(engine, BlobStore(Path(tmp) / "floor" / "blobs"))
        episodes = [decode(Episode, p) for _, p in payloads]
        t0 = time.perf_counter()
        batch = min(INGEST_BATCH_MAX, args.agents * args.window)  # what the ingest could batch at most
        for i in range(0, len(episodes), batch):
            store.store_batch(episodes[i : i + batch])
        storage = len(episodes) / (time.perf_counter() - t0)
        store.blobs.close()
        engine.dispose()

    floor = min(network, storage)
    print(
        f"ingest   {ingest:8.0f} episodes/s  {ingest * size_kb / 1000:6.1f} MB/s  "
        "(stored durably and acknowledged)"
    )
    print(
        f"network  {network:8.0f} episodes/s  {network * size_kb / 1000:6.1f} MB/s  "
        "(query/reply floor, no storage)"
    )
    print(
        f"storage  {storage:8.0f} episodes/s  {storage * size_kb / 1000:6.1f} MB/s  "
        "(blob fsync + row commit floor, no network)"
    )
    print(
        f"ratio ingest / slower floor ({'network' if network < storage else 'storage'}): {ingest / floor:.2f}"
    )
    print(f"coordinator CPU: {coord_cpu_ms:.2f} ms per episode (user + system, start-up included)")
    print(f"coordinator peak RSS: {rss1:.0f} MB after {half} episodes, {rss2:.0f} MB after {len(payloads)}")


def _test_helper(name: str) -> ModuleType:
    """A helper module of the test suite (tests/support/NAME.py), loaded by its path: the tests'
    support package is not installed."""
    spec = importlib.util.spec_from_file_location(name, REPO / "tests" / "support" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


if __name__ == "__main__":
    main()
