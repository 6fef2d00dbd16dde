"""What lets an export resume after an interruption: its units, its state file, and the check that
what an earlier run wrote is still right. Shared by the HF export (fleet/store/hf_export.py, whose
unit is a shard) and the LeRobot one (fleet/store/lerobot_export.py, whose unit is a part).

An export streams the selected episodes in ORDER, new ones last, a page at a time (`pages`), and
writes them in units. Each file of a unit is written under a hidden name (`hidden`) and renamed
when the unit is complete (`publish`); only then is the unit recorded in OUT/.fleet-export.json,
beside the export's plan: what decides which episodes it holds and how. A later run keeps the
recorded units while the plan is the same and they still cover the same episodes, and goes on
after the last one's ORDER key; otherwise it starts over, and says why (`StateFile.kept`).
"""

from __future__ import annotations

import json
import os
from collections import Counter
from collections.abc import Iterator, Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import ClassVar, Generic, Self, TypeVar

from sqlalchemy import ColumnElement, RowMapping, func, select, tuple_
from sqlalchemy.orm import Session, sessionmaker

from fleet.store import curation
from fleet.store.blobs import fsync
from fleet.store.schema import EpisodeRow
from fleet.store.selection import ORDER, Selection

STATE = ".fleet-export.json"
EPISODES = EpisodeRow.__table__

# Why the units of an earlier run are thrown away when the plan's entry of that name changed.
CHANGED = {
    "format": "the earlier export was written in another format",
    "selection": "the earlier export was of another selection",
    "homes": "the homes whose consent allows export changed",
    "curation": "episodes were flagged, unflagged or relabelled since",
}


@dataclass(frozen=True)
class Shard:
    """A complete unit of an export, as the state file records it: its file, and what it holds
    (the episodes' count and the last one's ORDER key, for resuming; the rest for the dataset card)."""

    KIND: ClassVar[str] = "shard"  # names the unit in the state file and in why an export restarted

    file: str
    rows: int
    last: tuple[float, str]  # ORDER key of its last episode
    robots: dict[str, int]
    homes: dict[str, int]
    successes: int
    relabelled: int
    flagged: int

    @classmethod
    def from_state(cls, record: dict) -> Self:
        return cls(**{**record, "last": tuple(record["last"])})

    def files(self) -> tuple[str, ...]:
        """The files the unit wrote, relative to the export's folder."""
        return (self.file,)


class ShardStats:
    """What a unit holds, counted as it is written (for the dataset card)."""

    def __init__(self) -> None:
        self.rows = self.successes = self.relabelled = self.flagged = 0
        self.robots: Counter[str] = Counter()
        self.homes: Counter[str] = Counter()
        self.last: tuple[float, str] | None = None

    def add(self, rows: list[RowMapping]) -> None:
        self.rows += len(rows)
        for r in rows:
            self.robots[r["robot_id"]] += 1
            self.homes[r["home_id"]] += 1
            self.successes += bool(r["success"])
            self.relabelled += r["original_success"] is not None
            self.flagged += bool(r["flagged"])
        self.last = (rows[-1]["received_at"], rows[-1]["episode_id"])

    def shard(self, file: str) -> Shard:
        return Shard(
            file,
            self.rows,
            self.last,
            dict(self.robots),
            dict(self.homes),
            self.successes,
            self.relabelled,
            self.flagged,
        )


def plan(
    format: str, sessions: sessionmaker[Session], selection: Selection, homes: list[str], **settings: object
) -> dict:
    """What decides the episodes an export holds and how it writes them (`settings`), as the state
    file holds it (JSON: tuples become lists), so that it compares equal with an earlier run's."""
    decided = {
        "format": format,
        "selection": asdict(selection),
        "homes": homes,
        "curation": curation.last_change(sessions),
        **settings,
    }
    return json.loads(json.dumps(decided))


U = TypeVar("U", bound=Shard)


@dataclass(frozen=True)
class StateFile(Generic[U]):
    """OUT/.fleet-export.json of an export of `plan` whose units are `unit`s."""

    out: Path
    plan: dict
    unit: type[U]

    @property
    def path(self) -> Path:
        return self.out / STATE

    def kept(
        self,
        sessions: sessionmaker[Session],
        condition: ColumnElement[bool],
        reasons: Mapping[str, str] | None = None,
    ) -> tuple[list[U], str | None]:
        """The units an earlier run completed that are still right, or none and why not (None: no
        earlier run). `reasons` says why for the plan's own settings; the caller removes what a
        restart throws away."""
        if not self.path.exists():
            return [], None
        try:
            state = json.loads(self.path.read_text())
        except ValueError:
            return [], "the earlier export's state file is unreadable"
        why = {**CHANGED, **(reasons or {})}
        for key, value in self.plan.items():
            if state.get(key) != value:
                return [], why[key]
        units = [self.unit.from_state(u) for u in state[f"{self.unit.KIND}s"]]
        if any(not (self.out / f).exists() for u in units for f in u.files()):
            return [], f"a {self.unit.KIND} of the earlier export is missing"
        if units:
            with sessions() as db:
                covered = db.scalar(
                    select(func.count()).select_from(EPISODES).where(condition, ~after(units[-1].last))
                )
            if covered != sum(u.rows for u in units):
                return [], f"episodes the written {self.unit.KIND}s cover were added or deleted since"
        return units, None

    def save(self, units: list[U]) -> None:
        """Write the state file whole or not at all."""
        write_whole(
            self.path, json.dumps({**self.plan, f"{self.unit.KIND}s": [asdict(u) for u in units]}, indent=1)
        )

    def earlier_homes(self) -> list[str]:
        """The homes whose episodes an earlier run here may hold (none: no readable state)."""
        try:
            return list(json.loads(self.path.read_text()).get("homes", []))
        except (OSError, ValueError):
            return []


def after(key: tuple[float, str]) -> ColumnElement[bool]:
    """Episodes after `key` in ORDER (a row-value comparison: a range of ORDER's index)."""
    return tuple_(*ORDER) > tuple_(*key)


def pages(
    sessions: sessionmaker[Session],
    condition: ColumnElement[bool],
    start: tuple[float, str] | None,
    size: int,
) -> Iterator[list[RowMapping]]:
    """The selected episodes after `start`, `size` at a time, each page a short read of its own
    (no transaction stays open for the whole export)."""
    while True:
        query = select(EPISODES).where(condition)
        if start is not None:
            query = query.where(after(start))
        with sessions() as db:
            rows = db.execute(query.order_by(*ORDER).limit(size)).mappings().all()
        if not rows:
            return
        yield rows
        start = (rows[-1]["received_at"], rows[-1]["episode_id"])


def hidden(path: Path) -> Path:
    """Where a unit's file is written until the unit is complete: a name that readers skip
    (`datasets`, pyarrow's datasets and lerobot pass over names that start with a dot, and it
    does not end in .parquet)."""
    return path.with_name(f".{path.name}.partial")


def publish(path: Path) -> None:
    """Give a complete file its real name (atomic: a reader sees all of it or none), durably: its
    bytes reach the disk before the name does, and the name before the unit is recorded."""
    fsync(hidden(path))
    os.replace(hidden(path), path)
    fsync(path.parent)


def write_whole(path: Path, text: str) -> None:
    """Write `path` whole or not at all, durably (written aside, then renamed)."""
    aside = path.with_name(f".{path.name}.partial")
    aside.write_text(text)
    fsync(aside)
    os.replace(aside, path)
    fsync(path.parent)
