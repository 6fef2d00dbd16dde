"""What the admin commands share: failing with a clear message (their options and the store they
open are in options.py, shared with every command)."""

from __future__ import annotations

import typer


def fail(message: str) -> None:
    typer.secho(f"error: {message}", fg=typer.colors.RED, err=True)
    raise typer.Exit(1)
