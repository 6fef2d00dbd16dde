"""`fleet coordinator up`: the coordinator service with its embedded Zenoh router."""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Annotated

import typer

from fleet.cli.common import setup_logging, stop_on_signals
from fleet.cli.config_options import SHELL_WORDS, ZERO_IS_NONE, ConfigOptions, Convert, Flag, with_configs
from fleet.cli.options import Db, FleetId
from fleet.coordinator.shards import Shard
from fleet.protocol import DEFAULT_FLEET_ID
from fleet.protocol.session import DEFAULT_ENDPOINT

if TYPE_CHECKING:  # SQLAlchemy loads only when the coordinator starts
    from fleet.coordinator.canary import CanaryConfig
    from fleet.coordinator.retraining import RetrainConfig
    from fleet.coordinator.scheduler import SchedulerConfig
    from fleet.coordinator.service import CoordinatorConfig

app = typer.Typer(help="Run the coordinator.", no_args_is_help=True)


def _shard_text(shard: Shard) -> str:
    """A shard as `--shard` takes it, the way Shard.parse reads it back."""
    return f"{shard.index}/{shard.count}"


# `--shard 1/4`: ingest worker 1 of 4.
SHARD = Convert(str, Shard.parse, _shard_text)

# The coordinator's own settings, each option from its field; `up` declares the rest: --db and
# --fleet-id as every command does (options.py), and those whose command line differs from the field.
COORDINATOR = ConfigOptions(
    "fleet.coordinator.service:CoordinatorConfig",
    "data_dir",
    "connect",
    "credentials",
    "episode_rate",
    "require_consent",
    Flag("shard", convert=SHARD),
    Flag("alert_urls", "--alert-url"),
)
# The settings of the scheduler, the retrainer and the canary, each option from its field.
SCHEDULER = ConfigOptions(
    "fleet.coordinator.scheduler:SchedulerConfig", "session_s", "target_grasps", "max_active", "min_battery"
)
RETRAIN = ConfigOptions(
    "fleet.coordinator.retraining:RetrainConfig",
    Flag(
        "after_episodes",
        "--retrain-after",
        ZERO_IS_NONE,
        help="Retrain when this many new episodes arrived since the last training started; 0: never on data.",
    ),
    Flag(
        "every_s",
        "--retrain-every",
        help="Also retrain every this many seconds (wall clock) when there is new data (default: not on a "
        "schedule).",
    ),
    Flag("min_episodes", "--retrain-min"),
    "margin",
    Flag(
        "calibrate_after",
        convert=ZERO_IS_NONE,
        help="Calibrate a robot the current model does not know into it once it has made this many grasps "
        "(seconds, the rest of the model frozen); 0: only by hand, with `fleet robots calibrate`. Needs "
        "retraining on.",
    ),
    "recalibrate_every",
    Flag("train_args", convert=SHELL_WORDS),
)
CANARY = ConfigOptions(
    "fleet.coordinator.canary:CanaryConfig",
    Flag("share", "--canary"),
    Flag("min_grasps", "--canary-min-grasps"),
    Flag("max_grasps", "--canary-max-grasps"),
)


@app.command("up")
@with_configs(coordinator=COORDINATOR, scheduler=SCHEDULER, retrain=RETRAIN, canary=CANARY)
def up(
    *,
    coordinator: CoordinatorConfig,
    db: Db = None,
    # By hand: without the flag the endpoint is TLS or plain as --credentials and --connect say.
    listen: Annotated[
        list[str] | None, typer.Option(help="Endpoint for the embedded router to listen on (repeatable).")
    ] = None,
    fleet_id: FleetId = DEFAULT_FLEET_ID,
    schedule: Annotated[
        bool, typer.Option(help="Plan collection sessions (otherwise agents collect only with --collect).")
    ] = False,
    scheduler: SchedulerConfig,
    retrain: RetrainConfig,
    canary: CanaryConfig,
    # By hand: the field's default, ROLES, is a set service.py builds, and a set has no order to print.
    roles: Annotated[
        str,
        typer.Option(
            help=(
                "Comma-separated: ingest (serve deliveries), control (scheduling, pushes, presence), "
                "trainer (retraining). An extra ingest worker: --roles ingest."
            )
        ),
    ] = "ingest,control,trainer",
    # By hand: no flag is a default port given up if taken (metrics_listen_optional); '' or off: none.
    metrics_listen: Annotated[
        str | None,
        typer.Option(
            help=(
                "HOST:PORT of /metrics (Prometheus), /healthz and /readyz; '' or off: none. "
                "Default 127.0.0.1:9464, skipped with a warning when another process holds it."
            )
        ),
    ] = None,
    verbose: Annotated[bool, typer.Option("--verbose", "-v")] = False,
) -> None:
    """Start the coordinator: router, ingest, presence, scheduling, retraining; runs until SIGINT
    or SIGTERM."""
    from fleet.coordinator.alerts import check_urls
    from fleet.coordinator.errors import WorkerDied
    from fleet.coordinator.health_http import DEFAULT_LISTEN, parse_listen
    from fleet.coordinator.service import run_coordinator
    from fleet.protocol.errors import CredentialsError
    from fleet.protocol.session import DEFAULT_TLS_ENDPOINT

    setup_logging(verbose)
    listen_http = DEFAULT_LISTEN if metrics_listen is None else metrics_listen.strip()
    listen_http = None if listen_http in ("", "off") else listen_http
    try:
        if listen_http is not None:
            parse_listen(listen_http)
        check_urls(coordinator.alert_urls)
        tls = coordinator.credentials is not None and not coordinator.connect
        config = dataclasses.replace(
            coordinator,
            db_url=db,
            fleet_id=fleet_id,
            # With credentials every link is TLS, so the default endpoint is too.
            listen=listen or [DEFAULT_TLS_ENDPOINT if tls else DEFAULT_ENDPOINT],
            scheduler=scheduler if schedule else None,
            # Retraining is on while it has a trigger: `--retrain-after 0` without --retrain-every is off.
            retrain=retrain if retrain.after_episodes or retrain.every_s else None,
            canary=canary,
            roles=frozenset(r.strip() for r in roles.split(",") if r.strip()),
            metrics_listen=listen_http,
            metrics_listen_optional=metrics_listen is None,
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
