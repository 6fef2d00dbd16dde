"""`fleet export` and `fleet import`: the fleet's episodes as a dataset, out of a store and into one.

    fleet export exported/                     # a folder export: what `fleet train --folder` reads
    fleet export hf-out/ --format hf           # Parquet shards for Hugging Face `datasets`, with a card
    fleet export lr-out/ --format lerobot      # a LeRobotDataset (v3.0) for lerobot: docs/lerobot.md
    fleet import hf-out/ --data-dir other-site # merge an export into another store (idempotent)

Both stream (memory does not grow with the store) and resume: run again after an interruption,
an export keeps what it completed (fleet/store/export_state.py) and an import skips what it stored.
"""

from __future__ import annotations

import getpass
from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from fleet.cli.admin_common import fail
from fleet.cli.common import make_console
from fleet.cli.options import DEFAULT_DATA_DIR, DataDir, Db, store

if TYPE_CHECKING:  # every `fleet` command loads this module; only these two need pyarrow and SQL
    from fleet.store.hf_export import HfExport
    from fleet.store.lerobot_export import LeRobotExport

console = make_console()
RequireConsent = Annotated[
    bool,
    typer.Option(
        help=(
            "Only homes whose owner's consent covers training; --no-require-consent for a lab "
            "(withdrawn or expired consent still excludes a home)."
        )
    ),
]


class Format(StrEnum):
    folder = "folder"
    hf = "hf"
    lerobot = "lerobot"


def _bar(description: str) -> Progress:
    return Progress(
        TextColumn(description),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("episodes"),
        TimeRemainingColumn(),
        console=console,
    )


def export(
    out: Annotated[Path, typer.Argument(help="Folder to write the export into.")],
    format: Annotated[
        Format,
        typer.Option(
            help=(
                "folder: episodes.jsonl and blobs/ (what --folder reads); "
                "hf: Parquet shards and a dataset card; "
                "lerobot: a LeRobotDataset v3.0, one frame per episode (docs/lerobot.md)."
            )
        ),
    ] = Format.folder,
    data_dir: DataDir = DEFAULT_DATA_DIR,
    db: Db = None,
    home: Annotated[list[str] | None, typer.Option(help="Only these homes (repeatable).")] = None,
    include_flagged: Annotated[
        bool, typer.Option(help="Export flagged episodes too (the HF export marks them).")
    ] = False,
    require_consent: RequireConsent = True,
    shard_size: Annotated[int, typer.Option(min=1, help="hf: episodes per Parquet shard.")] = 5000,
    row_group_size: Annotated[
        int, typer.Option(min=1, help="hf, lerobot: episodes per row group (what memory holds at once).")
    ] = 256,
) -> None:
    """Export the store's episodes (by the same consent rules as training, flagged ones left out)."""
    from fleet.store.blobs import BlobStore
    from fleet.store.errors import ExportError
    from fleet.store.hf_export import export_hf
    from fleet.store.selection import Selection, count

    selection = Selection(
        homes=tuple(home) if home else None, require_consent=require_consent, include_flagged=include_flagged
    )
    with store(data_dir, db) as sessions, _bar("exporting") as bar:
        blobs = BlobStore(data_dir / "blobs")
        task = bar.add_task("export", total=count(sessions, selection))

        def advance(n: int) -> None:
            bar.advance(task, n)

        try:
            if format is Format.folder:
                from fleet.store.export import export_folder  # the learner's records: loads torch

                n = export_folder(sessions, blobs, out, selection, advance)
                done = f"exported {n} episodes to {out}"
            elif format is Format.hf:
                result = export_hf(
                    sessions,
                    blobs,
                    out,
                    selection,
                    shard_size=shard_size,
                    row_group_size=row_group_size,
                    progress=advance,
                )
                done = _hf_summary(result)
            else:
                from fleet.store.lerobot_export import export_lerobot

                done = _lerobot_summary(
                    export_lerobot(
                        sessions, blobs, out, selection, row_group_size=row_group_size, progress=advance
                    )
                )
        except ExportError as exc:
            fail(str(exc))
        finally:
            blobs.close()
    console.print(done, highlight=False)


def _hf_summary(result: HfExport) -> str:
    return (
        f"exported {result.episodes} episodes of {len(result.homes)} homes to {result.out}: "
        f"{len(result.shards)} shards{_resumption(result)}; dataset card {result.out / 'README.md'}"
    )


def _lerobot_summary(result: LeRobotExport) -> str:
    return (
        f"exported {result.episodes} episodes of {len(result.homes)} homes to {result.out} as a "
        f"LeRobotDataset (v3.0): {len(result.files)} data files{_resumption(result)}; "
        f"dataset card {result.out / 'README.md'}"
    )


def _resumption(result: HfExport | LeRobotExport) -> str:
    """What an export kept of an earlier run's, or why it threw that away."""
    kept = f", {result.resumed} kept from the earlier run" if result.resumed else ""
    return kept + (f" (started over: {result.restarted})" if result.restarted else "")


def import_folder(
    folder: Annotated[Path, typer.Argument(help="A Fleet export: a folder export or an HF one.")],
    data_dir: DataDir = DEFAULT_DATA_DIR,
    db: Db = None,
    require_consent: Annotated[
        bool,
        typer.Option(
            help=(
                "Take only homes registered here whose owner's consent covers collection; "
                "--no-require-consent for a lab (withdrawn or expired consent still refuses a home)."
            )
        ),
    ] = True,
    by: Annotated[str | None, typer.Option(help="Who imports (recorded; default: your user name).")] = None,
) -> None:
    """Merge a Fleet export into the store: episodes dedupe by id, images by hash; this store's
    consent rules apply."""
    from fleet.store.blobs import BlobStore
    from fleet.store.errors import ImportSourceError
    from fleet.store.importer import import_export, size

    try:
        total = size(folder)
    except ImportSourceError as exc:
        fail(str(exc))
    with store(data_dir, db) as sessions, _bar("importing") as bar:
        blobs = BlobStore(data_dir / "blobs")
        task = bar.add_task("import", total=total)
        try:
            report = import_export(
                sessions,
                blobs,
                folder,
                by=by or getpass.getuser(),
                require_consent=require_consent,
                progress=lambda n: bar.advance(task, n),
            )
        except ImportSourceError as exc:
            fail(str(exc))
        finally:
            blobs.close()
    refused = sum(report.refused.values())
    console.print(
        f"imported {folder} ({report.source} export): {report.stored} stored, "
        f"{report.duplicates} already here, {refused} refused, {report.corrupt} corrupt",
        highlight=False,
    )
    for home, n in sorted(report.refused.items()):
        console.print(f"  refused {n} of home {home}: {report.reasons[home]}", highlight=False)
