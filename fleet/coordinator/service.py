"""The coordinator process: `fleet coordinator up`.

It opens an embedded Zenoh router (or joins existing routers), serves the episode ingest
queryable, tracks presence and heartbeats, and keeps state in the database and blob store.
"""

from __future__ import annotations

import contextlib
import enum
import json
import logging
import os
import socket
import threading
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import zenoh
from sqlalchemy import select

from fleet.admin.forget import apply_retention, tainted_current
from fleet.coordinator.alerts import AlertNotifier, Seen
from fleet.coordinator.calibrating import Calibrator
from fleet.coordinator.canary import CanaryConfig
from fleet.coordinator.canary_rollout import CanaryRollout
from fleet.coordinator.curation_feed import CurationFeed
from fleet.coordinator.errors import WorkerDied
from fleet.coordinator.figures import FiguresCache
from fleet.coordinator.health_http import HealthServer
from fleet.coordinator.ingest import IngestPipeline
from fleet.coordinator.limits import RateLimiter
from fleet.coordinator.metrics import registry_for
from fleet.coordinator.model_push import ModelServer
from fleet.coordinator.model_registry import ModelRegistry
from fleet.coordinator.presence import PresenceTracker
from fleet.coordinator.readiness import StoreProbe, lease_problems, router_problems
from fleet.coordinator.retraining import RetrainConfig, Retrainer
from fleet.coordinator.scheduler import Scheduler, SchedulerConfig
from fleet.coordinator.shards import Shard
from fleet.protocol import DEFAULT_FLEET_ID, Command, CommandKind, Decoder, Event, Keys, ProtocolError, encode
from fleet.protocol.session import DEFAULT_ENDPOINT, zenoh_config
from fleet.router import registered_robots, robots_by_home, router_config
from fleet.security.credentials import Security
from fleet.store.blobs import BlobStore
from fleet.store.database import open_engine, session_factory, store_url
from fleet.store.episodes import EpisodeStore
from fleet.store.errors import LeaseLost
from fleet.store.leases import LeaseKeeper
from fleet.store.orphans import collect_orphan_blobs
from fleet.store.schema import Rejection

if TYPE_CHECKING:
    from sqlalchemy import Engine
    from sqlalchemy.orm import Session, sessionmaker

log = logging.getLogger("fleet.coordinator")

ROLES = frozenset({"ingest", "control", "trainer"})
LEASED = ("control", "trainer")


