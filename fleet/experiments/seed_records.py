"""What one seed of `fleet experiment paper --seeds` showed, kept beside its report.

A paper-scale seed takes longer than a session here, so the seeds of one summary may be run days
apart: each seed's figures and verdicts for the directions are written to `OUT/seed-N/
directions.json`, with the settings it ran under and the code's commit, and the summary is built
from these records rather than from memory. Reading them tells apart what cannot be counted (a
folder of an older run with no record, a record that is unreadable or sits under another seed's
name) so that the summary can say so instead of dropping a seed without a word.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Any

RECORD = "directions.json"
# PaperConfig fields that say where and how a run was made, not what it measured: seeds that
# differ only in these are summarised together.
NOT_SETTINGS = ("seed", "out", "work_dir", "endpoint", "command", "reuse_store", "notes", "workers")
# Settings added after seeds first kept their records, with the value every run before had: an
# older record is read as having run at it, so that it still joins the runs of the same settings.
ADDED_SETTINGS: dict[str, Any] = {
    "nmn_field": False,
    "grid": 3,
    "spacing": 8,
    "noise": "grid",
    "view_channel": False,
    "parallax_channel": False,
    "floor_patches": False,
    "crossfit_folds": 0,
    "crossfit_rounds": 1,
}
# The packages whose code makes the figures: uncommitted changes there mark a record's commit.
CODE = ("fleet", "learner", "sim_fleet", "agent")


@dataclass(frozen=True)
class SeedRecord:
    seed: int
    settings: dict[str, Any]  # the experiment's settings (PaperConfig less NOT_SETTINGS)
    commit: str  # the code's git commit, "+changes" when the code had uncommitted changes
    shown: dict[str, tuple[str, bool]]  # claim -> (figure, holds)
    command: str = ""  # the command that ran it


def settings_of(config: Any) -> dict[str, Any]:
    """A PaperConfig's settings in JSON's terms (tuples as lists, paths as text), so that a record
    read back compares equal to them."""
    d = {f.name: getattr(config, f.name) for f in dataclasses.fields(config) if f.name not in NOT_SETTINGS}
    return json.loads(json.dumps(d, default=str))


def settings_differ(a: dict[str, Any], b: dict[str, Any]) -> str:
    """The settings in which `a` differs from `b`, as "key a, not b" parts."""
    keys = sorted(set(a) | set(b))
    return ", ".join(f"{k} {a.get(k)}, not {b.get(k)}" for k in keys if a.get(k) != b.get(k))


def code_commit() -> str:
    """The git commit of this code, or "unknown" outside a git checkout."""
    root = Path(__file__).resolve().parents[2]

    def git(*args: str) -> str:
        return subprocess.run(["git", *args], cwd=root, capture_output=True, text=True, check=True).stdout

    try:
        commit = git("rev-parse", "--short", "HEAD").strip()
        changed = git("status", "--porcelain", "--untracked-files=no", "--", *CODE).strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return commit + ("+changes" if changed else "")


def save_record(folder: Path, record: SeedRecord) -> Path:
    """Write the record whole or not at all: a run stopped mid-write leaves the one before."""
    path = folder / RECORD
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".{os.getpid()}.tmp")
    tmp.write_text(json.dumps(dataclasses.asdict(record), indent=1) + "\n")
    os.replace(tmp, path)
    return path


def load_records(out: Path) -> tuple[list[SeedRecord], list[str]]:
    """The seeds' records in `out` (`seed-N/directions.json`), by seed; and a line for each seed
    folder that has none that can be counted, saying why."""
    records, uncounted = [], []
    for folder in sorted(p for p in out.glob("seed-*") if p.is_dir()):
        path = folder / RECORD
        if not path.exists():
            if (folder / "results.md").exists():
                uncounted.append(f"{folder.name}: no {RECORD} (run before seeds kept their records)")
            continue
        try:
            d = json.loads(path.read_text())
            d["shown"] = {claim: (str(fig), bool(holds)) for claim, (fig, holds) in d["shown"].items()}
            d["settings"] = ADDED_SETTINGS | d["settings"]
            record = SeedRecord(**d)
        except (json.JSONDecodeError, KeyError, TypeError, ValueError) as e:
            uncounted.append(f"{folder.name}: {RECORD} unreadable ({type(e).__name__}: {e})")
            continue
        if folder.name != f"seed-{record.seed}":
            uncounted.append(f"{folder.name}: holds seed {record.seed}'s record, not its own")
            continue
        records.append(record)
    return sorted(records, key=lambda r: r.seed), uncounted
