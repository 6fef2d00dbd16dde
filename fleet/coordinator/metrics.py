"""The coordinator's metrics in the Prometheus exposition format (docs/operations.md lists them).

A custom Collector: at each scrape it reads the counters the coordinator keeps anyway (ingest,
presence, decoder, model pushes, trainings) and the store's figures (figures.py, cached for a
few seconds), so nothing in the ingest path pays for metrics. Each coordinator has a registry of
its own: several run in one test process.

Two kinds of figures:
- this process's own (every coordinator): counters since it started, queue depths, ack latency,
  readiness and leases. Prometheus sums them across the ingest workers of a fleet.
- the fleet's, from the store (robots, homes, sessions, models, blobs): exported only by the
  process holding the control lease, so a fleet of several coordinators exports them once and
  an alert on a robot fires once. `fleet_store_up` says whether the last read of them worked.

Labels: robot, home, model version (the last few promoted and the random policy only), state,
reason, status. Never an episode or session id: one series per episode would grow without bound.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from typing import TYPE_CHECKING

from prometheus_client import CollectorRegistry
from prometheus_client.core import (
    CounterMetricFamily,
    GaugeMetricFamily,
    HistogramMetricFamily,
    Metric,
    SummaryMetricFamily,
)
from prometheus_client.registry import Collector

from fleet.coordinator.figures import FleetFigures
from fleet.protocol import RobotState

if TYPE_CHECKING:
    from fleet.coordinator.service import Coordinator

log = logging.getLogger("fleet.coordinator.metrics")

RANDOM_POLICY = "random"  # the model label of episodes no model chose (as `fleet status` shows it)


def registry_for(coordinator: Coordinator) -> CollectorRegistry:
    registry = CollectorRegistry(auto_describe=False)
    registry.register(CoordinatorCollector(coordinator))
    return registry


class CoordinatorCollector(Collector):
    def __init__(self, coordinator: Coordinator) -> None:
        self.coordinator = coordinator

    def collect(self) -> Iterator[Metric]:
        yield from self._process()
        if "control" not in self.coordinator.holds:
            return
        try:
            figures = self.coordinator.figures.get()
        except Exception as exc:  # a scrape still shows this process's own figures
            log.warning("reading the store's figures for /metrics failed: %s", exc)
            yield _gauge("fleet_store_up", "Whether the last read of the store's figures worked.", 0)
            return
        yield _gauge("fleet_store_up", "Whether the last read of the store's figures worked.", 1)
        yield from fleet_metrics(figures)
        scheduler = self.coordinator.config.scheduler
        if scheduler is not None:
            yield _gauge(
                "fleet_battery_charge_threshold_ratio",
                "The scheduler sends a robot to charge when a battery falls below this share.",
                scheduler.min_battery,
            )

    def _process(self) -> Iterator[Metric]:
        c = self.coordinator
        s = c.ingest.stats
        stored_by_robot, refused_by_reason = s.tallies()
        stored = CounterMetricFamily(
            "fleet_episodes_stored", "Episodes this process stored (first delivery).", labels=["robot"]
        )
        for robot, n in sorted(stored_by_robot.items()):
            stored.add_metric([robot], n)
        yield stored
        yield CounterMetricFamily(
            "fleet_episodes_duplicate", "Deliveries of episodes already stored (acked again).", s.duplicates
        )
        refused = CounterMetricFamily(
            "fleet_episodes_refused",
            "Episode deliveries this process refused, by reason (busy and rate_limited: retried later).",
            labels=["reason"],
        )
        for reason, n in sorted(
            (refused_by_reason | {"busy": s.busy, "rate_limited": s.rate_limited}).items()
        ):
            refused.add_metric([reason], n)
        yield refused
        yield CounterMetricFamily(
            "fleet_store_errors", "Episodes not acknowledged because the store failed.", s.store_errors
        )
        messages = CounterMetricFamily(
            "fleet_messages_refused",
            "Messages of every kind the decoders refused, by reason.",
            labels=["reason"],
        )
        for reason, n in sorted(c.decoder.rejected.snapshot().items()):
            messages.add_metric([reason], n)
        yield messages
        yield _gauge(
            "fleet_ingest_queue_depth", "Episode deliveries waiting to be validated.", c.ingest.queue_depth
        )
        yield _gauge(
            "fleet_ingest_queue_capacity",
            "Deliveries the ingest queue holds before answering busy.",
            c.config.ingest_queue_max,
        )
        yield _gauge(
            "fleet_heartbeat_queue_depth",
            "Heartbeats and liveliness changes waiting to be written.",
            c.presence.queue_depth,
        )
        buckets, total = c.ingest.latency.histogram()
        yield HistogramMetricFamily(
            "fleet_ack_latency_seconds",
            "From a delivery's arrival to its ack: this coordinator's share of an agent's wait.",
            buckets=[(_le(bound), n) for bound, n in buckets],
            sum_value=total,
        )
        yield CounterMetricFamily("fleet_heartbeats", "Heartbeats written.", c.presence.heartbeats)
        yield CounterMetricFamily(
            "fleet_heartbeats_dropped",
            "Heartbeats dropped (over a robot's rate, queue full).",
            c.presence.dropped,
        )
        yield CounterMetricFamily(
            "fleet_heartbeat_errors", "Heartbeats the database refused.", c.presence.errors
        )
        yield CounterMetricFamily(
            "fleet_model_pushes", "Model announcements sent to robots.", c.models.pushes
        )
        yield from _training(c)
        yield _gauge(
            "fleet_coordinator_ready",
            "1 while this coordinator is ready (/readyz): workers alive, store writable, router open.",
            0 if c.problems() else 1,
        )
        leases = GaugeMetricFamily(
            "fleet_coordinator_lease_held",
            "Leases this process competes for: 1 while it holds one.",
            labels=["lease"],
        )
        for lease in sorted(c.leases):
            leases.add_metric([lease], 1 if lease in c.holds else 0)
        yield leases


def _training(c: Coordinator) -> Iterator[Metric]:
    r = c.retrainer
    if r is None:
        return
    yield _gauge("fleet_training_running", "1 while a training runs.", 1 if r.running else 0)
    runs = CounterMetricFamily(
        "fleet_training_runs", "Trainings this process ran, by result.", labels=["result"]
    )
    for result in ("finished", "failed"):
        runs.add_metric([result], r.runs[result])
    yield runs
    yield SummaryMetricFamily(
        "fleet_training_duration_seconds",
        "Wall-clock seconds of this process's trainings.",
        count_value=sum(r.runs.values()),
        sum_value=r.run_seconds,
    )


def fleet_metrics(f: FleetFigures) -> Iterator[Metric]:
    """The store's figures: robots, homes, sessions, models, blobs."""
    yield from _robots(f)
    yield from _homes(f)
    sessions = GaugeMetricFamily("fleet_sessions", "Collection sessions by state.", labels=["state"])
    for state in sorted(set(f.sessions) | {"planned", "active", "ended"}):
        sessions.add_metric([state], f.sessions.get(state, 0))
    yield sessions
    yield from _models(f)
    yield from _canary(f)
    yield _gauge(
        "fleet_episodes_last_received_timestamp_seconds",
        "When the newest stored episode arrived (0: none yet).",
        f.last_received_at,
    )
    yield _gauge("fleet_blob_store_bytes", "Bytes of images in the blob store.", f.blobs.bytes)
    yield _gauge("fleet_blob_store_files", "Image files in the blob store.", f.blobs.files)
    yield _gauge(
        "fleet_blob_store_disk_used_ratio", "Share of the blob store's disk in use.", f.blobs.disk_used_ratio
    )
    yield _gauge(
        "fleet_blob_store_disk_free_bytes", "Free bytes on the blob store's disk.", f.blobs.disk_free_bytes
    )
    yield _gauge("fleet_store_read_seconds", "How long the last read of the store's figures took.", f.read_s)


