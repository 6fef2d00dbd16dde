"""The `fleet` command line. Each command is a thin layer over a function in the packages."""

from __future__ import annotations

import typer

from fleet.cli import (
    agent_cmd,
    apply_cmd,
    coordinator_cmd,
    credentials_cmd,
    dataset_cmd,
    db_cmd,
    demo_cmd,
    episodes_cmd,
    experiment_cmd,
    homes_cmd,
    learn_cmd,
    models_cmd,
    robots_cmd,
    router_cmd,
    sim_cmd,
    status_cmd,
    viewer_cmd,
)

app = typer.Typer(
    help="Fleet: low-cost home robots that collect grasps and learn from them.",
    no_args_is_help=True,
    add_completion=False,
)
app.add_typer(coordinator_cmd.app, name="coordinator")
app.add_typer(sim_cmd.app, name="sim")
app.add_typer(models_cmd.app, name="models")
app.add_typer(credentials_cmd.app, name="credentials")
app.add_typer(router_cmd.app, name="router")
app.add_typer(db_cmd.app, name="db")
app.add_typer(homes_cmd.app, name="homes")
app.add_typer(robots_cmd.app, name="robots")
app.add_typer(experiment_cmd.app, name="experiment")
app.add_typer(episodes_cmd.app, name="episodes")
app.command("agent")(agent_cmd.agent)
app.command("status")(status_cmd.status)
app.command("demo")(demo_cmd.demo)
app.command("train")(learn_cmd.train)
app.command("eval")(learn_cmd.eval_cmd)
app.command("export")(dataset_cmd.export)
app.command("import")(dataset_cmd.import_folder)
app.command("viewer")(viewer_cmd.viewer)
app.command("apply")(apply_cmd.apply)


def main() -> None:
    app()
