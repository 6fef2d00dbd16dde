"""`fleet viewer`: the live fleet on Rerun.

fleet viewer --save run.rrd --duration 60     # record a minute of the fleet
fleet viewer --serve                          # web viewer at http://127.0.0.1:9090
fleet viewer --spawn                          # native viewer (needs a screen)
fleet viewer --connect-viewer rerun+http://127.0.0.1:9876/proxy
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
import urllib.parse
from pathlib import Path
from typing import Annotated

import typer

from fleet.cli.common import setup_logging, stop_on_signals
from fleet.cli.options import Connect, FleetId, ViewerCredentials
from fleet.protocol import DEFAULT_FLEET_ID
from fleet.protocol.session import DEFAULT_ENDPOINT, TlsFiles


def viewer(
    connect: Connect = None,
    fleet_id: FleetId = DEFAULT_FLEET_ID,
    spawn: Annotated[bool, typer.Option(help="Spawn a native Rerun viewer.")] = False,
    serve: Annotated[bool, typer.Option(help="Serve the web viewer (gRPC + web on this machine).")] = False,
    web_port: Annotated[int, typer.Option(help="Web viewer port (--serve).")] = 9090,
    grpc_port: Annotated[int, typer.Option(help="gRPC port the web viewer reads from (--serve).")] = 9876,
    bind: Annotated[
        str,
        typer.Option(
            help="Address the served viewer listens on (--serve); loopback unless you mean otherwise."
        ),
    ] = "127.0.0.1",
    connect_viewer: Annotated[
        str | None, typer.Option(help="Send to a running viewer at this gRPC URL.")
    ] = None,
    save: Annotated[Path | None, typer.Option(help="Write an .rrd file instead.")] = None,
    duration: Annotated[
        float | None, typer.Option(help="Stop after this many seconds (default: until Ctrl-C).")
    ] = None,
    credentials: ViewerCredentials = None,
) -> None:
    """Show the fleet live: cameras with grasps, batteries, success, state, models, NMN fields."""
    import rerun as rr
    import zenoh

    from fleet.viewer.service import ViewerService

    setup_logging(False)
    stop = stop_on_signals()
    if sum([spawn, serve, connect_viewer is not None, save is not None]) != 1:
        raise typer.BadParameter("choose one of --spawn, --serve, --connect-viewer URL, --save FILE")
    rec = rr.RecordingStream("fleet")
    server = None
    if spawn:
        rec.spawn()
    elif serve:
        # The Rerun viewer binary, not the SDK's serve_grpc: only the binary can be told which
        # address to bind (the SDK's servers listen on every interface).
        server = _serve_web(bind, grpc_port, web_port)
        uri = f"rerun+http://{bind}:{grpc_port}/proxy"
        rec.connect_grpc(uri)
        typer.echo(f"web viewer: http://{bind}:{web_port}/?url={urllib.parse.quote(uri, safe='')}")
    elif connect_viewer:
        rec.connect_grpc(connect_viewer)
    else:
        rec.save(save)
    started = time.monotonic()
    endpoints = connect or [DEFAULT_ENDPOINT]
    try:
        with ViewerService(
            rec, endpoints, fleet_id, tls=TlsFiles.from_bundle(credentials) if credentials else None
        ):
            while not stop.wait(0.5):
                if duration is not None and time.monotonic() - started >= duration:
                    break
    except zenoh.ZError:
        raise typer.BadParameter(
            f"no fleet router at {', '.join(endpoints)}: is `fleet coordinator up` running there?",
            param_hint="--connect",
        ) from None
    finally:
        rec.flush()
        rec.disconnect()
        if server is not None:
            server.terminate()
            server.wait(timeout=10)


def _serve_web(bind: str, grpc_port: int, web_port: int) -> subprocess.Popen:
    exe = Path(sys.executable).with_name("rerun")
    cmd = [
        str(exe) if exe.exists() else "rerun",
        "--serve-web",
        "--bind",
        bind,
        "--port",
        str(grpc_port),
        "--web-viewer-port",
        str(web_port),
        "--hide-welcome-screen",
    ]
    proc = subprocess.Popen(
        cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=dict(os.environ, RERUN_ANALYTICS="0")
    )
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        with socket.socket() as sock:
            if sock.connect_ex((bind, grpc_port)) == 0:
                return proc
        if proc.poll() is not None:
            raise typer.BadParameter(f"the Rerun web viewer could not start on {bind}:{grpc_port}/{web_port}")
        time.sleep(0.2)
    proc.kill()
    raise typer.BadParameter(f"the Rerun web viewer did not come up on {bind}:{grpc_port}")
