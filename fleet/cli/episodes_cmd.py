"""`fleet episodes list|show|flag|unflag|relabel`: curating the store's grasp episodes.

    fleet episodes list --robot r3 --failure --since 2026-12-01
    fleet episodes show 3f2a9c1e                     # every field; the image saved to a file
    fleet episodes flag 3f2a9c1e 77b0e4d2 --reason "camera fogged"
    fleet episodes relabel 3f2a9c1e --success --reason "lifted, the sensor missed it"

Flagged episodes stay in the store, out of training, evaluation and exports; every change is
recorded with who, when and why (fleet/store/curation.py). An id may be given by its first
characters (at least 6), where they name one episode.
"""

from __future__ import annotations

import datetime as dt
import getpass
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from rich.table import Table

from fleet.cli.admin_common import fail
from fleet.cli.common import make_console
from fleet.cli.options import DEFAULT_DATA_DIR, DataDir, Db, store

if TYPE_CHECKING:  # every `fleet` command loads this module; only these need SQL
    from fleet.store.curation import Change
    from fleet.store.schema import EpisodeRow

app = typer.Typer(help="Find, inspect, flag and relabel grasp episodes.", no_args_is_help=True)
console = make_console()
EpisodeId = Annotated[str, typer.Argument(help="An episode id, or its first characters.")]
EpisodeIds = Annotated[list[str], typer.Argument(help="Episode ids, or their first characters.")]
Reason = Annotated[str, typer.Option(help="Why (recorded with the change).")]
By = Annotated[str | None, typer.Option(help="Who (recorded; default: your user name).")]


def _when(t: float | None) -> str:
    return "-" if t is None else dt.datetime.fromtimestamp(t, dt.UTC).strftime("%Y-%m-%d %H:%M:%S UTC")


def _label(success: bool, original: bool | None) -> str:
    text = "success" if success else "failure"
    return text if original is None else f"{text} (relabelled; was {'success' if original else 'failure'})"


@app.command("list")
def list_episodes(
    robot: Annotated[str | None, typer.Option(help="Only this robot's.")] = None,
    home: Annotated[str | None, typer.Option(help="Only this home's.")] = None,
    session: Annotated[str | None, typer.Option(help="Only this collection session's.")] = None,
    since: Annotated[
        str | None, typer.Option(help="Only those received since (ISO date/time, e.g. 2026-12-01).")
    ] = None,
    success: Annotated[
        bool | None, typer.Option("--success/--failure", help="Only successes, or only failures.")
    ] = None,
    flagged: Annotated[
        bool | None, typer.Option("--flagged/--not-flagged", help="Only flagged ones, or only the others.")
    ] = None,
    limit: Annotated[int, typer.Option(min=1, help="Show at most this many (the newest).")] = 50,
    data_dir: DataDir = DEFAULT_DATA_DIR,
    db: Db = None,
) -> None:
    """The newest episodes that match, with their labels and flags."""
    from fleet.admin.errors import FleetFileError
    from fleet.admin.fleet_file import parse_time
    from fleet.store.queries import EpisodeFilter, find_episodes

    try:
        since_t = parse_time(since, "--since") if since is not None else None
    except FleetFileError as exc:
        fail(str(exc))
    where = EpisodeFilter(robot, home, session, since_t, success, flagged)
    with store(data_dir, db) as sessions:
        total, rows = find_episodes(sessions, where, limit)
    table = Table(title=f"{len(rows)} of {total} episodes, newest first")
    table.add_column("episode", no_wrap=True, min_width=36)  # whole: what the other commands take
    for column in ("robot", "home", "session", "received", "grasp (u, v, angle)", "label", "flagged"):
        table.add_column(column)
    for e in rows:
        angle = "-" if e.theta_deg is None else f"{e.theta_deg:+.0f}°"
        table.add_row(
            e.episode_id,
            e.robot_id,
            e.home_id,
            e.session_id or "-",
            _when(e.received_at),
            f"{e.u:.0f}, {e.v:.0f}, {angle}",
            _label(e.success, e.original_success),
            "[bold red]flagged[/]" if e.flagged else "",
        )
    console.print(table)


