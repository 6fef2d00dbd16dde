"""The fleet file: homes and robots declared in TOML, reviewable in version control.

    [fleet]
    id = "default"

    [[homes]]
    id = "home-1"
    name = "Flat on Elm Street"
    timezone = "Europe/London"
    hours = ["mon-fri 09:00-17:00", "sat 10:00-14:00"]   # when collection is allowed; omit: always
    retention_days = 365                                  # episodes older than this are deleted
    notes = "cat in the kitchen"
    consent.by = "A. Owner"
    consent.at = 2026-12-01T10:00:00Z
    consent.scope = ["collect", "train"]
    consent.expires = 2027-12-01T00:00:00Z

    [[robots]]
    id = "r1"
    home = "home-1"
    hardware = "LoCoBot base, Dobot Magician arm, Intel NUC"

The simulator reads the same file (`fleet sim up --config`); the keys only it uses (a home's
`kind` and `novel_objects`, a robot's `bias` and `battery`, `[fleet] seed` and `clock_speed`)
are ignored here, and ours there.
"""

from __future__ import annotations

import datetime as dt
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from zoneinfo import ZoneInfo, ZoneInfoNotFoundError

from fleet.admin.errors import FleetFileError
from fleet.protocol.errors import ProtocolError
from fleet.protocol.keys import check_id

SCOPES = ("collect", "train")
# The keys of a robot's `bias` table, which only the simulator reads (sim_fleet/bias.py RobotBias;
# a test keeps the two the same). Checked here too, so that `fleet apply` refuses the file that
# `fleet sim up` would refuse, naming the key.
SIMULATOR_BIAS_KEYS = frozenset(
    {
        "offset_m",
        "scale",
        "rotation_deg",
        "jitter_m",
        "drift_m_per_hour",
        "drift_m_per_100_grasps",
        "step_after_grasps",
        "step_offset_m",
    }
)
ROBOT_STATUSES = ("active", "retired")
_DAYS = ("mon", "tue", "wed", "thu", "fri", "sat", "sun")
_HOURS = re.compile(
    r"^(?P<days>daily|[a-z]{3}(?:-[a-z]{3})?)\s+(?P<start>\d{1,2}:\d{2})-(?P<end>\d{1,2}:\d{2})$"
)


@dataclass(frozen=True)
class Consent:
    by: str
    at: float
    scope: tuple[str, ...] = SCOPES
    expires: float | None = None


@dataclass(frozen=True)
class HomeSpec:
    id: str
    name: str = ""
    timezone: str = "UTC"
    # [[weekday 0-6 or None for every day, start hour, end hour], ...]; None: always open.
    hours: list[list[Any]] | None = None
    notes: str = ""
    retention_days: float | None = None
    consent: Consent | None = None


@dataclass(frozen=True)
class RobotSpec:
    id: str
    home: str | None = None
    hardware: str = ""
    status: str = "active"


@dataclass(frozen=True)
class FleetSpec:
    fleet_id: str = "default"
    homes: tuple[HomeSpec, ...] = ()
    robots: tuple[RobotSpec, ...] = field(default_factory=tuple)


def parse_hours(entries: list[str]) -> list[list[Any]]:
    """'mon-fri 09:00-17:00', 'sat 10:00-14:00', 'daily 08:00-20:00' -> [[day|None, start, end], ...]."""
    rows: list[list[Any]] = []
    for entry in entries:
        m = _HOURS.match(entry.strip().lower())
        if m is None:
            raise FleetFileError(
                f"opening hours {entry!r}: write them like 'mon-fri 09:00-17:00' or 'daily 08:00-20:00'"
            )
        start, end = (_hour(m[k], entry) for k in ("start", "end"))
        if not start < end:
            raise FleetFileError(f"opening hours {entry!r}: the end must come after the start (same day)")
        days = m["days"]
        if days == "daily":
            rows.append([None, start, end])
            continue
        first, _, last = days.partition("-")
        if first not in _DAYS or (last and last not in _DAYS):
            raise FleetFileError(f"opening hours {entry!r}: days are {', '.join(_DAYS)}")
        a, b = _DAYS.index(first), _DAYS.index(last or first)
        rows.extend(
            [d, start, end] for d in (range(a, b + 1) if a <= b else [*range(a, 7), *range(0, b + 1)])
        )
    return rows


def format_hours(rows: list[list[Any]] | None) -> str:
    if not rows:
        return "always"
    return ", ".join(f"{'daily' if d is None else _DAYS[d]} {_clock(s)}-{_clock(e)}" for d, s, e in rows)


