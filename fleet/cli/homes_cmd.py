"""`fleet homes add|list|show|edit|remove|forget|retention`: the homes robots collect in.

    fleet homes add home-7 --name "Flat 7" --timezone Europe/Paris --hours "mon-fri 09:00-17:00" \\
        --consent-by "C. Owner" --consent-scope collect --consent-scope train
    fleet homes edit home-7 --withdraw-consent      # no more collection there, from now on
    fleet homes forget home-7 --by "operator name"  # and every image from it is deleted
"""

from __future__ import annotations

import datetime as dt
import getpass
import time
from typing import Annotated

import typer
from rich.table import Table

from fleet.cli.admin_common import fail
from fleet.cli.common import make_console
from fleet.cli.options import DEFAULT_DATA_DIR, DataDir, Db, store

app = typer.Typer(
    help="Register homes, their opening hours and their owners' consent; forget a home.", no_args_is_help=True
)
console = make_console()
HomeId = Annotated[str, typer.Argument(help="The home's id.")]
Name = Annotated[str | None, typer.Option(help="A name for people.")]
Timezone = Annotated[
    str | None, typer.Option(help="The home's time zone, e.g. Europe/London (opening hours are in it).")
]
Hours = Annotated[
    list[str] | None,
    typer.Option(help="When collection is allowed, e.g. 'mon-fri 09:00-17:00' (repeatable; none: always)."),
]
Notes = Annotated[str | None, typer.Option(help="Free text for operators.")]
Retention = Annotated[
    float | None, typer.Option(help="Delete this home's episodes once older than this many days.")
]
ConsentBy = Annotated[str | None, typer.Option(help="Who gave consent (the owner's name).")]
ConsentAt = Annotated[str | None, typer.Option(help="When consent was given (ISO date/time; default now).")]
ConsentScope = Annotated[
    list[str] | None, typer.Option(help="What consent covers: collect, train (repeatable; default both).")
]
ConsentExpires = Annotated[str | None, typer.Option(help="When consent ends (ISO date/time).")]


def _when(text: str | None, default: float | None) -> float | None:
    from fleet.admin.errors import FleetFileError
    from fleet.admin.fleet_file import parse_time

    if text is None:
        return default
    try:
        return parse_time(text, "time")
    except FleetFileError as exc:
        fail(str(exc))


def _date(t: float | None) -> str:
    return "-" if t is None else dt.datetime.fromtimestamp(t, dt.UTC).strftime("%Y-%m-%d %H:%M UTC")


@app.command("add")
def add(
    home_id: HomeId,
    name: Name = None,
    timezone: Timezone = "UTC",
    hours: Hours = None,
    notes: Notes = "",
    retention_days: Retention = None,
    consent_by: ConsentBy = None,
    consent_at: ConsentAt = None,
    consent_scope: ConsentScope = None,
    consent_expires: ConsentExpires = None,
    data_dir: DataDir = DEFAULT_DATA_DIR,
    db: Db = None,
) -> None:
    """Register a home (with its owner's consent, or none yet: then nothing is collected there)."""
    from fleet.admin import fleet_file, roster
    from fleet.admin.errors import FleetFileError
    from fleet.store.schema import Home

    try:
        consent = None
        if consent_by:
            consent = fleet_file.parse_consent(
                {
                    "by": consent_by,
                    "at": _when(consent_at, time.time()),
                    "scope": consent_scope or list(fleet_file.SCOPES),
                    "expires": _when(consent_expires, None),
                },
                home_id,
            )
        spec = fleet_file.HomeSpec(
            id=fleet_file.valid_id(home_id, "home id"),
            name=name or home_id,
            timezone=fleet_file.check_timezone(timezone or "UTC", home_id),
            hours=fleet_file.parse_hours(hours) if hours else None,
            notes=notes or "",
            retention_days=retention_days,
            consent=consent,
        )
    except FleetFileError as exc:
        fail(str(exc))
    with store(data_dir, db) as sessions, sessions.begin() as s:
        if s.get(Home, home_id) is not None:
            fail(f"home {home_id} exists: use `fleet homes edit`")
        roster.upsert_home(s, spec, time.time())
    typer.echo(
        f"home {home_id} added"
        + ("" if consent else " (no consent on record: nothing will be collected there)")
    )


