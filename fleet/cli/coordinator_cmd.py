"""`fleet coordinator up`: the coordinator service with its embedded Zenoh router."""

from __future__ import annotations

import shlex
from pathlib import Path
from typing import Annotated

import typer

from fleet.cli.common import setup_logging, stop_on_signals
from fleet.cli.options import DEFAULT_DATA_DIR, Db, FleetId
from fleet.coordinator.canary import CanaryConfig  # light: its defaults are the flags' defaults
from fleet.protocol import DEFAULT_FLEET_ID
from fleet.protocol.session import DEFAULT_ENDPOINT

app = typer.Typer(help="Run the coordinator.", no_args_is_help=True)


def _shard(text: str):
    from fleet.coordinator.shards import Shard

    try:
        return Shard.parse(text)
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from exc


@app.command("up")
def up(
    data_dir: Annotated[
        Path, typer.Option(help="Folder for the SQLite file, the blob store and the models.")
    ] = DEFAULT_DATA_DIR,
    db: Db = None,
    listen: Annotated[
        list[str] | None, typer.Option(help="Endpoint for the embedded router to listen on (repeatable).")
    ] = None,
    connect: Annotated[
        list[str] | None,
        typer.Option(help="Join existing Zenoh routers instead of embedding one (repeatable)."),
    ] = None,
    fleet_id: FleetId = DEFAULT_FLEET_ID,
    schedule: Annotated[
        bool, typer.Option(help="Plan collection sessions (otherwise agents collect only with --collect).")
    ] = False,
    session_s: Annotated[
        float,
        typer.Option(
            help="Length of a session, in fleet-clock seconds: the robots' own clock (their heartbeats' "
            "time), which a simulator runs faster than the wall clock (`--clock-speed`, 60 by default)."
        ),
    ] = 1800.0,
    target_grasps: Annotated[
        int, typer.Option(help="Grasps per session (more in homes with less data).")
    ] = 60,
    max_active: Annotated[int, typer.Option(help="Sessions running at once at most.")] = 100,
    min_battery: Annotated[
        float, typer.Option(help="No battery may be planned to fall below this share.")
    ] = 0.2,
    retrain_after: Annotated[
        int | None, typer.Option(help="Retrain when this many new episodes arrived (0: never on data).")
    ] = 500,
    retrain_every: Annotated[
        float | None, typer.Option(help="Also retrain every this many seconds when there is new data.")
    ] = None,
    retrain_min: Annotated[
        int, typer.Option(help="No training before the store holds this many episodes.")
    ] = 200,
    margin: Annotated[
        float,
        typer.Option(
            help=(
                "How much lower a new model's held-out log-loss "
                "must be than the current one's to be promoted."
            )
        ),
    ] = 0.0,
    calibrate_after: Annotated[
        int,
        typer.Option(
            help=(
                "Calibrate a robot the current model does not know into it once it has made "
                "this many grasps (seconds; the rest of the model frozen); 0: never. "
                "Needs retraining on."
            )
        ),
    ] = 200,
    recalibrate_every: Annotated[
        int,
        typer.Option(
            help="Recalibrate a robot the model knows on its latest --calibrate-after grasps each time it "
            "has made this many more (a camera that sags, a gripper that wears); the result is promoted "
            "only if it predicts the robot's newest, held-out grasps better. 0: never."
        ),
    ] = 0,
    canary: Annotated[
        float,
        typer.Option(
            help=(
                "Share of the robots a model that passed the offline gate goes to first; it reaches the "
                "rest only once it is shown better live (docs/operations.md). 0: straight to the fleet."
            )
        ),
    ] = CanaryConfig.share,
    canary_min_grasps: Annotated[
        int, typer.Option(help="Candidate grasps on the canaries before the first look, and between looks.")
    ] = CanaryConfig.min_grasps,
    canary_max_grasps: Annotated[
        int,
        typer.Option(help="Candidate grasps by which it must have been shown better, or it is rolled back."),
    ] = CanaryConfig.max_grasps,
    credentials: Annotated[
        Path | None,
        typer.Option(
            help=(
                "Credentials folder (`fleet credentials init`): TLS-only links, "
                "access control from the robot registry, signed models."
            )
        ),
    ] = None,
    episode_rate: Annotated[
        float, typer.Option(help="Episodes per second one robot may deliver (sustained).")
    ] = 20.0,
    require_consent: Annotated[
        bool,
        typer.Option(
            help=(
                "Store episodes only from registered homes whose owner consents now "
                "(fleet homes, fleet apply); --no-require-consent for a lab."
            )
        ),
    ] = True,
    shard: Annotated[
        str,
        typer.Option(
            help=(
                "i/N: this is ingest worker i of N; it serves the robots whose id ends in its share "
                "of characters first, and any robot whose worker is down."
            )
        ),
    ] = "0/1",
    roles: Annotated[
        str,
        typer.Option(
            help=(
                "Comma-separated: ingest (serve deliveries), control (scheduling, pushes, presence), "
                "trainer (retraining). An extra ingest worker: --roles ingest."
            )
        ),
    ] = "ingest,control,trainer",
    train_args: Annotated[
        str, typer.Option(help="Extra arguments for each `fleet train` run.")
    ] = "--stage1-epochs 5 --stage2-epochs 25",
    metrics_listen: Annotated[
        str | None,
        typer.Option(
            help=(
                "HOST:PORT of /metrics (Prometheus), /healthz and /readyz; '' or off: none. "
                "Default 127.0.0.1:9464, skipped with a warning when another process holds it."
            )
        ),
    ] = None,
    alert_url: Annotated[
        list[str] | None,
        typer.Option(help="Send the alerts (alerts.py) to this apprise URL, e.g. mailto://... (repeatable)."),
    ] = None,
    verbose: Annotated[bool, typer.Option("--verbose", "-v")] = False,
) -> None:
    """Start the coordinator: router, ingest, presence, scheduling, retraining; runs until SIGINT
    or SIGTERM."""
    from fleet.coordinator.alerts import check_urls
    from fleet.coordinator.errors import WorkerDied
    from fleet.coordinator.health_http import DEFAULT_LISTEN, parse_listen
    from fleet.coordinator.retraining import RetrainConfig
    from fleet.coordinator.scheduler import SchedulerConfig
    from fleet.coordinator.service import CoordinatorConfig, run_coordinator
    from fleet.protocol.errors import CredentialsError
    from fleet.protocol.session import DEFAULT_TLS_ENDPOINT

    setup_logging(verbose)
    retrain = None
    if retrain_after or retrain_every:
        retrain = RetrainConfig(
            every_s=retrain_every,
            after_episodes=retrain_after or None,
            min_episodes=retrain_min,
            margin=margin,
            train_args=shlex.split(train_args),
            calibrate_after=calibrate_after or None,
            recalibrate_every=recalibrate_every,
        )
    listen_http = DEFAULT_LISTEN if metrics_listen is None else metrics_listen.strip()
    listen_http = None if listen_http in ("", "off") else listen_http
    try:
        if listen_http is not None:
            parse_listen(listen_http)
        check_urls(alert_url or [])
        config = CoordinatorConfig(
            # With credentials every link is TLS, so the default endpoint is too.
            data_dir=data_dir,
            db_url=db,
            fleet_id=fleet_id,
            listen=listen or [DEFAULT_TLS_ENDPOINT if credentials and not connect else DEFAULT_ENDPOINT],
            connect=connect or [],
            scheduler=SchedulerConfig(
                session_s=session_s,
                target_grasps=target_grasps,
                max_active=max_active,
                min_battery=min_battery,
            )
            if schedule
            else None,
            retrain=retrain,
            canary=CanaryConfig(share=canary, min_grasps=canary_min_grasps, max_grasps=canary_max_grasps),
            credentials=credentials,
            episode_rate=episode_rate,
            roles=frozenset(r.strip() for r in roles.split(",") if r.strip()),
            shard=_shard(shard),
            require_consent=require_consent,
            metrics_listen=listen_http,
            metrics_listen_optional=metrics_listen is None,
            alert_urls=alert_url or [],
        )
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from exc
    try:
        run_coordinator(config, stop_on_signals())
    except CredentialsError as exc:  # a user's error: one line, not a traceback
        typer.secho(f"error: {exc}", fg=typer.colors.RED, err=True)
        raise typer.Exit(1) from None
    except WorkerDied as exc:
        typer.echo(f"error: {exc}; stopping so that the supervisor restarts the coordinator", err=True)
        raise typer.Exit(70) from None