@dataclass(kw_only=True)
class CoordinatorConfig:
    # Folder for the default SQLite file, the blob store and the models; made if it does not exist.
    data_dir: Path = Path("fleet-data")
    # SQLAlchemy URL of the store, e.g. postgresql+psycopg://fleet@db/fleet; None: SQLite at
    # <data_dir>/fleet.db.
    db_url: str | None = None
    # Fleet id: all keys live under fleet/<fleet-id>/.
    fleet_id: str = DEFAULT_FLEET_ID
    # Endpoints the embedded router listens on (loopback only by default).
    listen: list[str] = field(default_factory=lambda: [DEFAULT_ENDPOINT])
    # Join existing Zenoh routers instead of embedding one (repeatable).
    connect: list[str] = field(default_factory=list)
    # Bounded ingest queue: past it, episode queries are answered "busy".
    ingest_queue_max: int = 2048
    # Episodes committed per transaction at most (one WAL fsync each).
    ingest_batch_max: int = 128
    # Plan collection sessions (None: agents collect on their own, with `fleet agent --collect`).
    scheduler: SchedulerConfig | None = None
    # Retrain and promote models (None: only by hand, with `fleet train` and `fleet models`).
    retrain: RetrainConfig | None = None
    # Gate-passing models to a share of the robots first (canary.py; share 0: straight to the fleet).
    canary: CanaryConfig = field(default_factory=CanaryConfig)
    # Seconds between rounds of scheduling, retraining checks and model pushes.
    tick_s: float = 1.0
    # Credentials folder (`fleet credentials init`): the router accepts only mutually authenticated
    # TLS links, with access control from the robot registry, and every registered model is signed.
    # Without one: plain links (loopback use).
    credentials: Path | None = None
    # Store episodes only from registered homes whose owner consents to collection now (`fleet homes`,
    # `fleet apply`); --no-require-consent for a lab whose homes need no consent record.
    require_consent: bool = True
    # Episodes per second one robot may deliver (sustained).
    episode_rate: float = 20.0
    # Episodes one robot may deliver at once above that rate (an outbox draining after a cut).
    episode_burst: float = 200.0
    # Heartbeats per second per robot (they are sent at ~1 Hz).
    heartbeat_rate: float = 5.0
    # What this process does: "ingest" (serve deliveries), "control" (scheduling, model pushes,
    # presence) and "trainer" (retraining and promotion). Any number of coordinator processes may
    # share one database; control and trainer are leases, held by one process each at a time.
    roles: frozenset[str] = ROLES
    # A leader that has not renewed its lease for this long is replaced.
    lease_s: float = 5.0
    # i/N: this is ingest worker i of N; it serves the robots whose id ends in its share of
    # characters first, and any robot whose worker is down.
    shard: Shard = field(default_factory=Shard)
    # HOST:PORT of /metrics, /healthz and /readyz (health_http.py); None: not served.
    metrics_listen: str | None = None
    # If that address is taken (another coordinator on this host, on the CLI's default port), run
    # without it, with a warning, instead of refusing to start. Only the CLI's default sets it.
    metrics_listen_optional: bool = False
    # Seconds the store's figures for /metrics and the alerts are reused (figures.py).
    figures_ttl_s: float = 5.0
    # Send the alerts (alerts.py) to this apprise URL, e.g. mailto://... (repeatable); without one,
    # none are sent from here.
    alert_urls: list[str] = field(default_factory=list)
    # Seconds between evaluations of the alert rules.
    alert_every_s: float = 15.0

    def __post_init__(self) -> None:
        if not self.roles or not self.roles <= ROLES:
            raise ValueError(
                f"roles must be some of {', '.join(sorted(ROLES))}, "
                f"not {', '.join(sorted(self.roles)) or 'none'}"
            )

    @property
    def listen_endpoints(self) -> list[str]:
        """Where this process listens: the default endpoint only when it embeds the router."""
        return self.listen if not (self.connect and self.listen == [DEFAULT_ENDPOINT]) else []

    @property
    def database_url(self) -> str:
        return store_url(self.data_dir, self.db_url)

    @property
    def blob_dir(self) -> Path:
        return self.data_dir / "blobs"


class State(enum.Enum):
    UNOPENED = "unopened"
    OPEN = "open"
    CLOSED = "closed"


