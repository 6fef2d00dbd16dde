"""`fleet viewer`: the live fleet on Rerun.

    fleet viewer --save run.rrd --duration 60     # record a minute of the fleet
    fleet viewer --serve                          # web viewer at http://127.0.0.1:9090
    fleet viewer --spawn                          # native viewer (needs a screen)
    fleet viewer --connect-viewer rerun+http://127.0.0.1:9876/proxy
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated

import typer

from fleet.cli.common import setup_logging, stop_on_signals
from fleet.protocol.session import DEFAULT_ENDPOINT


def viewer(
    connect: Annotated[list[str] | None, typer.Option(help="Zenoh router endpoint of the fleet (repeatable).")] = None,
    fleet_id: Annotated[str, typer.Option(help="Fleet id.")] = "default",
    spawn: Annotated[bool, typer.Option(help="Spawn a native Rerun viewer.")] = False,
    serve: Annotated[bool, typer.Option(help="Serve the web viewer (gRPC + web on this machine).")] = False,
    web_port: Annotated[int, typer.Option(help="Web viewer port (--serve).")] = 9090,
    grpc_port: Annotated[int, typer.Option(help="gRPC port the web viewer reads from (--serve).")] = 9876,
    connect_viewer: Annotated[str | None, typer.Option(help="Send to a running viewer at this gRPC URL.")] = None,
    save: Annotated[Path | None, typer.Option(help="Write an .rrd file instead.")] = None,
    duration: Annotated[float | None, typer.Option(help="Stop after this many seconds (default: until Ctrl-C).")] = None,
) -> None:
    """Show the fleet live: cameras with grasps, batteries, success, state, models, NMN fields."""
    import rerun as rr

    from fleet.viewer.service import ViewerService

    setup_logging(False)
    stop = stop_on_signals()
    if sum([spawn, serve, connect_viewer is not None, save is not None]) != 1:
        raise typer.BadParameter("choose one of --spawn, --serve, --connect-viewer URL, --save FILE")
    rec = rr.RecordingStream("fleet")
    if spawn:
        rec.spawn()
    elif serve:
        uri = rec.serve_grpc(grpc_port=grpc_port)
        rr.serve_web_viewer(web_port=web_port, open_browser=False, connect_to=uri)
        typer.echo(f"web viewer: http://127.0.0.1:{web_port}/?url={uri}")
    elif connect_viewer:
        rec.connect_grpc(connect_viewer)
    else:
        rec.save(save)
    started = time.monotonic()
    with ViewerService(rec, connect or [DEFAULT_ENDPOINT], fleet_id):
        while not stop.wait(0.5):
            if duration is not None and time.monotonic() - started >= duration:
                break
    rec.flush()
    rec.disconnect()
