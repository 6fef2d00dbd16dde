"""`fleet coordinator up`: the coordinator service with its embedded Zenoh router."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from fleet.cli.common import setup_logging, stop_on_signals
from fleet.cli.config_options import SHELL_WORDS, ZERO_IS_NONE, ConfigOptions, Flag, with_configs
from fleet.cli.options import DEFAULT_DATA_DIR, Db, FleetId
from fleet.protocol import DEFAULT_FLEET_ID
from fleet.protocol.session import DEFAULT_ENDPOINT

if TYPE_CHECKING:  # SQLAlchemy loads only when the coordinator starts
    from fleet.coordinator.canary import CanaryConfig
    from fleet.coordinator.retraining import RetrainConfig
    from fleet.coordinator.scheduler import SchedulerConfig

app = typer.Typer(help="Run the coordinator.", no_args_is_help=True)

# The settings of the scheduler, the retrainer and the canary, each option from its field.
SCHEDULER = ConfigOptions(
    "fleet.coordinator.scheduler:SchedulerConfig", "session_s", "target_grasps", "max_active", "min_battery"
)
RETRAIN = ConfigOptions(
    "fleet.coordinator.retraining:RetrainConfig",
    Flag("after_episodes", "--retrain-after", ZERO_IS_NONE),
    Flag("every_s", "--retrain-every"),
    Flag("min_episodes", "--retrain-min"),
    "margin",
    Flag("calibrate_after", convert=ZERO_IS_NONE),
    "recalibrate_every",
    Flag("train_args", convert=SHELL_WORDS),
)
CANARY = ConfigOptions(
    "fleet.coordinator.canary:CanaryConfig",
    Flag("share", "--canary"),
    Flag("min_grasps", "--canary-min-grasps"),
    Flag("max_grasps", "--canary-max-grasps"),
)


def _shard(text: str):
    from fleet.coordinator.shards import Shard

    try:
        return Shard.parse(text)
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from exc


@app.command("up")
@with_configs(scheduler=SCHEDULER, retrain=RETRAIN, canary=CANARY)
def up(
    *,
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
    scheduler: SchedulerConfig,
    retrain: RetrainConfig,
    canary: CanaryConfig,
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
    from fleet.coordinator.service import CoordinatorConfig, run_coordinator
    from fleet.protocol.errors import CredentialsError
    from fleet.protocol.session import DEFAULT_TLS_ENDPOINT

    setup_logging(verbose)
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
            scheduler=scheduler if schedule else None,
            # Retraining is on while it has a trigger: `--retrain-after 0` without --retrain-every is off.
            retrain=retrain if retrain.after_episodes or retrain.every_s else None,
            canary=canary,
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
