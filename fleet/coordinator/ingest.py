"""The ingest path: episode queries in, durable storage, acks out.

An agent sends each episode as a Zenoh query on `robots/<id>/episodes`; the reply is the ack.
Queries wait in a bounded queue. Two threads form a pipeline: the validator takes them in
batches and decodes each (refusals are answered at once); the writer stores each valid batch in
one transaction and replies only after it commits. While the writer waits on fsync, the
validator is already decoding the next batch. When the queue is
full the query is answered "busy" at once, so a flood is refused, never buffered without bound,
and the agent simply retries later from its outbox. A robot over its rate limit is answered
"rate_limited" the same way, before its query takes a place in the queue.

No message can stop the pipeline: anything a decoder raises is a refusal of that one query, and a
batch the database refuses is stored again episode by episode (EpisodeStore.store_batch), so that
only the episode at fault is refused (with its reason, counted) and the others are stored. Each
thread beats a clock on every round; `problems()` says when one has died or stopped beating, and
the coordinator reports itself unhealthy.
"""

from __future__ import annotations

import bisect
import collections
import errno
import functools
import logging
import queue
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import zenoh

from fleet.coordinator.limits import RateLimiter
from fleet.coordinator.workers import Worker
from fleet.protocol import Ack, AckStatus, Decoder, Episode, Keys, ProtocolError, Refusal, encode
from fleet.store.episodes import EpisodeStore

log = logging.getLogger("fleet.ingest")


@dataclass
class IngestStats:
    stored: int = 0
    duplicates: int = 0
    busy: int = 0
    rate_limited: int = 0
    store_errors: int = 0
    # By robot and by refusal reason (both bounded sets), for /metrics' labels (metrics.py).
    stored_by_robot: collections.Counter[str] = field(default_factory=collections.Counter, repr=False)
    refused_by_reason: collections.Counter[str] = field(default_factory=collections.Counter, repr=False)
    lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def add(self, **counts: int) -> None:
        with self.lock:
            for name, n in counts.items():
                setattr(self, name, getattr(self, name) + n)

    def tally(self, *, stored_by: Iterable[str] = (), refused: Iterable[str] = ()) -> None:
        with self.lock:
            self.stored_by_robot.update(stored_by)
            self.refused_by_reason.update(refused)

    def tallies(self) -> tuple[dict[str, int], dict[str, int]]:
        """(stored by robot, refused by reason), copied under the lock."""
        with self.lock:
            return dict(self.stored_by_robot), dict(self.refused_by_reason)


# Upper bounds (seconds) of the ack latency histogram's buckets: a loopback ack takes a few ms,
# the 400-agent p99 was 0.45-0.75 s (docs/reliability.md), and an agent gives up after 5 s.
ACK_BUCKETS_S = (0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0)


class AckLatency:
    """Seconds from a delivery's arrival to its ack, over the last `window` acks (the
    coordinator's own share of what an agent waits: queueing, decoding, storing)."""

    def __init__(self, window: int = 10_000) -> None:
        self._lock = threading.Lock()
        self._seconds: collections.deque[float] = collections.deque(maxlen=window)
        # Since the start, for a Prometheus histogram: acks per bucket (the last: above them all).
        self._in_bucket = [0] * (len(ACK_BUCKETS_S) + 1)
        self._sum_s = 0.0

    def add(self, seconds: float) -> None:
        with self._lock:
            self._seconds.append(seconds)
            self._in_bucket[bisect.bisect_left(ACK_BUCKETS_S, seconds)] += 1
            self._sum_s += seconds

    def histogram(self) -> tuple[list[tuple[float, int]], float]:
        """([(upper bound, acks at or below it)...] ending with (inf, all acks), sum of seconds)."""
        with self._lock:
            counts, total = list(self._in_bucket), self._sum_s
        cumulative = [sum(counts[: i + 1]) for i in range(len(counts))]
        return list(zip((*ACK_BUCKETS_S, float("inf")), cumulative, strict=True)), total

    def percentile_ms(self, q: float) -> float | None:
        with self._lock:
            values = sorted(self._seconds)
        return 1000 * values[min(len(values) - 1, int(q / 100 * len(values)))] if values else None