@app.command("edit")
def edit(
    home_id: HomeId,
    name: Name = None,
    timezone: Timezone = None,
    hours: Hours = None,
    notes: Notes = None,
    retention_days: Retention = None,
    consent_by: ConsentBy = None,
    consent_at: ConsentAt = None,
    consent_scope: ConsentScope = None,
    consent_expires: ConsentExpires = None,
    withdraw_consent: Annotated[
        bool, typer.Option(help="The owner withdraws consent: no more collection or training from now on.")
    ] = False,
    always_open: Annotated[
        bool, typer.Option(help="Clear the opening hours (collection at any time).")
    ] = False,
    data_dir: DataDir = DEFAULT_DATA_DIR,
    db: Db = None,
) -> None:
    """Change what is given; leave the rest as it is."""
    from fleet.admin import fleet_file
    from fleet.admin.errors import FleetFileError
    from fleet.store.schema import Home

    with store(data_dir, db) as sessions, sessions.begin() as s:
        home = s.get(Home, home_id)
        if home is None:
            fail(f"no home {home_id!r}")
        try:
            if name is not None:
                home.name = name
            if timezone is not None:
                home.timezone = fleet_file.check_timezone(timezone, home_id)
            if hours:
                home.hours = fleet_file.parse_hours(hours)
            if always_open:
                home.hours = None
            if notes is not None:
                home.notes = notes
            if retention_days is not None:
                home.retention_days = retention_days if retention_days > 0 else None
            if consent_by:
                c = fleet_file.parse_consent(
                    {
                        "by": consent_by,
                        "at": _when(consent_at, time.time()),
                        "scope": consent_scope or list(fleet_file.SCOPES),
                        "expires": _when(consent_expires, None),
                    },
                    home_id,
                )
                (
                    home.consent_by,
                    home.consent_at,
                    home.consent_scope,
                    home.consent_expires,
                    home.consent_withdrawn_at,
                ) = c.by, c.at, list(c.scope), c.expires, None
            if withdraw_consent:
                home.consent_withdrawn_at = time.time()
        except FleetFileError as exc:
            fail(str(exc))
    typer.echo(f"home {home_id} updated" + (" (consent withdrawn)" if withdraw_consent else ""))


@app.command("list")
def list_homes(data_dir: DataDir = DEFAULT_DATA_DIR, db: Db = None) -> None:
    """Every home: consent, opening hours, robots and episodes."""
    from sqlalchemy import func, select

    from fleet.admin.fleet_file import format_hours
    from fleet.store.consent import COLLECT, consent_problem
    from fleet.store.schema import EpisodeRow, Home, RobotRow

    table = Table(title="Homes")
    for col in ("home", "name", "consent", "hours", "time zone", "robots", "episodes", "retention"):
        table.add_column(col)
    with store(data_dir, db) as sessions, sessions() as s:
        episodes = dict(
            s.execute(select(EpisodeRow.home_id, func.count()).group_by(EpisodeRow.home_id)).all()
        )
        robots = dict(
            s.execute(
                select(RobotRow.home_id, func.count())
                .where(RobotRow.status == "active")
                .group_by(RobotRow.home_id)
            ).all()
        )
        for h in s.scalars(select(Home).order_by(Home.home_id)):
            problem = consent_problem(h, COLLECT)
            table.add_row(
                h.home_id,
                h.name,
                "[green]yes[/]" if problem is None else f"[red]no[/]: {problem.split(' ', 2)[-1]}",
                format_hours(h.hours),
                h.timezone,
                str(robots.get(h.home_id, 0)),
                str(episodes.get(h.home_id, 0)),
                "-" if h.retention_days is None else f"{h.retention_days:g} days",
            )
    console.print(table)


