"""Running canaries: the state machine the control loop drives, under the control lease.

With `--canary SHARE`, a model that passes the offline gate is not promoted: the registry gives it
the status "canary" (registry.judge). The next round of the control-lease holder starts its canary
(`CanaryRollout.tick`): it picks the canary robots (canary.choose_canaries, among the online robots
that have grasped with the current model), takes the next promotion number for a canary record
signed for those robots alone (fleet/protocol/signing.py), and stores the canary in the database;
the model push then sends the candidate to those robots and the current model to the rest. Every
few seconds it reads their live grasp success and applies the rule (canary.decide), then:

- promote: the candidate is promoted fleet-wide (a new promotion record, above the canary's);
- roll back: the candidate is rejected, and the current model's promotion record is issued again
  under the next number, so the canary robots, whose last record is the canary's, take it back
  (a record below theirs would be refused as a downgrade).

Every write is fenced by the control lease (fleet/store/leases.py), as the trainer's verdicts are by
the trainer's, and made in one transaction with the decision it records; the canary's robots, the
rule it runs under and the looks taken live in its row, so a restarted coordinator, or the one that
takes the lease over, goes on with the same canary. One canary runs at a time; a model that passes
the gate meanwhile waits its turn, and of those waiting only the newest (trained on the most data)
is run, the older ones rejected as superseded. A canary ends without a look when its model stops
being what it was started on: promoted or rejected by hand, tainted by a forgotten home, or the
current model changed under it (`fleet models promote|rollback`, a tainted model's replacement).

The first model is not canaried (registry.judge promotes it at once): its canary could not be rolled
back, since the random policy has no promotion record to send the robots back with, and a command
to drop a model without one would be the downgrade path the signed records close.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass

from sqlalchemy import ColumnElement, case, func, select
from sqlalchemy.orm import Session, sessionmaker

from fleet.coordinator.canary import (
    Action,
    CanaryConfig,
    Eligible,
    Figures,
    Tally,
    choose_canaries,
    decide,
    describe,
    figures_from_json,
    figures_json,
    pooled,
    weighted_history,
)
from fleet.coordinator.model_registry import Fence, ModelRegistry, next_promotion_seq
from fleet.store.schema import Canary, EpisodeRow, Model, RobotRow

log = logging.getLogger("fleet.canary")

RUNNING, PROMOTED, ROLLED_BACK = "running", "promoted", "rolled_back"


@dataclass(frozen=True)
class CanaryState:
    """The running canary, or else the latest decided one, and how many ended each way (metrics)."""

    version: str
    base_version: str
    status: str
    robots: list[str]
    figures: Figures | None
    reason: str
    by_status: dict[str, int]


class CanaryRollout:
    def __init__(
        self,
        sessions: sessionmaker[Session],
        registry: ModelRegistry,
        config: CanaryConfig,
        *,
        on_event: Callable[[str, dict], None] = lambda kind, data: None,
        fence: Fence = lambda db: None,
    ) -> None:
        self.sessions = sessions
        self.registry = registry
        self.config = config
        self.on_event = on_event
        # The control lease's check, run inside every transaction that records a step of a canary.
        self.fence = fence
        self._last_read = -float("inf")
        self._waiting_for_robots: str | None = None

    def pending(self) -> bool:
        """A model is in canary, running or waiting its turn (calibration waits meanwhile)."""
        with self.sessions() as db:
            return bool(db.scalar(select(func.count()).select_from(Model).where(Model.status == "canary")))

    def tick(self) -> None:
        """Start the next canary, or follow the running one; at most once per `every_s`."""
        if time.monotonic() - self._last_read < self.config.every_s:
            return
        self._last_read = time.monotonic()
        with self.sessions() as db:
            row = db.scalars(select(Canary).where(Canary.status == RUNNING)).first()
        if row is None:
            self._start_next()
        else:
            self._follow(row)

    # -- starting ---------------------------------------------------------------------------
    def _start_next(self) -> None:
        waiting = [m for m in self.registry.list() if m.status == "canary"]
        if not waiting:
            return
        model, current = waiting[-1], self.registry.current()
        if current is None:  # registry.judge canaries only a replacement: a store edited by hand
            return
        eligible = self._eligible(current)
        if not eligible:
            if self._waiting_for_robots != model.version:
                log.info(
                    "canary of %s waits for an online robot that has grasped with %s",
                    model.version,
                    current.version,
                )
                self._waiting_for_robots = model.version
            return
        robots = choose_canaries(self.config.share, eligible, model.version)
        with self.sessions.begin() as db:
            seq = next_promotion_seq(db)
            row = db.get(Model, model.version)
            if row.status != "canary":
                return
            row.promotion_seq, row.promotion_kind = seq, "canary"
            row.promotion_signature = (
                self.registry.signer.sign_canary(row.version, row.sha256, seq, robots)
                if self.registry.signer
                else None
            )
            for older in waiting[:-1]:
                superseded = db.get(Model, older.version)
                superseded.status = "rejected"
                superseded.note = f"superseded by {model.version} before its canary; {older.note}"[:500]
            c = self.config
            db.add(
                Canary(
                    version=model.version,
                    base_version=current.version,
                    robots=robots,
                    status=RUNNING,
                    started_at=time.time(),
                    min_grasps=c.min_grasps,
                    max_grasps=c.max_grasps,
                    alpha=c.alpha,
                    looks=0,
                    reason="",
                )
            )
            self.fence(db)
        log.info("canary of %s against %s started on %s", model.version, current.version, ", ".join(robots))
        self.on_event(
            "canary_started",
            {
                "version": model.version,
                "base": current.version,
                "robots": robots,
                "min_grasps": self.config.min_grasps,
                "max_grasps": self.config.max_grasps,
                "alpha": self.config.alpha,
                "gate": model.note,
                "superseded": [m.version for m in waiting[:-1]],
            },
        )

    def _eligible(self, current: Model) -> list[Eligible]:
        """Online active robots with grasps on the current model (they have a history to compare with)."""
        known = set(current.manifest.get("config", {}).get("robot_ids", []))
        with self.sessions() as db:
            robots = {
                r.robot_id: r.home_id or ""
                for r in db.scalars(
                    select(RobotRow).where(RobotRow.status == "active", RobotRow.online.is_(True))
                )
            }
            grasped = set(
                db.scalars(
                    select(EpisodeRow.robot_id)
                    .where(EpisodeRow.model_version == current.version, EpisodeRow.robot_id.in_(robots))
                    .group_by(EpisodeRow.robot_id)
                )
            )
        return [Eligible(r, home, r in known) for r, home in sorted(robots.items()) if r in grasped]

    # -- following --------------------------------------------------------------------------
    def _follow(self, row: Canary) -> None:
        model, current = self.registry.get(row.version), self.registry.current()
        if model.status == "promoted":
            self._end(row, PROMOTED, "promoted by command")
        elif current is None or current.version != row.base_version:
            now = current.version if current is not None else "none"
            self._end(row, ROLLED_BACK, f"the current model changed from {row.base_version} to {now}")
        elif model.status != "canary":
            self._end(row, ROLLED_BACK, f"its model was {model.status} by command")
        elif model.tainted:
            self._roll_back(row, model.taint_note, None)
        elif not self._any_active(row.robots):
            self._roll_back(row, "none of its robots is active any more", None)
        else:
            self._judge(row)

    def _judge(self, row: Canary) -> None:
        with self.sessions() as db:
            candidate, history, others = read_tallies(db, row)
        decision = decide(
            pooled(candidate),
            weighted_history(candidate, history),
            None if others is None else (pooled(others[0]), weighted_history(*others)),
            min_grasps=row.min_grasps,
            max_grasps=row.max_grasps,
            alpha=row.alpha,
            looks_done=row.looks,
        )
        if decision.action is Action.PROMOTE:
            self._promote(row, decision.reason, decision.figures)
        elif decision.action is Action.ROLL_BACK:
            self._roll_back(row, decision.reason, decision.figures)
        else:
            with self.sessions.begin() as db:
                stored = db.get(Canary, row.version)
                stored.figures, stored.looks = figures_json(decision.figures), decision.figures.look
                self.fence(db)
            if decision.figures.look > row.looks:
                log.info("canary of %s, %s: %s", row.version, decision.reason, describe(decision.figures))

    def _promote(self, row: Canary, reason: str, figures: Figures) -> None:
        note = f"canary on {', '.join(row.robots)}: {reason}"

        def record(db: Session) -> None:  # in promote's own transaction, fenced like it
            self.fence(db)
            _close(db, row.version, PROMOTED, reason, figures)

        self.registry.promote(row.version, note=note[:500], fence=record)
        self._announce("canary_promoted", row, reason, figures)
        self.on_event("model_promoted", {"version": row.version, "reason": note})

    def _roll_back(self, row: Canary, reason: str, figures: Figures | None) -> None:
        """Reject the candidate; the current model's record again, numbered above the canary's."""
        signer = self.registry.signer
        with self.sessions.begin() as db:
            seq = next_promotion_seq(db)
            base = db.get(Model, row.base_version)
            base.promotion_seq, base.promotion_kind = seq, "rollback"
            base.promotion_signature = (
                signer.sign_promotion(base.version, base.sha256, seq, "rollback") if signer else None
            )
            candidate = db.get(Model, row.version)
            candidate.status, candidate.note = "rejected", f"canary rolled back: {reason}"[:500]
            _close(db, row.version, ROLLED_BACK, reason, figures)
            self.fence(db)
        self._announce("canary_rolled_back", row, reason, figures)

    def _end(self, row: Canary, status: str, reason: str) -> None:
        """End a canary whose model or base changed by other hands; its model keeps what they gave it."""
        with self.sessions.begin() as db:
            candidate = db.get(Model, row.version)
            if status == ROLLED_BACK and candidate.status == "canary":
                candidate.status, candidate.note = "rejected", f"canary stopped: {reason}"[:500]
            _close(db, row.version, status, reason, None)
            self.fence(db)
        self._announce("canary_promoted" if status == PROMOTED else "canary_rolled_back", row, reason, None)

    def _announce(self, kind: str, row: Canary, reason: str, figures: Figures | None) -> None:
        log.info("canary of %s: %s (%s)", row.version, kind, reason)
        self.on_event(
            kind,
            {
                "version": row.version,
                "base": row.base_version,
                "robots": list(row.robots),
                "reason": reason,
                "figures": figures_json(figures) if figures is not None else None,
                "summary": describe(figures) if figures is not None else reason,
            },
        )

    def _any_active(self, robots: list[str]) -> bool:
        with self.sessions() as db:
            return bool(
                db.scalar(
                    select(func.count())
                    .select_from(RobotRow)
                    .where(RobotRow.robot_id.in_(robots), RobotRow.status == "active")
                )
            )


def _close(db: Session, version: str, status: str, reason: str, figures: Figures | None) -> None:
    stored = db.get(Canary, version)
    stored.status, stored.decided_at, stored.reason = status, time.time(), reason[:500]
    if figures is not None:
        stored.figures, stored.looks = figures_json(figures), figures.look


Tallies = dict[str, Tally]  # per robot


def read_tallies(db: Session, row: Canary) -> tuple[Tallies, Tallies, tuple[Tallies, Tallies] | None]:
    """Per canary robot, its grasps on the candidate and on the current model; per other robot, its
    grasps on the current model since the canary started and before it (None when no active robot
    is left outside it). Flagged episodes are left out, as they are of every evaluation."""
    wins = func.sum(case((EpisodeRow.success, 1), else_=0))
    counted = EpisodeRow.flagged.is_(False)
    candidate: dict[str, Tally] = {}
    history: dict[str, Tally] = {}
    for robot, version, n, s in db.execute(
        select(EpisodeRow.robot_id, EpisodeRow.model_version, func.count(), wins)
        .where(
            counted,
            EpisodeRow.robot_id.in_(row.robots),
            EpisodeRow.model_version.in_([row.version, row.base_version]),
        )
        .group_by(EpisodeRow.robot_id, EpisodeRow.model_version)
    ):
        (candidate if version == row.version else history)[robot] = Tally(int(s or 0), n)
    outside = db.scalar(
        select(func.count())
        .select_from(RobotRow)
        .where(RobotRow.status == "active", RobotRow.robot_id.not_in(row.robots))
    )
    if not outside:
        return candidate, history, None

    def others(when: ColumnElement[bool]) -> Tallies:
        on_current = EpisodeRow.model_version == row.base_version
        query = (
            select(EpisodeRow.robot_id, func.count(), wins)
            .where(counted, EpisodeRow.robot_id.not_in(row.robots), on_current, when)
            .group_by(EpisodeRow.robot_id)
        )
        return {robot: Tally(int(s or 0), n) for robot, n, s in db.execute(query)}

    meanwhile, before = (
        others(EpisodeRow.received_at >= row.started_at),
        others(EpisodeRow.received_at < row.started_at),
    )
    return candidate, history, (meanwhile, before)


def running_canary(sessions: sessionmaker[Session]) -> Canary | None:
    """The canary running now, if any (what the model push sends to whom)."""
    with sessions() as db:
        return db.scalars(select(Canary).where(Canary.status == RUNNING)).first()


def read_canary(db: Session) -> CanaryState | None:
    """The running canary, or else the latest decided one; None before the first."""
    rows = list(db.scalars(select(Canary).order_by(Canary.started_at)))
    if not rows:
        return None
    row = next((r for r in rows if r.status == RUNNING), rows[-1])
    by_status: dict[str, int] = {}
    for r in rows:
        by_status[r.status] = by_status.get(r.status, 0) + 1
    figures = figures_from_json(row.figures) if row.figures else None
    return CanaryState(
        row.version, row.base_version, row.status, list(row.robots), figures, row.reason, by_status
    )


def summaries(sessions: sessionmaker[Session]) -> dict[str, str]:
    """Per model version, its canary in one line: where it ran, how it ended, its latest figures with
    their intervals (the reason of a decision is in the model's note; of an end without figures, here)."""
    with sessions() as db:
        rows = list(db.scalars(select(Canary)))
    out = {}
    for r in rows:
        head = {RUNNING: "running", PROMOTED: "promoted", ROLLED_BACK: "rolled back"}[r.status]
        line = f"{head} on {', '.join(r.robots)} against {r.base_version}"
        out[r.version] = line + (
            f": {describe(figures_from_json(r.figures))}"
            if r.figures
            else f": {r.reason}"
            if r.reason
            else ""
        )
    return out