class Coordinator:
    """Owns the Zenoh session, the database engine and the worker threads; use as a context manager.

    The parts below exist from `open()` on: each holds the store or the network, so building them
    is opening them. `open()` registers each resource's release as it takes it, so a failure part
    way (a taken port, a store refused, Zenoh unable to listen) releases what was taken, and
    `close()` releases everything in the reverse order.
    """

    engine: Engine
    db: sessionmaker[Session]  # the store's sessions (a collection session is a row in it)
    zenoh: zenoh.Session
    blobs: BlobStore
    figures: FiguresCache
    store_probe: StoreProbe
    ingest: IngestPipeline
    presence: PresenceTracker
    registry: ModelRegistry
    models: ModelServer
    canary: CanaryRollout
    curation: CurationFeed
    scheduler: Scheduler | None
    calibrator: Calibrator | None
    retrainer: Retrainer | None
    leases: dict[str, LeaseKeeper]

    def __init__(self, config: CoordinatorConfig) -> None:
        self.config = config
        self.keys = Keys(config.fleet_id)
        self.decoder = Decoder()
        self.state = State.UNOPENED
        self.http: HealthServer | None = None
        self.alerts: AlertNotifier | None = None
        self.holds: set[str] = set()  # the leases this process holds now
        self._declared: list = []
        self._stored_publishers: dict[str, zenoh.Publisher] = {}
        self._rejections_at_open: dict[str, int] = {}
        self._stop = threading.Event()
        self._control = threading.Thread(target=self._control_loop, name="fleet-control", daemon=True)
        self._leases_renewed_at = time.monotonic()
        self._last_housekeeping = -float("inf")
        self._resources = contextlib.ExitStack()

    def open(self) -> Coordinator:
        if self.state is not State.UNOPENED:
            raise RuntimeError(f"coordinator is {self.state.value}")
        try:
            self._open()
        except BaseException:
            self._resources.close()
            self.state = State.CLOSED
            raise
        self.state = State.OPEN
        c = self.config
        log.info(
            "coordinator up: fleet %s, %s, db %s",
            c.fleet_id,
            "joining " + ",".join(c.connect) if c.connect else "router on " + ",".join(c.listen),
            c.database_url,
        )
        return self

    def _open(self) -> None:
        c, release = self.config, self._resources.callback
        # Credentials first: a wrong folder or a plain endpoint fails before anything is opened.
        security = Security.load(c.credentials) if c.credentials else None
        if security is not None:
            security.check_endpoints(c.listen_endpoints + c.connect)
        self.http = self._bind_http()
        if self.http is not None:
            release(self.http.close)
        self.engine = open_engine(c.database_url)
        release(self.engine.dispose)
        self.db = session_factory(self.engine)
        with self.db() as db:
            self._rejections_at_open = {r.reason: r.count for r in db.scalars(select(Rejection))}
        self.blobs = BlobStore(c.blob_dir)
        release(self.blobs.close)
        self._build_parts(security)
        release(self._release_leases)  # before taking them: one taken and the next failing is released
        self._renew_leases()
        self.zenoh = zenoh.open(self._zenoh_config(security))
        release(self.zenoh.close)
        release(self._undeclare_publishers)
        release(self.models.close)
        release(self.save_rejections)  # once the workers have stopped counting, the store still open
        for worker in (self.ingest, self.presence, self.store_probe):
            worker.start()
            release(worker.stop)
        self._declared = self._declare()
        release(self._undeclare)
        if self.retrainer is not None:
            release(self.retrainer.stop)
        # The leases go as soon as this process stops deciding, so a standby takes over at once.
        release(self._release_leases)
        self._control.start()
        release(self._stop_control)
        if self.http is not None:
            self.http.start()
        if c.alert_urls:
            self.alerts = AlertNotifier(c.alert_urls, self.seen, every_s=c.alert_every_s)
            self.alerts.start()
            release(self.alerts.stop)

    def _build_parts(self, security: Security | None) -> None:
        """The workers on the store, none started yet."""
        c = self.config
        self.figures = FiguresCache(self.db, c.blob_dir, ttl_s=c.figures_ttl_s)
        self.store_probe = StoreProbe(self.db, c.blob_dir)
        self.ingest = IngestPipeline(
            EpisodeStore(self.engine, self.blobs, require_consent=c.require_consent),
            self.keys,
            self.decoder,
            queue_max=c.ingest_queue_max,
            batch_max=c.ingest_batch_max,
            rate_limit=RateLimiter(c.episode_rate, c.episode_burst),
            on_stored=self._publish_stored,
        )
        self.presence = PresenceTracker(
            self.db,
            self.keys,
            self.decoder,
            rate_limit=RateLimiter(c.heartbeat_rate, 2 * c.heartbeat_rate),
            require_consent=c.require_consent,
        )
        self.registry = ModelRegistry(self.db, signer=security.signer if security else None)
        self.models = ModelServer(self.db, self.keys, self.registry)
        # Always there: a canary started under another --canary goes on to its decision.
        self.canary = CanaryRollout(
            self.db,
            self.registry,
            c.canary,
            on_event=self.publish_event,
            fence=lambda db: self.leases["control"].fence(db),
        )
        self.curation = CurationFeed(self.db, self.publish_event)
        self.scheduler = (
            Scheduler(
                self.db,
                c.scheduler,
                require_consent=c.require_consent,
                fence=lambda db: self.leases["control"].fence(db),
            )
            if c.scheduler
            else None
        )
        self.calibrator = (
            Calibrator(
                self.db,
                self.registry,
                c.data_dir,
                after=c.retrain.calibrate_after,
                recalibrate_every=c.retrain.recalibrate_every,
                require_consent=c.require_consent,
                on_event=self.publish_event,
                fence=lambda db: self.leases["trainer"].fence(db),
            )
            if c.retrain and c.retrain.calibrate_after
            else None
        )
        self.retrainer = (
            Retrainer(
                self.db,
                self.registry,
                c.data_dir,
                c.database_url,
                c.retrain,
                require_consent=c.require_consent,
                on_event=self.publish_event,
                fence=lambda db: self.leases["trainer"].fence(db),
                canary=c.canary.share > 0,
            )
            if c.retrain
            else None
        )
        holder = f"{socket.gethostname()}:{os.getpid()}:{uuid.uuid4().hex[:8]}"
        # Only a process that can train competes for the trainer lease.
        wanted = [
            role for role in LEASED if role in c.roles and (role != "trainer" or self.retrainer is not None)
        ]
        self.leases = {role: LeaseKeeper(self.db, role, holder, c.lease_s) for role in wanted}

    def _declare(self) -> list:
        """The queryables and subscribers this process serves, by its roles."""
        c, z = self.config, self.zenoh
        return [
            # complete: each delivery goes to one ingest worker, not to all of them (shards.py).
            *(
                z.declare_queryable(key, self.ingest.offer, complete=True)
                for key in (c.shard.complete_keys(self.keys) if "ingest" in c.roles else [])
            ),
            *(
                [z.declare_queryable(self.keys.all_robots("episodes"), self._orphaned_delivery)]
                if "ingest" in c.roles and c.shard.count > 1
                else []
            ),
            z.declare_subscriber(self.keys.all_robots("heartbeat"), self.presence.on_heartbeat),
            z.liveliness().declare_subscriber(
                self.keys.all_robots("alive"), self.presence.on_liveliness, history=True
            ),
            z.declare_queryable(self.keys.all_models, self.models.on_query),
            z.declare_queryable(self.keys.coordinator_status, self._status_query),
        ]

    def _bind_http(self) -> HealthServer | None:
        c = self.config
        if not c.metrics_listen:
            return None
        try:
            return HealthServer(
                c.metrics_listen, registry_for(self), alive=self.alive, readiness=self.readiness
            )
        except OSError as exc:
            if not c.metrics_listen_optional:
                raise
            log.warning("no /metrics, /healthz or /readyz: %s is taken (%s)", c.metrics_listen, exc)
            return None

    def _zenoh_config(self, security: Security | None) -> zenoh.Config:
        c = self.config
        if c.connect:  # join routers; with credentials they hold the access control, we are "coordinator"
            return zenoh_config(
                "peer", connect=c.connect, listen=c.listen_endpoints, tls=security.tls if security else None
            )
        robot_ids = registered_robots(self.db) if security is not None else []
        homes = robots_by_home(self.db) if security is not None else {}
        return router_config(self.keys, c.listen_endpoints, [], security, robot_ids, homes)

    def _stop_control(self) -> None:
        self._stop.set()
        self._control.join(timeout=10)

    def _release_leases(self) -> None:
        for role in sorted(self.holds):
            self.leases[role].release()
        self.holds.clear()

    def _undeclare(self) -> None:
        """Inputs first, before the workers that answer what they hold stop."""
        for entity in self._declared:
            entity.undeclare()

    def _undeclare_publishers(self) -> None:
        for publisher in self._stored_publishers.values():
            publisher.undeclare()

    def close(self) -> None:
        """Stop taking work, then release what `open()` took, newest first."""
        was_open, self.state = self.state is State.OPEN, State.CLOSED
        if was_open:
            self._stop.set()
            if self.http is not None:
                self.http.close()  # first: no scrape reads a store being closed
            self._resources.close()

    def __enter__(self) -> Coordinator:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _publish_stored(self, robot_id: str, payload: zenoh.ZBytes) -> None:
        """Each stored episode, for viewers; skipped while no viewer subscribes (ingest pays nothing)."""
        if self.state is not State.OPEN:
            return
        publisher = self._stored_publishers.get(robot_id)
        if publisher is None:
            publisher = self._stored_publishers[robot_id] = self.zenoh.declare_publisher(
                self.keys.stored(robot_id)
            )
        if publisher.matching_status.matching:
            publisher.put(payload)

    def _orphaned_delivery(self, query: zenoh.Query) -> None:
        """The catch-all: deliveries of another shard reach it only while that shard's worker is down."""
        try:
            robot_id = self.keys.robot_id_of(str(query.key_expr))
        except ProtocolError:
            robot_id = ""
        if robot_id and self.config.shard.owns(robot_id):
            query.drop()  # ours: the complete queryable answers it
        else:
            self.ingest.offer(query)

    def _status_query(self, query: zenoh.Query) -> None:
        query.reply(query.key_expr, json.dumps(self.stats()).encode())
        query.drop()

    def save_rejections(self) -> None:
        """Persist the counts of refused messages, so `fleet status` shows them (and after a restart)."""
        counts = self.decoder.rejected.snapshot()
        if not counts:
            return
        with self.db.begin() as db:
            for reason, n in counts.items():
                row = db.get(Rejection, reason) or Rejection(reason=reason, count=0)
                row.count = self._rejections_at_open.get(reason, 0) + n
                db.merge(row)

    def _renew_leases(self) -> None:
        """Take or renew this process's leases; presence is recorded by the control lease's holder."""
        for role, keeper in self.leases.items():
            held = keeper.acquire()
            if held != (role in self.holds):
                log.info("%s the %s lease (%s)", "took" if held else "lost", role, keeper.holder)
            (self.holds.add if held else self.holds.discard)(role)
        self.presence.set_active("control" in self.holds)
        self._leases_renewed_at = time.monotonic()

    def _control_loop(self) -> None:
        """Scheduling, model pushes and retraining, one round every tick, by their lease holders alone."""
        while not self._stop.wait(self.config.tick_s):
            try:
                self._renew_leases()
                self.control_round()
            except LeaseLost as exc:  # another process holds it now: its round, not ours
                log.warning("%s; this round's writes were not made", exc)
                self._renew_leases()
            except Exception:  # a failing round is logged and the next one tries again
                log.exception("control round failed")

    def control_round(self) -> None:
        if "control" in self.holds:
            if self.scheduler is not None:
                for action in self.scheduler.tick():
                    self.send(action.command)
            self.canary.tick()
            self.curation.tick()
            self.models.tick(self.zenoh)
            self._housekeeping()
        if "trainer" in self.holds and self.retrainer is not None:
            self.retrainer.tick()
            # A calibration promoted during a canary would change the model it is judged against.
            if self.calibrator is not None and not self.retrainer.running and not self.canary.pending():
                self.calibrator.tick()

    def _housekeeping(self, every_s: float = 3600.0) -> None:
        """Hourly: delete what retention says is too old; warn while the current model is tainted."""
        now = time.monotonic()
        if now - self._last_housekeeping < every_s:
            return
        self._last_housekeeping = now
        for home_id, done in apply_retention(self.db, self.blobs).items():
            log.info(
                "retention: %d episodes of home %s deleted (%d images)", done.episodes, home_id, done.blobs
            )
        orphans = collect_orphan_blobs(self.db, self.blobs)
        if orphans:
            log.info("deleted %d image files that no episode names (left by an interrupted ingest)", orphans)
        tainted = tainted_current(self.db)
        if tainted is not None:
            log.warning(
                "the current model %s is tainted (%s): a replacement trained without that home is needed",
                tainted.version,
                tainted.taint_note,
            )

    def send(self, command: Command) -> None:
        self.zenoh.put(self.keys.commands(command.robot_id), encode(command))
        if command.kind in (CommandKind.START_SESSION, CommandKind.STOP_SESSION, CommandKind.CHARGE):
            self.publish_event(
                "session",
                {
                    "robot": command.robot_id,
                    "command": command.kind.value,
                    "session": command.session_id,
                    "home": command.home_id,
                },
            )

    def publish_event(self, kind: str, data: dict) -> None:
        self.zenoh.put(self.keys.event(kind), encode(Event(kind=kind, time=time.time(), data=_plain(data))))

    def problems(self) -> list[str]:
        """What keeps this coordinator from doing its work: dead or stuck workers, a store that takes
        no writes, a closed router, leases not renewed (readiness.py). Empty: healthy and ready."""
        if self.state is not State.OPEN:
            return [f"coordinator is {self.state.value}"]
        control = [] if self._control.is_alive() else ["the control loop is not running"]
        renewed_ago = time.monotonic() - self._leases_renewed_at
        return (
            self.ingest.problems()
            + self.presence.problems()
            + control
            + self.store_probe.problems()
            + router_problems(self.zenoh, self.config.connect)
            + lease_problems(sorted(self.leases), renewed_ago, self.config.lease_s)
            + (self.alerts.worker.problems() if self.alerts is not None else [])
        )

    def alive(self) -> bool:
        """/healthz: open (a dead worker stops the process; see run_coordinator)."""
        return self.state is State.OPEN

    def readiness(self) -> dict[str, object]:
        """/readyz: the verdict of `problems()`, with the leases this process holds."""
        problems = self.problems()
        holds = sorted(self.holds) if self.state is State.OPEN else []
        return {"ready": not problems, "problems": problems, "leases": holds}

    def seen(self) -> Seen:
        """What the alert rules judge now (alerts.py): the fleet's figures only under the control lease."""
        scheduler = self.config.scheduler
        return Seen(
            self.figures.get() if "control" in self.holds else None,
            self.problems(),
            scheduler.min_battery if scheduler is not None else None,
        )

    def stats(self) -> dict[str, object]:
        problems = self.problems()
        if self.state is not State.OPEN:
            return {"healthy": False, "problems": problems}
        s = self.ingest.stats
        return {
            "healthy": not problems,
            "problems": problems,
            "stored": s.stored,
            "duplicates": s.duplicates,
            "busy": s.busy,
            "rate_limited": s.rate_limited,
            "store_errors": s.store_errors,
            "ack_ms_p50": self.ingest.latency.percentile_ms(50),
            "ack_ms_p99": self.ingest.latency.percentile_ms(99),
            "heartbeats": self.presence.heartbeats,
            "heartbeats_dropped": self.presence.dropped,
            "heartbeat_errors": self.presence.errors,
            "rejected": self.decoder.rejected.snapshot(),
            "model_pushes": self.models.pushes,
            "training": self.retrainer.running if self.retrainer else False,
            "leases": sorted(self.holds),
        }