def _robots(f: FleetFigures) -> Iterator[Metric]:
    labels = ["robot", "home"]
    online = GaugeMetricFamily(
        "fleet_robot_online", "1 while the robot's liveliness token is seen.", labels=labels
    )
    state = GaugeMetricFamily(
        "fleet_robot_state", "1 for the state the robot last reported.", labels=[*labels, "state"]
    )
    battery = GaugeMetricFamily(
        "fleet_robot_battery_ratio", "Charge the robot last reported, 0..1.", labels=[*labels, "battery"]
    )
    pending = GaugeMetricFamily(
        "fleet_robot_pending_episodes", "Episodes in the robot's outbox at its last heartbeat.", labels=labels
    )
    episodes = GaugeMetricFamily("fleet_robot_episodes", "Episodes of the robot in the store.", labels=labels)
    model = GaugeMetricFamily(
        "fleet_robot_model_info", "The model the robot last reported running.", labels=[*labels, "version"]
    )
    seen = GaugeMetricFamily(
        "fleet_robot_last_seen_timestamp_seconds",
        "When the coordinator last heard of the robot.",
        labels=labels,
    )
    for r in f.robots:
        key = [r.robot_id, r.home_id or ""]
        online.add_metric(key, 1 if r.online else 0)
        for s in RobotState:
            state.add_metric([*key, s.value], 1 if r.state == s.value else 0)
        for which, level in (("base", r.battery_base), ("computer", r.battery_computer)):
            if level is not None:
                battery.add_metric([*key, which], level)
        pending.add_metric(key, r.pending_episodes)
        episodes.add_metric(key, r.episodes)
        model.add_metric([*key, r.model_version or RANDOM_POLICY], 1)
        if r.last_seen is not None:
            seen.add_metric(key, r.last_seen)
    yield from (online, state, battery, pending, episodes, model, seen)
    grasps = GaugeMetricFamily(
        "fleet_robot_live_grasps",
        "Grasps in the store by robot and by the model that chose them (recent models only).",
        labels=["robot", "model"],
    )
    success = GaugeMetricFamily(
        "fleet_robot_live_success_ratio",
        "Share of those grasps that succeeded.",
        labels=["robot", "model"],
    )
    for live in f.live:
        key = [live.robot_id, live.model_version or RANDOM_POLICY]
        grasps.add_metric(key, live.grasps)
        success.add_metric(key, live.successes / live.grasps)
    yield from (grasps, success)


