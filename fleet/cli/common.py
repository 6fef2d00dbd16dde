"""Helpers shared by the CLI commands: logging and signal handling."""

from __future__ import annotations

import logging
import os
import signal
import sys
import threading

from rich.console import Console
from rich.logging import RichHandler


def setup_logging(verbose: bool) -> None:
    logging.basicConfig(
        level=logging.DEBUG if verbose else logging.INFO,
        format="%(name)s: %(message)s",
        datefmt="[%X]",
        handlers=[RichHandler(show_path=False)],
    )
    # Alembic narrates every schema check at INFO; only its warnings concern an operator.
    logging.getLogger("alembic").setLevel(logging.WARNING)


def stop_on_signals() -> threading.Event:
    """An event set by SIGINT or SIGTERM, so services can finish what they hold and exit cleanly."""
    stop = threading.Event()

    def _handler(signum: int, _frame: object) -> None:
        logging.getLogger("fleet").info("%s: stopping", signal.Signals(signum).name)
        stop.set()

    signal.signal(signal.SIGINT, _handler)
    signal.signal(signal.SIGTERM, _handler)
    return stop


def make_console() -> Console:
    """A console for the CLI's tables: under a log file, a pipe or CI (no terminal, no COLUMNS),
    rich would cut every table at 80 columns; there it gets room for a plain, readable report."""
    wide = not sys.stdout.isatty() and "COLUMNS" not in os.environ
    return Console(width=160 if wide else None)
