"""The fleet's roster: homes and robots in the coordinator's store: add, edit, retire, and apply a
fleet file.

Applying a fleet file is idempotent: each home and robot in the file is compared with the store,
and only what differs is written; applying the same file again changes nothing. Homes and robots
that the file does not mention are left alone (removing them is an explicit command).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from sqlalchemy import func, select
from sqlalchemy.orm import Session, sessionmaker

from fleet.admin.errors import AdminError
from fleet.admin.fleet_file import Consent, FleetSpec, HomeSpec, RobotSpec
from fleet.store.schema import EpisodeRow, Home, RobotRow


@dataclass(frozen=True)
class Change:
    kind: str  # "home" | "robot"
    id: str
    action: str  # "added" | "changed"
    fields: tuple[str, ...] = ()

    def __str__(self) -> str:
        return f"{self.kind} {self.id}: {self.action}" + (
            f" ({', '.join(self.fields)})" if self.fields else ""
        )


def home_values(spec: HomeSpec) -> dict[str, object]:
    c: Consent | None = spec.consent
    return {
        "name": spec.name or spec.id,
        "timezone": spec.timezone,
        "hours": spec.hours,
        "notes": spec.notes,
        "retention_days": spec.retention_days,
        "consent_by": c.by if c else None,
        "consent_at": c.at if c else None,
        "consent_scope": list(c.scope) if c else None,
        "consent_expires": c.expires if c else None,
    }


def robot_values(spec: RobotSpec) -> dict[str, object]:
    return {"home_id": spec.home, "hardware": spec.hardware, "status": spec.status}


def _update(row: object, values: dict[str, object]) -> tuple[str, ...]:
    changed = tuple(k for k, v in values.items() if getattr(row, k) != v)
    for k in changed:
        setattr(row, k, values[k])
    return changed


def upsert_home(db: Session, spec: HomeSpec, now: float) -> Change | None:
    values = home_values(spec)
    row = db.get(Home, spec.id)
    if row is None:
        db.add(Home(home_id=spec.id, created_at=now, **values))
        return Change("home", spec.id, "added")
    changed = _update(row, values)
    if "consent_at" in changed and spec.consent is not None:
        # A new consent record replaces a withdrawn one; re-applying the withdrawn one does not.
        row.consent_withdrawn_at = None
    return Change("home", spec.id, "changed", changed) if changed else None


def upsert_robot(db: Session, spec: RobotSpec, now: float) -> Change | None:
    values = robot_values(spec)
    row = db.get(RobotRow, spec.id)
    if row is None:
        db.add(RobotRow(robot_id=spec.id, first_seen=now, **values))
        return Change("robot", spec.id, "added")
    changed = _update(row, values)
    return Change("robot", spec.id, "changed", changed) if changed else None


def apply(sessions: sessionmaker[Session], spec: FleetSpec, *, dry_run: bool = False) -> list[Change]:
    """Make the store match the file's homes and robots; returns what changed (in one transaction)."""
    now = time.time()
    with sessions() as db, db.begin():
        changes = [c for h in spec.homes if (c := upsert_home(db, h, now))]
        db.flush()
        changes += [c for r in spec.robots if (c := upsert_robot(db, r, now))]
        if dry_run:
            db.rollback()
    return changes


def withdrawn_consents(sessions: sessionmaker[Session], spec: FleetSpec) -> list[tuple[str, float]]:
    """(home, when) for each home whose consent the file declares but the store holds withdrawn:
    re-applying the same consent record does not undo a withdrawal, so the user must be told."""
    with sessions() as db:
        out = []
        for h in spec.homes:
            row = db.get(Home, h.id)
            if h.consent is not None and row is not None and row.consent_withdrawn_at is not None:
                out.append((h.id, row.consent_withdrawn_at))
    return out


def remove_home(sessions: sessionmaker[Session], home_id: str) -> None:
    """Delete a home's record; refused while it still has episodes or robots (forget it first)."""
    with sessions.begin() as db:
        home = db.get(Home, home_id)
        if home is None:
            raise AdminError(f"no home {home_id!r}")
        episodes = db.scalar(
            select(func.count()).select_from(EpisodeRow).where(EpisodeRow.home_id == home_id)
        )
        if episodes:
            raise AdminError(
                f"home {home_id} still has {episodes} episodes: "
                f"`fleet homes forget {home_id}` deletes them first"
            )
        robots = list(
            db.scalars(
                select(RobotRow.robot_id).where(RobotRow.home_id == home_id, RobotRow.status == "active")
            )
        )
        if robots:
            raise AdminError(
                f"robots {', '.join(robots)} are assigned to home {home_id}: move or retire them first"
            )
        db.delete(home)


def simulated_fleet(robots: dict[str, str], now: float | None = None) -> FleetSpec:
    """A fleet file for simulated robots (robot id -> home id): each home's "owner" consents."""
    now = time.time() if now is None else now
    consent = Consent(by="simulated owner", at=now - 1.0)
    homes = tuple(HomeSpec(id=h, name=h, consent=consent) for h in sorted(set(robots.values())))
    return FleetSpec(homes=homes, robots=tuple(RobotSpec(id=r, home=h) for r, h in sorted(robots.items())))