def _homes(f: FleetFigures) -> Iterator[Metric]:
    is_open = GaugeMetricFamily(
        "fleet_home_open", "1 inside the home's opening hours (wall clock).", labels=["home"]
    )
    allowed = GaugeMetricFamily(
        "fleet_home_consent_collect", "1 while the owner's consent covers collection now.", labels=["home"]
    )
    expiry = GaugeMetricFamily(
        "fleet_home_consent_expiry_timestamp_seconds",
        "When the owner's consent ends (homes whose consent has an end).",
        labels=["home"],
    )
    episodes = GaugeMetricFamily("fleet_home_episodes", "Episodes of the home in the store.", labels=["home"])
    for h in f.homes:
        is_open.add_metric([h.home_id], 1 if h.open else 0)
        allowed.add_metric([h.home_id], 1 if h.collection_allowed else 0)
        if h.consent_expires is not None:
            expiry.add_metric([h.home_id], h.consent_expires)
        episodes.add_metric([h.home_id], h.episodes)
    yield from (is_open, allowed, expiry, episodes)


def _models(f: FleetFigures) -> Iterator[Metric]:
    m = f.models
    by_status = GaugeMetricFamily(
        "fleet_models",
        "Models in the registry by status (candidate, canary, promoted, rejected, retired).",
        labels=["status"],
    )
    for status in sorted(set(m.by_status) | {"candidate", "canary", "promoted", "rejected", "retired"}):
        by_status.add_metric([status], m.by_status.get(status, 0))
    yield by_status
    yield CounterMetricFamily(
        "fleet_model_promotions", "Promotion records taken (promotions and rollbacks).", m.promotions
    )
    if m.current is not None:
        version, promoted_at = m.current
        yield _gauge("fleet_model_current_info", "The promoted model.", 1, version=version)
        yield _gauge(
            "fleet_model_promoted_timestamp_seconds", "When the current model was promoted.", promoted_at
        )
    if m.last_rejected is not None:
        version, at = m.last_rejected
        yield _gauge(
            "fleet_model_last_rejected_timestamp_seconds",
            "When the newest rejected model was made.",
            at,
            version=version,
        )