@app.command("show")
def show(
    episode_id: EpisodeId,
    image: Annotated[
        Path | None, typer.Option(help="Where to save the image (default: episode-<id>.png here).")
    ] = None,
    data_dir: DataDir = DEFAULT_DATA_DIR,
    db: Db = None,
) -> None:
    """Every field of one episode and its curation history; the image is saved to a file."""
    from fleet.store import curation
    from fleet.store.blobs import BlobStore
    from fleet.store.errors import CurationError
    from fleet.store.schema import EpisodeRow

    with store(data_dir, db) as sessions:
        with sessions() as s:
            try:
                (full_id,) = curation.resolve(s, [episode_id])
            except CurationError as exc:
                fail(str(exc))
            e = s.get(EpisodeRow, full_id)
        changes = curation.history(sessions, full_id)
    target = image or Path(f"episode-{full_id}.png")
    blobs = BlobStore(data_dir / "blobs")
    try:
        target.write_bytes(blobs.get(e.image_sha256))
    except FileNotFoundError:
        fail(f"image {e.image_sha256[:12]} of episode {full_id} is missing from {blobs.root}")
    finally:
        blobs.close()
    for name, value in _fields(e):
        console.print(f"[bold]{name}[/]: {value}", highlight=False)
    console.print(f"[bold]image saved to[/]: {target.resolve()}", highlight=False)
    console.print(f"[bold]curation history[/]: {'none' if not changes else ''}", highlight=False)
    for c in changes:
        labels = (
            f" ({_label(c.success_before, None)} -> {_label(c.success_after, None)})"
            if c.action == curation.RELABEL
            else ""
        )
        console.print(f"  {_when(c.at)}  {c.action}{labels} by {c.by}: {c.reason}", highlight=False)


def _fields(e: EpisodeRow) -> list[tuple[str, str]]:
    truth = e.ground_truth
    return [
        ("episode", e.episode_id),
        ("robot", e.robot_id),
        ("home", e.home_id),
        ("session", e.session_id or "-"),
        ("model version", e.model_version or "- (random grasp)"),
        ("fleet time", f"{e.time:.3f}"),
        ("received", _when(e.received_at)),
        ("image", f"{e.image_width}x{e.image_height}, sha256 {e.image_sha256}"),
        ("depth", f"sha256 {e.depth_sha256}" if e.depth_sha256 else "-"),
        ("grasp", f"u {e.u:.1f}, v {e.v:.1f}, angle {_number(e.theta_deg, '{:+.1f}°')} (bin {e.angle_bin})"),
        ("grasp in the world", "-" if e.world_xyz is None else ", ".join(f"{x:.3f}" for x in e.world_xyz)),
        ("label", _label(e.success, e.original_success)),
        ("flagged", "yes" if e.flagged else "no"),
        (
            "batteries",
            f"base {_number(e.battery_base, '{:.0%}')}, computer {_number(e.battery_computer, '{:.0%}')}",
        ),
        ("base pose", "-" if e.base_pose is None else ", ".join(f"{x:.3f}" for x in e.base_pose)),
        (
            "ground truth (simulator)",
            "-" if truth is None else ", ".join(f"{k} {v}" for k, v in truth.items()),
        ),
    ]


def _number(value: float | None, template: str) -> str:
    return "unknown" if value is None else template.format(value)


@app.command("flag")
def flag(
    episode_ids: EpisodeIds,
    reason: Reason,
    by: By = None,
    data_dir: DataDir = DEFAULT_DATA_DIR,
    db: Db = None,
) -> None:
    """Flag episodes: out of training, evaluation and exports from now on."""
    from fleet.store import curation

    _report(curation.flag, episode_ids, reason, by, data_dir, db, "flagged", "already flagged")


@app.command("unflag")
def unflag(
    episode_ids: EpisodeIds,
    reason: Reason,
    by: By = None,
    data_dir: DataDir = DEFAULT_DATA_DIR,
    db: Db = None,
) -> None:
    """Take the flag off episodes: they count again."""
    from fleet.store import curation

    _report(curation.unflag, episode_ids, reason, by, data_dir, db, "unflagged", "was not flagged")


def _report(
    change: Callable[..., list[Change]],
    ids: list[str],
    reason: str,
    by: str | None,
    data_dir: Path,
    db: str | None,
    done: str,
    same: str,
) -> None:
    """Apply `change` (flag or unflag) and say what became of each episode."""
    from fleet.store.errors import CurationError

    with store(data_dir, db) as sessions:
        try:
            changes = change(sessions, ids, by=by or getpass.getuser(), reason=reason)
        except CurationError as exc:
            fail(str(exc))
    for c in changes:
        typer.echo(f"{c.episode_id}: {done if c.changed else same}")


@app.command("relabel")
def relabel(
    episode_id: EpisodeId,
    success: Annotated[bool, typer.Option("--success/--failure", help="The right label.")],
    reason: Reason,
    by: By = None,
    data_dir: DataDir = DEFAULT_DATA_DIR,
    db: Db = None,
) -> None:
    """Correct an episode's label; the robot's own is kept beside it."""
    from fleet.store import curation
    from fleet.store.errors import CurationError

    with store(data_dir, db) as sessions:
        try:
            c = curation.relabel(sessions, episode_id, success, by=by or getpass.getuser(), reason=reason)
        except CurationError as exc:
            fail(str(exc))
    label = "success" if success else "failure"
    typer.echo(f"{c.episode_id}: {'relabelled ' + label if c.changed else 'already labelled ' + label}")
