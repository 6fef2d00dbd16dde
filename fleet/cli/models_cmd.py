"""`fleet models list|register|promote|rollback`: the model registry in the coordinator's store.

A running coordinator notices a promotion or rollback within a few seconds and pushes the
weights to the agents.
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from rich.table import Table

from fleet.cli.common import make_console
from fleet.cli.options import DEFAULT_DATA_DIR, Credentials, DataDir, Db, store

if TYPE_CHECKING:
    from fleet.coordinator.model_registry import ModelRegistry

app = typer.Typer(help="List, register, promote and roll back models.", no_args_is_help=True)


@contextmanager
def _registry(data_dir: Path, db: str | None) -> Iterator[ModelRegistry]:
    from fleet.coordinator.model_registry import ModelRegistry

    with store(data_dir, db) as sessions:
        yield ModelRegistry(sessions)


@app.command("list")
def list_models(data_dir: DataDir = DEFAULT_DATA_DIR, db: Db = None) -> None:
    """Every model: version, status, episodes used, held-out AUC and log-loss beside the base rate's
    and the then-current model's, why it was promoted or not, and its canary: where it ran, what was
    decided, live success of each group and each difference with its interval."""
    from fleet.coordinator.canary_rollout import summaries

    with _registry(data_dir, db) as registry:
        canaries = summaries(registry.sessions)
        models = registry.list()
    table = Table(title="Models")
    for col in (
        "version",
        "status",
        "created",
        "episodes used",
        "held-out AUC [95%]",
        "untrained's AUC",
        "held-out log-loss",
        "base rate's",
        "current's then",
        "note",
        "canary",
    ):
        table.add_column(col)
    for m in models:
        auc, lo, hi, untrained, loss, base, then = (
            m.metrics.get(k)
            for k in (
                "heldout_auc",
                "heldout_auc_lo",
                "heldout_auc_hi",
                "untrained_heldout_auc",
                "heldout_logloss",
                "heldout_base_logloss",
                "baseline_heldout_logloss",
            )
        )
        table.add_row(
            m.version,
            m.status + (" [red](tainted)[/]" if m.tainted else ""),
            dt.datetime.fromtimestamp(m.created_at).strftime("%Y-%m-%d %H:%M:%S"),
            str(m.episodes_used),
            "-" if auc is None else f"{auc:.3f} [{lo:.3f}, {hi:.3f}]",
            "-" if untrained is None else f"{untrained:.3f}",
            _f(loss),
            _f(base),
            _f(then),
            m.taint_note if m.tainted else m.note,
            canaries.get(m.version, "waiting for its canary" if m.status == "canary" else "-"),
        )
    make_console().print(table)


def _f(x: float | None) -> str:
    return "-" if x is None else f"{x:.4f}"


@app.command("register")
def register(
    manifest: Annotated[
        Path, typer.Argument(help="A model's manifest, as `fleet train` writes it (MODEL.json).", exists=True)
    ],
    promote: Annotated[
        bool, typer.Option(help="Also make it the current model, whatever its metrics.")
    ] = False,
    credentials: Credentials = None,
    data_dir: DataDir = DEFAULT_DATA_DIR,
    db: Db = None,
) -> None:
    """Add a model trained outside the coordinator (`fleet train`) to the registry as a candidate."""
    import json

    from fleet.coordinator.errors import RegistryError
    from fleet.coordinator.model_registry import ModelRegistry
    from fleet.protocol.errors import CredentialsError
    from fleet.security.credentials import Security
    from learner.errors import LearnerError
    from learner.weights import load

    try:
        signer = Security.load(credentials).signer if credentials else None
        load(manifest)  # refuse what no agent could run: a wrong hash, a missing weight file
        version = json.loads(manifest.read_text())["version"]
    except (CredentialsError, LearnerError, KeyError, ValueError) as exc:
        raise typer.BadParameter(str(exc), param_hint="MANIFEST") from None
    with store(data_dir, db) as sessions:
        registry = ModelRegistry(sessions, signer=signer)
        try:
            registry.register(manifest)
            if promote:
                registry.promote(version, note="registered and promoted by command")
        except RegistryError as exc:
            raise typer.BadParameter(str(exc)) from None
    typer.echo(
        f"{version} registered" + (" and promoted" if promote else f"; `fleet models promote {version}`")
    )


@app.command("promote")
def promote(
    version: Annotated[str, typer.Argument(help="The model to make current.")],
    data_dir: DataDir = DEFAULT_DATA_DIR,
    db: Db = None,
) -> None:
    """Make VERSION the current model, whatever its metrics."""
    from fleet.coordinator.errors import RegistryError

    try:
        with _registry(data_dir, db) as registry:
            registry.promote(version, note="promoted by command")
    except RegistryError as exc:
        raise typer.BadParameter(str(exc)) from None
    typer.echo(f"{version} is now the current model")


@app.command("rollback")
def rollback(
    version: Annotated[
        str | None, typer.Argument(help="The model to go back to (default: the one before the current).")
    ] = None,
    data_dir: DataDir = DEFAULT_DATA_DIR,
    db: Db = None,
) -> None:
    """Go back to an earlier model."""
    from fleet.coordinator.errors import RegistryError

    try:
        with _registry(data_dir, db) as registry:
            back = registry.rollback(version)
    except RegistryError as exc:
        raise typer.BadParameter(str(exc)) from None
    typer.echo(f"rolled back to {back}")