@app.command("show")
def show(home_id: HomeId, data_dir: DataDir = DEFAULT_DATA_DIR, db: Db = None) -> None:
    """One home in full: consent record, hours, robots, episodes, and what was forgotten."""
    from sqlalchemy import func, select

    from fleet.admin.fleet_file import format_hours
    from fleet.admin.forget import history
    from fleet.store.consent import COLLECT, TRAIN, consent_problem
    from fleet.store.schema import EpisodeRow, Home, RobotRow

    with store(data_dir, db) as sessions:
        with sessions() as s:
            h = s.get(Home, home_id)
            if h is None:
                fail(f"no home {home_id!r}")
            n = s.scalar(select(func.count()).select_from(EpisodeRow).where(EpisodeRow.home_id == home_id))
            robots = [r.robot_id for r in s.scalars(select(RobotRow).where(RobotRow.home_id == home_id))]
        records = history(sessions, [home_id])
    table = Table(show_header=False, title=f"home {h.home_id}")
    rows = [
        ("name", h.name),
        ("time zone", h.timezone),
        ("opening hours", format_hours(h.hours)),
        ("notes", h.notes or "-"),
        ("consent by", h.consent_by or "-"),
        ("consent given", _date(h.consent_at)),
        ("consent scope", ", ".join(h.consent_scope or []) or "-"),
        ("consent expires", _date(h.consent_expires)),
        ("consent withdrawn", _date(h.consent_withdrawn_at)),
        ("may collect now", consent_problem(h, COLLECT) or "yes"),
        ("may train now", consent_problem(h, TRAIN) or "yes"),
        ("retention", "-" if h.retention_days is None else f"{h.retention_days:g} days"),
        ("robots", ", ".join(robots) or "-"),
        ("episodes", str(n)),
    ]
    rows += [
        (
            f"{r.reason} {_date(r.at)}",
            (
                f"by {r.requested_by}: {r.episodes_deleted} episodes, "
                f"{r.blobs_deleted} images ({r.bytes_deleted / 1e6:.1f} MB) deleted; "
                f"models tainted: {', '.join(r.models_tainted) or 'none'}"
            ),
        )
        for r in records
    ]
    for k, v in rows:
        table.add_row(k, v)
    console.print(table)


@app.command("remove")
def remove(home_id: HomeId, data_dir: DataDir = DEFAULT_DATA_DIR, db: Db = None) -> None:
    """Delete a home's record (only once it has no episodes and no active robots)."""
    from fleet.admin.errors import AdminError
    from fleet.admin.roster import remove_home

    with store(data_dir, db) as sessions:
        try:
            remove_home(sessions, home_id)
        except AdminError as exc:
            fail(str(exc))
    typer.echo(f"home {home_id} removed")


@app.command("forget")
def forget(
    home_id: HomeId,
    by: Annotated[str | None, typer.Option(help="Who asks (recorded; default: your user name).")] = None,
    note: Annotated[str, typer.Option(help="Why, for the record.")] = "",
    yes: Annotated[bool, typer.Option("--yes", help="Do not ask for confirmation.")] = False,
    data_dir: DataDir = DEFAULT_DATA_DIR,
    db: Db = None,
) -> None:
    """Withdraw the home's consent and delete every episode and image from it; taint models trained on it."""
    from fleet.admin.errors import AdminError
    from fleet.admin.forget import forget_home
    from fleet.store.blobs import BlobStore

    if not yes and not typer.confirm(
        f"Delete every episode and image of home {home_id}? This cannot be undone"
    ):
        typer.echo("nothing deleted")
        raise typer.Exit(1)
    blobs = BlobStore(data_dir / "blobs")
    with store(data_dir, db) as sessions:
        try:
            done = forget_home(sessions, blobs, home_id, by or getpass.getuser(), note)
        except AdminError as exc:
            fail(str(exc))
        finally:
            blobs.close()
    typer.echo(
        f"home {home_id} forgotten: {done.episodes} episodes and "
        f"{done.blobs} images ({done.bytes / 1e6:.1f} MB) deleted"
    )
    if done.models_tainted:
        typer.secho(
            f"models trained on it, now tainted (never promoted again): {', '.join(done.models_tainted)}",
            fg=typer.colors.YELLOW,
        )
        typer.secho(
            "if one of them is the current model, a coordinator with retraining on trains its replacement "
            "without this home at once; without retraining: `fleet train`, then `fleet models register "
            "MANIFEST --promote`",
            fg=typer.colors.YELLOW,
        )


@app.command("retention")
def retention(data_dir: DataDir = DEFAULT_DATA_DIR, db: Db = None) -> None:
    """Delete now what every home's retention period says is too old (the coordinator does this hourly)."""
    from fleet.admin.forget import apply_retention
    from fleet.store.blobs import BlobStore

    blobs = BlobStore(data_dir / "blobs")
    with store(data_dir, db) as sessions:
        try:
            done = apply_retention(sessions, blobs)
        finally:
            blobs.close()
    for home_id, d in done.items():
        typer.echo(f"home {home_id}: {d.episodes} episodes and {d.blobs} images past retention deleted")
    if not done:
        typer.echo("nothing past retention")
