"""The dataset card (README.md) of an export: what a user of the data needs before loading it.

Its YAML header tells the Hugging Face Hub where the files are (a Layout: the HF export's, or the
LeRobotDataset's); its body gives how to load it, the schema, how many episodes each robot and
home gave, which consent rules decided what was left out (and what was), how curation shows in
the data, and the Fleet release that wrote it.
"""

from __future__ import annotations

import datetime as dt
import importlib.metadata
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from fleet.store.export_state import Shard


@dataclass(frozen=True)
class Layout:
    """How an export's files lie and load: the card's YAML header and the lines that show it."""

    header: str
    files: str  # what the data files are, after their count ("Parquet shards under `data/`")
    usage: tuple[str, ...]  # Python that loads it, THIS_FOLDER for the export's folder
    labels: str  # which columns hold the curator's label and the robot's


HF = Layout(
    header="""---
pretty_name: Fleet grasp episodes
tags: [robotics, grasping]
configs:
- config_name: default
  data_files:
  - split: train
    path: data/train-*.parquet
---
""",
    files="Parquet shards under `data/`",
    usage=(
        "import datasets",
        'ds = datasets.load_dataset("parquet", data_dir="THIS_FOLDER")["train"]   # images as PIL',
        "import pyarrow.parquet as pq",
        'table = pq.read_table("THIS_FOLDER/data")   # or pyarrow alone: image = {bytes: PNG, path}',
    ),
    labels="`success` is the curator's label, `original_success` the robot's",
)


@dataclass(frozen=True)
class Provenance:
    """What decided which episodes are in the export."""

    require_consent: bool
    include_flagged: bool
    homes: Sequence[str]  # the homes exported
    excluded: Mapping[str, str]  # home -> why it was left out
    flagged_left_out: int


def write_card(
    out: Path,
    fields: Mapping[str, tuple[object, str]],
    shards: Sequence[Shard],
    provenance: Provenance,
    layout: Layout = HF,
) -> Path:
    path = Path(out) / "README.md"
    path.write_text(render(fields, shards, provenance, layout))
    return path


def render(
    fields: Mapping[str, tuple[object, str]], shards: Sequence[Shard], p: Provenance, layout: Layout = HF
) -> str:
    episodes = sum(s.rows for s in shards)
    successes = sum(s.successes for s in shards)
    lines = [
        layout.header,
        "# Fleet grasp episodes",
        "",
        f"{episodes:,} grasp attempts by a fleet of low-cost home robots ({_rate(successes, episodes)} "
        f"successful), in {len(shards)} {layout.files}. Exported by Fleet "
        f"{fleet_version()} on {dt.datetime.now(dt.UTC):%Y-%m-%d %H:%M} UTC.",
        "",
        "```python",
        *layout.usage,
        "```",
        "",
        "## Schema",
        "",
        "| column | type | what |",
        "| --- | --- | --- |",
        *(f"| `{name}` | {_type(feature)} | {what} |" for name, (feature, what) in fields.items()),
        "",
        "## Episodes per robot",
        "",
        *_counts("robot", _sum(s.robots for s in shards)),
        "## Episodes per home",
        "",
        *_counts("home", _sum(s.homes for s in shards)),
        "## Consent and curation",
        "",
        *_provenance(p, shards, layout),
    ]
    return "\n".join(lines) + "\n"


def fleet_version() -> str:
    try:
        return importlib.metadata.version("fleet")
    except importlib.metadata.PackageNotFoundError:  # run from a checkout that was never installed
        return "unknown (not installed)"


def _type(feature: object) -> str:
    if not isinstance(feature, dict):
        return str(feature)
    kind = feature.get("_type")
    if kind == "Value":
        return feature["dtype"]
    if kind == "Image":
        return "image (PNG; `{bytes, path}`)"
    if kind == "List":
        return f"list of {_type(feature['feature'])}"
    return "struct of " + ", ".join(f"`{k}` {_type(v)}" for k, v in feature.items())


def _sum(counters: Iterable[Mapping[str, int]]) -> Counter[str]:
    total: Counter[str] = Counter()
    for c in counters:
        total.update(c)
    return total


def _counts(kind: str, counts: Counter[str]) -> list[str]:
    return [
        f"| {kind} | episodes |",
        "| --- | ---: |",
        *(f"| {name} | {n:,} |" for name, n in sorted(counts.items())),
        "",
    ]


def _provenance(p: Provenance, shards: Sequence[Shard], layout: Layout) -> list[str]:
    rule = (
        "Only homes whose owner's consent, on record in the fleet's store, covered training when the "
        "export ran (consent given, in scope `train`, started, not expired, not withdrawn)."
        if p.require_consent
        else "Exported by a lab that keeps no consent records (`--no-require-consent`): every home "
        "except those whose consent was withdrawn or has expired."
    )
    excluded = [f"- `{home}`: {why}" for home, why in sorted(p.excluded.items())] or ["- none"]
    relabelled = sum(s.relabelled for s in shards)
    flagged = sum(s.flagged for s in shards)
    curation = (
        f"Flagged episodes are included ({flagged:,}), marked in `flagged`."
        if p.include_flagged
        else f"Episodes a curator flagged are left out ({p.flagged_left_out:,} in the exported homes)."
    )
    return [
        rule,
        "",
        f"Homes exported: {', '.join(f'`{h}`' for h in p.homes) or 'none'}. Homes left out, and why:",
        "",
        *excluded,
        "",
        curation,
        f"Episodes relabelled by a curator: {relabelled:,} ({layout.labels}).",
    ]


def _rate(k: int, n: int) -> str:
    return f"{k / n:.1%}" if n else "none"