@app.command("alert-rules")
def alert_rules() -> None:
    """Print the Prometheus rules file of the fleet's alerts (deploy/prometheus/fleet-alert-rules.yml)."""
    from fleet.coordinator.alerts import rules_file

    typer.echo(rules_file(), nl=False)


@app.command("ready")
def ready(
    url: Annotated[
        str, typer.Option(help="The coordinator's --metrics-listen address, as a URL.")
    ] = "http://127.0.0.1:9464",
    wait: Annotated[
        float, typer.Option(help="Keep asking for up to this many seconds until it is ready.")
    ] = 0.0,
    timeout: Annotated[float, typer.Option(help="Seconds to wait for each answer.")] = 5.0,
) -> None:
    """Exit 0 if the coordinator at URL is ready (/readyz), 3 with its problems if not: a probe for
    container health checks, and with --wait a start-up gate for systemd."""
    import time

    from fleet.coordinator.health_http import probe

    deadline = time.monotonic() + wait
    is_ready, problems = probe(url, timeout)
    while not is_ready and time.monotonic() < deadline:
        time.sleep(1.0)
        is_ready, problems = probe(url, timeout)
    typer.echo("ready" if is_ready else "NOT READY: " + "; ".join(problems))
    if not is_ready:
        raise typer.Exit(3)
