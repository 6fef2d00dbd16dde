"""The fleet's alerts, declared once: as Prometheus rules, and evaluated here for fleets without one.

    fleet coordinator alert-rules > deploy/prometheus/fleet-alert-rules.yml   # the rules file
    fleet coordinator up --alert-url 'mailto://...' --alert-url 'json://host:port'   # apprise URLs

Each rule carries its PromQL over the metrics of metrics.py, how long it must hold (`for`), and
the same condition in Python over the same figures (figures.py). With `--alert-url`, the
coordinator evaluates them every `every_s` and sends an alert through apprise when it starts
firing, once (de-duplicated by its name and labels), and a resolved message when it stops. The
fleet's rules are judged by the process holding the control lease only (as metrics.py exports
the fleet's figures from it alone), the coordinator's own readiness by every process. What has
fired is kept in memory: after a restart, an alert still firing is sent once more.
"""

from __future__ import annotations

import json
import logging
import re
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

from fleet.coordinator.figures import FleetFigures
from fleet.coordinator.workers import Worker

log = logging.getLogger("fleet.alerts")

# A delivery window keeps up to 8 episodes in flight, so an outbox that rose by 10 has grown by
# more than one window's jitter.
BACKLOG_RISE = 10
BACKLOG_WINDOW_S = 600.0
STALL_S = 300.0
CONSENT_WARNING_S = 7 * 86400.0
DISK_USED_MAX = 0.9

Labels = dict[str, str]


@dataclass(frozen=True)
class Seen:
    """What the rules judge: the store's figures (None where this process does not hold the control
    lease), this coordinator's problems, and its recent outbox figures per robot."""

    figures: FleetFigures | None
    problems: list[str]
    charge_threshold: float | None = None
    # (wall clock, robot -> pending episodes), oldest first, over the last BACKLOG_WINDOW_S and more.
    pending_history: list[tuple[float, dict[str, int]]] = field(default_factory=list)


@dataclass(frozen=True)
class Rule:
    name: str
    # PromQL over metrics.py's metrics, for Prometheus' rules file.
    expr: str
    # How long the condition must hold before the alert fires.
    for_s: float
    severity: str  # warning | critical
    # One line for a person; {label} is replaced by the alert's label.
    summary: str
    # The same condition in Python: the labels of every alert it holds for now.
    check: Callable[[Seen, float], list[Labels]]
    # "fleet": judged on the store's figures; "process": on this coordinator itself.
    scope: str = "fleet"


def _offline(seen: Seen, now: float) -> list[Labels]:
    closed = {h.home_id for h in seen.figures.homes if not h.open}
    return [
        {"robot": r.robot_id, "home": r.home_id or ""}
        for r in seen.figures.robots
        if not r.online and r.home_id not in closed
    ]


def _battery_low(seen: Seen, now: float) -> list[Labels]:
    if seen.charge_threshold is None:
        return []
    return [
        {"robot": r.robot_id, "home": r.home_id or ""}
        for r in seen.figures.robots
        if r.state == "collecting"
        and r.battery_base is not None
        and r.battery_computer is not None
        and min(r.battery_base, r.battery_computer) < seen.charge_threshold
    ]


def _ingest_stalled(seen: Seen, now: float) -> list[Labels]:
    f = seen.figures
    waiting = sum(r.pending_episodes for r in f.robots if r.online)
    return [{}] if waiting > 0 and now - f.last_received_at > STALL_S else []


def _backlog_growing(seen: Seen, now: float) -> list[Labels]:
    """Higher by BACKLOG_RISE than BACKLOG_WINDOW_S ago, and never lower than then in between."""
    history = seen.pending_history
    then = [i for i, (t, _) in enumerate(history) if t <= now - BACKLOG_WINDOW_S]
    if not then:
        return []
    start, window = history[then[-1]][1], [p for _, p in history[then[-1] :]]
    alerts = []
    for r in seen.figures.robots:
        before = start.get(r.robot_id)
        values = [p[r.robot_id] for p in window if r.robot_id in p]
        if before is not None and r.pending_episodes - before >= BACKLOG_RISE and min(values) >= before:
            alerts.append({"robot": r.robot_id, "home": r.home_id or ""})
    return alerts


def _model_rejected(seen: Seen, now: float) -> list[Labels]:
    m = seen.figures.models
    if m.last_rejected is None:
        return []
    version, at = m.last_rejected
    return [{"version": version}] if at > (m.current[1] if m.current else 0.0) else []