def _canary(f: FleetFigures) -> Iterator[Metric]:
    """The running canary's figures, or else the last decided one's (canary.py, canary_rollout.py)."""
    c = f.canary
    yield _gauge(
        "fleet_canary_active", "1 while a canary runs.", 1 if c is not None and c.status == "running" else 0
    )
    counts = GaugeMetricFamily(
        "fleet_canaries", "Canaries by status (running, promoted, rolled_back).", labels=["status"]
    )
    for status in ("running", "promoted", "rolled_back"):
        counts.add_metric([status], c.by_status.get(status, 0) if c is not None else 0)
    yield counts
    if c is None:
        return
    yield _gauge(
        "fleet_canary_info",
        "The running or latest canary: its model, the model it is judged against, its status.",
        1,
        version=c.version,
        base=c.base_version,
        status=c.status,
    )
    if c.figures is None:
        return
    grasps = GaugeMetricFamily(
        "fleet_canary_grasps",
        "Grasps the canary is judged on: the canaries on the candidate (candidate), the same robots on the "
        "current model before (same_robots; weighted to the candidate's robots, effective size), the other "
        "robots on it meanwhile (others) and before (others_before; weighted to their mix meanwhile).",
        labels=["group"],
    )
    success = GaugeMetricFamily(
        "fleet_canary_success_ratio", "Share of those grasps that succeeded.", labels=["group"]
    )
    groups = {
        "candidate": c.figures.candidate,
        "same_robots": c.figures.same_robots,
        "others": c.figures.others,
        "others_before": c.figures.others_before,
    }
    for group, tally in groups.items():
        if tally is not None:
            grasps.add_metric([group], tally.trials)
            if tally.rate is not None:
                success.add_metric([group], tally.rate)
    yield from (grasps, success)
    bounds = {
        "fleet_canary_difference": ("The candidate's success rate minus the reference's.", "difference"),
        "fleet_canary_difference_lower": ("Lower bound of that difference at the look's level.", "lower"),
        "fleet_canary_difference_upper": ("Upper bound of that difference at the look's level.", "upper"),
    }
    for name, (documentation, attr) in bounds.items():
        family = GaugeMetricFamily(name, documentation, labels=["versus"])
        for comparison in c.figures.comparisons:
            if comparison.difference is not None:
                family.add_metric([comparison.versus], getattr(comparison, attr))
        yield family
    yield _gauge("fleet_canary_looks_taken", "Looks the canary's sequential test has taken.", c.figures.look)
    yield _gauge("fleet_canary_looks", "Looks the canary's sequential test takes at most.", c.figures.looks)
    yield _gauge(
        "fleet_canary_level", "One-sided level of each look's tests (alpha / looks).", c.figures.level
    )


def _gauge(name: str, documentation: str, value: float, **labels: str) -> GaugeMetricFamily:
    family = GaugeMetricFamily(name, documentation, labels=list(labels))
    family.add_metric(list(labels.values()), value)
    return family


def _le(bound: float) -> str:
    return "+Inf" if bound == float("inf") else repr(bound)