def _hour(text: str, entry: str) -> float:
    h, m = (int(x) for x in text.split(":"))
    if not (0 <= h <= 24 and 0 <= m < 60) or (h == 24 and m):
        raise FleetFileError(f"opening hours {entry!r}: {text} is not a time of day")
    return h + m / 60


def _clock(hour: float) -> str:
    return f"{int(hour):02d}:{round((hour % 1) * 60):02d}"


def parse_time(value: Any, what: str) -> float:
    """A TOML date or datetime, an ISO string, or seconds since the epoch -> seconds since the epoch."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    if isinstance(value, dt.datetime):
        return (value if value.tzinfo else value.replace(tzinfo=dt.UTC)).timestamp()
    if isinstance(value, dt.date):
        return dt.datetime(value.year, value.month, value.day, tzinfo=dt.UTC).timestamp()
    if isinstance(value, str):
        try:
            return parse_time(dt.datetime.fromisoformat(value), what)
        except ValueError:
            pass
    raise FleetFileError(f"{what}: {value!r} is not a date or time (TOML: 2026-12-01T10:00:00Z)")


def parse_consent(d: dict[str, Any], home: str) -> Consent:
    unknown = set(d) - {"by", "at", "scope", "expires"}
    if unknown or not d.get("by") or "at" not in d:
        raise FleetFileError(
            f"home {home}: consent needs by and at (and may have scope, expires)"
            f"{'; unknown: ' + ', '.join(sorted(unknown)) if unknown else ''}"
        )
    scope = tuple(d.get("scope", SCOPES))
    if not scope or set(scope) - set(SCOPES):
        raise FleetFileError(f"home {home}: consent scope must be some of {', '.join(SCOPES)}")
    expires = (
        parse_time(d["expires"], f"home {home} consent expires") if d.get("expires") is not None else None
    )
    return Consent(
        by=str(d["by"]), at=parse_time(d["at"], f"home {home} consent at"), scope=scope, expires=expires
    )


def check_timezone(name: str, home: str) -> str:
    try:
        ZoneInfo(name)
    except (ZoneInfoNotFoundError, ValueError) as exc:
        raise FleetFileError(f"home {home}: unknown time zone {name!r}") from exc
    return name


def valid_id(value: Any, what: str) -> str:
    try:
        return check_id(value, what)
    except ProtocolError as exc:
        raise FleetFileError(str(exc)) from exc


def parse(text: str) -> FleetSpec:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise FleetFileError(f"not valid TOML: {exc}") from exc
    homes = []
    for h in data.get("homes", []):
        home_id = valid_id(h.get("id"), "home id")
        hours = h.get("hours")
        homes.append(
            HomeSpec(
                id=home_id,
                name=str(h.get("name", home_id)),
                timezone=check_timezone(str(h.get("timezone", "UTC")), home_id),
                hours=parse_hours(hours) if hours else None,
                notes=str(h.get("notes", "")),
                retention_days=float(h["retention_days"]) if h.get("retention_days") is not None else None,
                consent=parse_consent(h["consent"], home_id) if h.get("consent") else None,
            )
        )
    robots = []
    known = {h.id for h in homes}
    for r in data.get("robots", []):
        robot_id = valid_id(r.get("id"), "robot id")
        home = r.get("home")
        if home is not None and home not in known:
            raise FleetFileError(f"robot {robot_id} is in home {home!r}, which the file does not declare")
        status = str(r.get("status", "active"))
        if status not in ROBOT_STATUSES:
            raise FleetFileError(f"robot {robot_id}: status must be one of {', '.join(ROBOT_STATUSES)}")
        unknown = sorted(set(r.get("bias") or {}) - SIMULATOR_BIAS_KEYS)
        if unknown:
            raise FleetFileError(
                f"robot {robot_id}: unknown bias key{'s' if len(unknown) > 1 else ''} "
                f"{', '.join(map(repr, unknown))} (known: {', '.join(sorted(SIMULATOR_BIAS_KEYS))})"
            )
        robots.append(RobotSpec(id=robot_id, home=home, hardware=str(r.get("hardware", "")), status=status))
    for kind, items in (("home", homes), ("robot", robots)):
        ids = [x.id for x in items]
        if len(ids) != len(set(ids)):
            raise FleetFileError(f"a {kind} id appears twice: {sorted({i for i in ids if ids.count(i) > 1})}")
    fleet_id = valid_id(data.get("fleet", {}).get("id", "default"), "fleet id")
    return FleetSpec(fleet_id=fleet_id, homes=tuple(homes), robots=tuple(robots))


def load(path: Path) -> FleetSpec:
    return parse(Path(path).read_text())
