"""`fleet status`: robots, homes and sessions, read from the coordinator's database."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from fleet.cli.common import make_console
from fleet.cli.options import DEFAULT_DATA_DIR, DataDir, Db, ViewerCredentials, has_store, store


def status(
    data_dir: DataDir = DEFAULT_DATA_DIR,
    db: Db = None,
    connect: Annotated[
        str | None,
        typer.Option(
            help=(
                "Also ask the running coordinator (through this router endpoint) whether it is healthy; "
                "exit 3 if it is not, or does not answer (a readiness probe)."
            )
        ),
    ] = None,
    credentials: ViewerCredentials = None,
) -> None:
    """Show robots (online, battery, home, state, episodes, model), homes and sessions; with
    --connect, the coordinator's health."""
    from fleet.admin.forget import tainted_current
    from fleet.store.database import store_file
    from fleet.store.queries import fleet_overview

    if not has_store(data_dir, db):
        raise typer.BadParameter(
            f"no database at {store_file(data_dir)}; is the coordinator's --data-dir elsewhere?"
        )
    with store(data_dir, db) as sessions:
        overview = fleet_overview(sessions)
        tainted = tainted_current(sessions)
    console = make_console()
    robots = Table(title="Robots")
    for col in (
        "robot",
        "online",
        "state",
        "home",
        "battery base",
        "battery computer",
        "episodes",
        "pending",
        "model",
        "last seen",
    ):
        robots.add_column(col)
    now = time.time()
    for r in overview.robots:
        robots.add_row(
            r.robot_id,
            "yes" if r.online else "no",
            r.state,
            r.home_id or "-",
            _pct(r.battery_base),
            _pct(r.battery_computer),
            str(r.episodes),
            str(r.pending_episodes),
            r.model_version or "random",
            f"{now - r.last_seen:.0f}s ago" if r.last_seen else "-",
        )
    console.print(robots)
    homes = Table(title="Homes")
    for col in ("home", "episodes", "success rate", "robots"):
        homes.add_column(col)
    for h in overview.homes:
        homes.add_row(
            h.home_id, str(h.episodes), f"{h.success_rate:.1%}" if h.episodes else "-", str(h.robots)
        )
    console.print(homes)
    sessions = Table(title="Sessions")
    for col in ("session", "robot", "home", "status", "target", "end reason"):
        sessions.add_column(col)
    for s in overview.sessions:
        sessions.add_row(
            s.session_id, s.robot_id, s.home_id, s.status, str(s.target_grasps), s.end_reason or "-"
        )
    console.print(sessions)
    if overview.rejections:
        console.print(
            "Refused messages: "
            + ", ".join(f"{reason} {n}" for reason, n in sorted(overview.rejections.items()))
        )
    if tainted is not None:
        console.print(
            f"[bold red]warning:[/] the current model {tainted.version} is tainted "
            f"({tainted.taint_note}); train and promote one without that home"
        )
    if connect is not None:
        verdict = _health(connect, credentials)
        console.print(f"coordinator: {verdict or 'healthy'}")
        if verdict:
            raise typer.Exit(3)


def _health(endpoint: str, credentials: Path | None) -> str | None:
    """None if the coordinator answers healthy; otherwise what is wrong."""
    import json

    import zenoh

    from fleet.protocol import Keys
    from fleet.protocol.session import TlsFiles, zenoh_config

    tls = TlsFiles.from_bundle(credentials) if credentials else None
    try:
        with zenoh.open(
            zenoh_config("client", connect=[endpoint], tls=tls, connect_timeout_ms=3000)
        ) as session:
            replies = list(session.get(Keys().coordinator_status, timeout=5.0))
    except zenoh.ZError as exc:
        return f"unreachable ({exc})"
    if not replies or replies[0].ok is None:
        return "no answer"
    figures = json.loads(replies[0].ok.payload.to_bytes())
    return None if figures.get("healthy") else "UNHEALTHY: " + "; ".join(figures.get("problems", []))


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{x:.0%}"