def _consent_expiring(seen: Seen, now: float) -> list[Labels]:
    return [
        {"home": h.home_id}
        for h in seen.figures.homes
        if h.consent_expires is not None and h.consent_expires - now < CONSENT_WARNING_S
    ]


def _disk_full(seen: Seen, now: float) -> list[Labels]:
    return [{}] if seen.figures.blobs.disk_used_ratio > DISK_USED_MAX else []


def _not_ready(seen: Seen, now: float) -> list[Labels]:
    return [{}] if seen.problems else []


RULES: tuple[Rule, ...] = (
    Rule(
        "FleetRobotOffline",
        "fleet_robot_online == 0 unless on(home) fleet_home_open == 0",
        300,
        "warning",
        "robot {robot} (home {home}) is offline during the home's opening hours",
        _offline,
    ),
    Rule(
        "FleetRobotBatteryLow",
        "(min by (robot, home) (fleet_robot_battery_ratio)"
        " < on() group_left() max(fleet_battery_charge_threshold_ratio))"
        ' and on(robot) fleet_robot_state{state="collecting"} == 1',
        60,
        "warning",
        "robot {robot} (home {home}) collects with a battery below its charge threshold",
        _battery_low,
    ),
    Rule(
        "FleetIngestStalled",
        "sum(fleet_robot_pending_episodes and on(robot) fleet_robot_online == 1) > 0"
        f" and on() time() - max(fleet_episodes_last_received_timestamp_seconds) > {STALL_S:g}",
        120,
        "critical",
        f"no episode stored for {STALL_S / 60:g} minutes while online robots have episodes waiting",
        _ingest_stalled,
    ),
    Rule(
        "FleetOutboxBacklogGrowing",
        f"fleet_robot_pending_episodes - fleet_robot_pending_episodes offset {BACKLOG_WINDOW_S / 60:g}m"
        f" >= {BACKLOG_RISE}"
        f" and min_over_time(fleet_robot_pending_episodes[{BACKLOG_WINDOW_S / 60:g}m])"
        f" >= fleet_robot_pending_episodes offset {BACKLOG_WINDOW_S / 60:g}m",
        0,
        "warning",
        f"robot {{robot}} (home {{home}}): its outbox grew by {BACKLOG_RISE} or more"
        f" over {BACKLOG_WINDOW_S / 60:g} minutes",
        _backlog_growing,
    ),
    Rule(
        "FleetModelRejected",
        "fleet_model_last_rejected_timestamp_seconds"
        " > on() group_left() (max(fleet_model_promoted_timestamp_seconds) or vector(0))",
        0,
        "warning",
        "model {version} was rejected by the gate, and none was promoted since",
        _model_rejected,
    ),
    Rule(
        "FleetConsentExpiring",
        f"fleet_home_consent_expiry_timestamp_seconds - time() < {CONSENT_WARNING_S:g}",
        0,
        "warning",
        f"the consent of home {{home}}'s owner ends within {CONSENT_WARNING_S / 86400:g} days",
        _consent_expiring,
    ),
    Rule(
        "FleetBlobDiskFull",
        f"fleet_blob_store_disk_used_ratio > {DISK_USED_MAX:g}",
        300,
        "critical",
        f"the blob store's disk is more than {DISK_USED_MAX:.0%} full",
        _disk_full,
    ),
    Rule(
        "FleetCoordinatorNotReady",
        "fleet_coordinator_ready == 0",
        60,
        "critical",
        "a coordinator is not ready (see its /readyz)",
        _not_ready,
        scope="process",
    ),
)


def rules_file(rules: tuple[Rule, ...] = RULES, for_s: dict[str, float] | None = None) -> str:
    """The Prometheus rules file of `rules` (YAML); `for_s` overrides durations by name (tests)."""
    lines = [
        "# Generated by `fleet coordinator alert-rules` from fleet/coordinator/alerts.py: edit there.",
        "groups:",
        "  - name: fleet",
        "    rules:",
    ]
    for rule in rules:
        duration = (for_s or {}).get(rule.name, rule.for_s)
        summary = re.sub(r"\{(\w+)\}", r"{{ $labels.\1 }}", rule.summary)
        lines += [
            f"      - alert: {rule.name}",
            f"        expr: {json.dumps(rule.expr)}",
            f"        for: {_duration(duration)}",
            "        labels:",
            f"          severity: {rule.severity}",
            "        annotations:",
            f"          summary: {json.dumps(summary)}",
        ]
    return "\n".join(lines) + "\n"