def _plain(data: dict) -> dict:
    """Event data as plain msgpack-able values."""
    return {
        k: (v if isinstance(v, (str, int, float, bool, type(None), list, dict)) else str(v))
        for k, v in data.items()
    }


def run_coordinator(
    config: CoordinatorConfig, stop: threading.Event, report_every_s: float = 10.0, check_every_s: float = 1.0
) -> None:
    """Run until `stop` is set, logging a line of figures every `report_every_s` seconds.

    A worker that dies stops the process (WorkerDied, a non-zero exit): a coordinator that cannot
    ingest must not sit there looking alive; systemd or the container runtime restarts it. A stuck
    worker is reported (unhealthy in `coordinator/status`) and logged, since it may recover.
    """
    with Coordinator(config) as coordinator:
        last_report, last_figures = time.monotonic(), None
        while not stop.wait(check_every_s):
            dead = [w.name for w in coordinator.ingest.workers + [coordinator.presence.worker] if w.died]
            if dead:
                raise WorkerDied(f"worker(s) {', '.join(dead)} died; see the log above")
            if time.monotonic() - last_report >= report_every_s:
                last_report = time.monotonic()
                coordinator.save_rejections()
                stats = coordinator.stats()
                # An idle coordinator stays quiet: a line only when a figure changed.
                figures = {k: v for k, v in stats.items() if not k.startswith("ack_ms")}
                if figures != last_figures or not stats["healthy"]:
                    (log.info if stats["healthy"] else log.error)("%s", stats)
                last_figures = figures
