"""Seeds of `fleet experiment paper --seeds` join one summary through the records they leave on
disk, whenever each was run; what cannot be counted is named on the page, not dropped."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

from typer.testing import CliRunner

from fleet.cli import app
from fleet.experiments.paper import PaperConfig
from fleet.experiments.seed_records import (
    RECORD,
    SeedRecord,
    code_commit,
    load_records,
    save_record,
    settings_of,
)
from fleet.experiments.seeds import DIRECTIONS, write_summary

FIRST, SECOND = DIRECTIONS[0].claim, DIRECTIONS[1].claim


def _record(config: PaperConfig, seed: int, commit: str, shown: dict[str, tuple[str, bool]]) -> SeedRecord:
    return SeedRecord(seed, settings_of(dataclasses.replace(config, seed=seed)), commit, shown, "fleet x")


def _row(page: str, claim: str) -> str:
    return next(line for line in page.splitlines() if line.startswith(f"| {claim} |"))


def test_seeds_on_disk_join_and_what_cannot_count_is_named(tmp_path: Path) -> None:
    config = PaperConfig.at_scale("medium", depth=True)
    out = tmp_path / "docs"
    every = {d.claim: ("0.80 [0.77, 0.82]", True) for d in DIRECTIONS}
    save_record(out / "seed-0", _record(config, 0, "aaa1111", every | {SECOND: ("-0.1", False)}))
    # Seed 1's code did not yet measure two directions.
    older = {k: v for k, v in every.items() if k not in (FIRST, SECOND)}
    save_record(out / "seed-1", _record(config, 1, "bbb2222", older))
    save_record(
        out / "seed-2", _record(dataclasses.replace(config, episodes=96), 2, "aaa1111", every)
    )  # other settings
    (out / "seed-3").mkdir()
    (out / "seed-3" / "results.md").write_text("# a run from before records\n")
    (out / "seed-4").mkdir()
    (out / "seed-4" / RECORD).write_text('{"seed": 4, "settings": {')  # cut short
    save_record(out / "seed-5", _record(config, 1, "bbb2222", older))  # a copy under another name

    records, uncounted = load_records(out)
    assert [r.seed for r in records] == [0, 1, 2]
    assert records[0].settings == settings_of(config), "settings survive the round trip"
    assert records[0].shown[SECOND] == ("-0.1", False)
    assert [line.split(":")[0] for line in uncounted] == ["seed-3", "seed-4", "seed-5"], uncounted

    write_summary(out / "seeds.md", records, settings_of(config), uncounted)
    page = (out / "seeds.md").read_text()
    assert "| direction | seed 0 | seed 1 | reproduced |" in page, page
    assert "- seed 2: run with episodes 96, not 6000" in page
    assert "- seed-3: no directions.json" in page and "- seed-4: directions.json unreadable" in page
    assert "- seed-5: holds seed 1's record, not its own" in page
    assert "Only 2 seeds counted, fewer than 3" in page
    assert "The seeds ran on different code" in page and "- seed 1: bbb2222, `fleet x`" in page
    # Not measured leaves a direction unknown, unless another seed already refutes it.
    assert _row(page, FIRST).endswith("| not measured | unknown |"), _row(page, FIRST)
    assert _row(page, SECOND).endswith("| no |"), _row(page, SECOND)
    assert _row(page, DIRECTIONS[2].claim).endswith("| yes |")


def test_a_record_from_before_a_setting_existed_joins_the_runs_at_its_default(tmp_path: Path) -> None:
    config = PaperConfig.at_scale("medium", depth=True)
    old = _record(config, 0, "aaa1111", {FIRST: ("0.8", True)})
    for added in (
        "nmn_field",
        "grid",
        "spacing",
        "noise",
        "view_channel",
        "parallax_channel",
        "floor_patches",
    ):
        old.settings.pop(added)  # written before the options were
    save_record(tmp_path / "seed-0", old)
    save_record(tmp_path / "seed-1", _record(dataclasses.replace(config, nmn_field=True), 1, "bbb2222", {}))
    finer = dataclasses.replace(config, grid=5, spacing=4)
    save_record(tmp_path / "seed-2", _record(finer, 2, "ccc3333", {}))
    records, _ = load_records(tmp_path)
    assert records[0].settings == settings_of(config), records[0].settings
    assert records[1].settings != settings_of(config), "a run with the field is not one without"
    assert records[2].settings == settings_of(finer) != settings_of(config), "nor one on another grid"


def test_a_record_names_the_code_it_ran() -> None:
    assert re.fullmatch(r"[0-9a-f]{7,}(\+changes)?|unknown", code_commit())


def test_fleet_experiment_seeds_rewrites_the_summary_from_the_records(tmp_path: Path) -> None:
    config = PaperConfig.at_scale("small")
    every = {d.claim: ("x", True) for d in DIRECTIONS}
    for seed, episodes in ((0, 1200), (1, 1200), (2, 600)):
        record = _record(dataclasses.replace(config, episodes=episodes), seed, "aaa1111", every)
        save_record(tmp_path / f"seed-{seed}", record)
    runner = CliRunner()
    result = runner.invoke(app, ["experiment", "seeds", str(tmp_path)])
    assert result.exit_code == 0 and "seeds 0, 1" in result.output, result.output
    assert "| direction | seed 0 | seed 1 | reproduced |" in (tmp_path / "seeds.md").read_text()
    result = runner.invoke(app, ["experiment", "seeds", str(tmp_path), "--like", "2"])
    assert result.exit_code == 0 and "seeds 2" in result.output, result.output
    result = runner.invoke(app, ["experiment", "seeds", str(tmp_path), "--like", "7"])
    assert result.exit_code == 2 and "no record of seed 7" in result.output, result.output
    result = runner.invoke(app, ["experiment", "seeds", str(tmp_path / "empty")])
    assert result.exit_code == 2 and "no seed record" in result.output, result.output