def _duration(seconds: float) -> str:
    return f"{seconds / 60:g}m" if seconds and seconds % 60 == 0 else f"{seconds:g}s"


def check_urls(urls: list[str]) -> None:
    """ValueError naming the first URL apprise does not understand."""
    if not urls:
        return
    import apprise

    for url in urls:
        if not apprise.Apprise().add(url):
            raise ValueError(f"not a notification URL apprise knows: {url!r}")


class AlertNotifier:
    """Evaluates the rules every `every_s` and sends what starts and stops firing."""

    def __init__(
        self,
        urls: list[str],
        observe: Callable[[], Seen],
        *,
        every_s: float = 15.0,
        rules: tuple[Rule, ...] = RULES,
    ) -> None:
        import apprise  # only a coordinator that sends alerts pays for the import

        check_urls(urls)
        self._apprise = apprise.Apprise()
        for url in urls:
            self._apprise.add(url)
        self._notify_type = apprise.NotifyType
        self.observe = observe
        self.every_s = every_s
        self.rules = rules
        self._since: dict[tuple[str, tuple], float] = {}  # condition holding since (wall clock)
        self._firing: set[tuple[str, tuple]] = set()  # sent as firing, not yet resolved
        self._pending: deque[tuple[float, dict[str, int]]] = deque()
        self._stop = threading.Event()
        self.rounds = 0  # rounds judged since start: what a wait for "a few more rounds" counts
        self.worker = Worker("alerts", self._loop)

    def start(self) -> None:
        self.worker.start()

    def stop(self) -> None:
        self._stop.set()
        self.worker.join(timeout=30)

    def _loop(self, beat: Callable[[], None]) -> None:
        while not self._stop.wait(self.every_s):
            try:
                self.evaluate(beat)
            except Exception:  # the store may be away for a round: the next one tries again
                log.exception("evaluating the alert rules failed")
            self.rounds += 1
            beat()

    def evaluate(self, beat: Callable[[], None] = lambda: None) -> None:
        """One round: judge every rule, send what began or stopped firing (sends count as progress)."""
        now = time.time()
        seen = self._with_history(self.observe(), now)
        for rule in self.rules:
            if rule.scope == "fleet" and seen.figures is None:
                # Another process judges the fleet: what fired here stays as it was, and what was
                # only holding starts its duration again when this process judges it next.
                self._since = {k: t for k, t in self._since.items() if k[0] != rule.name}
                continue
            holding = {(rule.name, tuple(sorted(labels.items()))) for labels in rule.check(seen, now)}
            for key in [k for k in self._since if k[0] == rule.name and k not in holding]:
                del self._since[key]
            for key in holding:
                self._since.setdefault(key, now)
                if key not in self._firing and now - self._since[key] >= rule.for_s:
                    if self._send(rule, key, resolved=False):
                        self._firing.add(key)
                    beat()
            for key in [k for k in self._firing if k[0] == rule.name and k not in holding]:
                if self._send(rule, key, resolved=True):
                    self._firing.discard(key)
                beat()

    def _with_history(self, seen: Seen, now: float) -> Seen:
        if seen.figures is None:
            return seen
        self._pending.append((now, {r.robot_id: r.pending_episodes for r in seen.figures.robots}))
        # Keep one sample at least BACKLOG_WINDOW_S old: the rule compares with it.
        while len(self._pending) > 1 and self._pending[1][0] <= now - BACKLOG_WINDOW_S:
            self._pending.popleft()
        return Seen(seen.figures, seen.problems, seen.charge_threshold, list(self._pending))

    def _send(self, rule: Rule, key: tuple[str, tuple], *, resolved: bool) -> bool:
        labels = dict(key[1])
        title = f"[{'RESOLVED' if resolved else 'FIRING'}] {rule.name}"
        body = rule.summary.format_map(_Missing(labels))
        if labels:
            body += " (" + ", ".join(f"{k}={v}" for k, v in labels.items()) + ")"
        kind = self._notify_type
        notify_type = (
            kind.SUCCESS if resolved else kind.FAILURE if rule.severity == "critical" else kind.WARNING
        )
        if not self._apprise.notify(body=body, title=title, notify_type=notify_type):
            log.warning("could not send %s (%s); trying again next round", title, body)
            return False
        log.info("sent %s: %s", title, body)
        return True


class _Missing(dict):
    """Formats a label the alert does not carry as '?' rather than failing."""

    def __missing__(self, key: str) -> str:
        return "?"