class IngestPipeline:
    def __init__(
        self,
        store: EpisodeStore,
        keys: Keys,
        decoder: Decoder,
        *,
        queue_max: int = 2048,
        queue_max_bytes: int = 256 << 20,
        batch_max: int = 128,
        linger_s: float = 0.004,
        rate_limit: RateLimiter | None = None,
        on_stored: Callable[[str, zenoh.ZBytes], None] | None = None,
    ) -> None:
        self.store = store
        self.keys = keys
        self.decoder = decoder
        self.batch_max = batch_max
        self.linger_s = linger_s
        self.rate_limit = rate_limit
        # Called with (robot id, payload) for each newly stored episode, after its ack: viewers.
        self.on_stored = on_stored
        self.stats = IngestStats()
        # Bounded by bytes as well as by count: 2,048 queries of 8 MB each would be 16 GB.
        self.queue_max_bytes = queue_max_bytes
        self._queued_bytes = 0
        self._bytes_lock = threading.Lock()
        self._queue: queue.Queue[zenoh.Query] = queue.Queue(maxsize=queue_max)
        self._valid: queue.Queue[list[tuple[zenoh.Query, Episode]] | None] = queue.Queue(maxsize=64)
        self._stop = threading.Event()
        self.workers = [
            Worker("ingest-validate", self._validate_loop),
            Worker("ingest-write", self._write_loop),
        ]
        self.latency = AckLatency()
        self._arrived: dict[int, float] = {}  # id(query) -> when it was offered, while queued

    def start(self) -> None:
        for w in self.workers:
            w.start()

    def stop(self) -> None:
        self._stop.set()
        for w in self.workers:
            w.join(timeout=10)

    def offer(self, query: zenoh.Query) -> None:
        """Zenoh callback: enqueue, or answer at once when the robot is over its rate or the queue is full."""
        if self.rate_limit is not None and not self.rate_limit.allow(str(query.key_expr)):
            self.stats.add(rate_limited=1)
            _answer(
                query,
                lambda: query.reply_err(b"rate_limited: too many episodes from this robot, retry later"),
            )
            return
        size = len(query.payload) if query.payload is not None else 0
        with self._bytes_lock:
            full = self._queued_bytes + size > self.queue_max_bytes
            if not full:
                self._queued_bytes += size
        if full:
            self.stats.add(busy=1)
            _answer(query, lambda: query.reply_err(b"busy: ingest queue full, retry later"))
            return
        self._arrived[id(query)] = time.monotonic()
        try:
            self._queue.put_nowait(query)
        except queue.Full:
            self._arrived.pop(id(query), None)
            self._dequeued(query)
            self.stats.add(busy=1)
            _answer(query, lambda: query.reply_err(b"busy: ingest queue full, retry later"))

    @property
    def queue_depth(self) -> int:
        """Deliveries waiting to be validated."""
        return self._queue.qsize()

    def _dequeued(self, query: zenoh.Query) -> None:
        with self._bytes_lock:
            self._queued_bytes -= len(query.payload) if query.payload is not None else 0

    def _validate_loop(self, beat: Callable[[], None]) -> None:
        while not self._stop.is_set():
            beat()
            try:
                first = self._queue.get(timeout=0.2)
            except queue.Empty:
                continue
            batch = [first]
            while len(batch) < self.batch_max:
                try:
                    batch.append(self._queue.get_nowait())
                except queue.Empty:
                    break
            for q in batch:
                self._dequeued(q)
            valid = self._validate(batch)
            if valid:
                self._valid.put(valid)
        self._valid.put(None)
        self._drain_as_busy()

    def _validate(self, queries: list[zenoh.Query]) -> list[tuple[zenoh.Query, Episode]]:
        valid: list[tuple[zenoh.Query, Episode]] = []
        for q in queries:
            try:
                episode = self._decode(q)
            except ProtocolError as exc:
                self.stats.tally(refused=[exc.reason])
                self._reply(q, Ack(episode_id="", status=AckStatus.REJECTED, reason=str(exc)))
                continue
            except Exception as exc:  # a decoder bug must cost one query, never the thread
                log.exception("decoding a delivery failed")
                self.decoder.rejected.add(Refusal.INTERNAL_ERROR)
                self.stats.tally(refused=[Refusal.INTERNAL_ERROR])
                self._reply(
                    q,
                    Ack(
                        episode_id="",
                        status=AckStatus.REJECTED,
                        reason=Refusal.INTERNAL_ERROR.explain(type(exc).__name__),
                    ),
                )
                continue
            valid.append((q, episode))
        return valid

    def _write_loop(self, beat: Callable[[], None]) -> None:
        """Write everything validated so far as one transaction: the busier, the bigger the batch."""
        stopping = False
        while not stopping:
            beat()
            try:
                first = self._valid.get(timeout=0.2)
            except queue.Empty:
                if self._stop.is_set() and self.workers[0].died:
                    return  # stopping, and no end-of-batches mark will come from a dead validator
                continue
            if first is None:
                return
            batch = list(first)
            # Linger a moment for the rest of a burst: one more fsync round costs more than this.
            deadline = time.monotonic() + self.linger_s
            while len(batch) < self.batch_max:
                try:
                    more = self._valid.get(timeout=max(0.0, deadline - time.monotonic()))
                except queue.Empty:
                    break
                if more is None:
                    stopping = True
                    break
                batch.extend(more)
            self._write(batch)

    def _write(self, valid: list[tuple[zenoh.Query, Episode]]) -> None:
        try:
            statuses = self.store.store_batch([e for _, e in valid])
        except Exception as exc:  # the disk or database failed: no ack, the agents keep them
            self.stats.add(store_errors=len(valid))
            if isinstance(exc, OSError) and exc.errno == errno.ENOSPC:
                log.error(
                    (
                        "the blob disk is full (%s): %d episodes not acknowledged; "
                        "they wait in the agents' outboxes until there is room"
                    ),
                    exc,
                    len(valid),
                )
            else:
                log.error("storing %d episodes failed, not acknowledged: %s", len(valid), exc)
            message = f"store_failed: {exc}".encode()
            for q, _ in valid:
                self._arrived.pop(id(q), None)
                _answer(q, lambda q=q: q.reply_err(message))
            return
        self.stats.add(
            stored=sum(v.status is AckStatus.STORED for v in statuses),
            duplicates=sum(v.status is AckStatus.DUPLICATE for v in statuses),
        )
        stored = [
            (e.robot_id, q.payload)
            for (q, e), verdict in zip(valid, statuses, strict=True)
            if verdict.status is AckStatus.STORED
        ]
        self.stats.tally(
            stored_by=[robot_id for robot_id, _ in stored],
            refused=[v.refusal for v in statuses if v.refusal is not None],
        )
        for (q, episode), verdict in zip(valid, statuses, strict=True):
            if verdict.refusal is not None:
                self.decoder.rejected.add(verdict.refusal)
                log.warning("episode %s refused: %s", episode.episode_id, verdict.reason)
            self._reply(q, Ack(episode_id=episode.episode_id, status=verdict.status, reason=verdict.reason))
        if self.on_stored is not None:
            for robot_id, payload in stored:
                self.on_stored(robot_id, payload)

    def problems(self) -> list[str]:
        return [p for w in self.workers for p in w.problems()]

    def _decode(self, q: zenoh.Query) -> Episode:
        try:
            key_robot = self.keys.robot_id_of(str(q.key_expr))
        except ProtocolError as exc:
            self.decoder.rejected.add(exc.reason)
            raise
        if q.payload is None:
            self.decoder.rejected.add(Refusal.EMPTY)
            raise ProtocolError(Refusal.EMPTY, "query carries no payload")
        return self.decoder.decode(Episode, q.payload.to_bytes(), key_robot_id=key_robot)

    def _reply(self, q: zenoh.Query, ack: Ack) -> None:
        arrived = self._arrived.pop(id(q), None)
        _answer(q, lambda: q.reply(q.key_expr, encode(ack)))
        if arrived is not None:
            self.latency.add(time.monotonic() - arrived)

    def _drain_as_busy(self) -> None:
        while True:
            try:
                q = self._queue.get_nowait()
            except queue.Empty:
                return
            self._arrived.pop(id(q), None)
            _answer(q, functools.partial(q.reply_err, b"busy: coordinator stopping"))


def _answer(query: zenoh.Query, reply: Callable[[], None]) -> None:
    """Send one reply and finish the query; a query whose asker or session is gone is let go."""
    try:
        reply()
    except zenoh.ZError as exc:
        log.debug("could not answer a query: %s", exc)
    finally:
        query.drop()
