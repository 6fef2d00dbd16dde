"""The paper's experiment at CI size: the pipeline runs end to end and writes every table.

It checks that each table and figure is produced with intervals, not what the figures are (at
this scale they mean nothing); `fleet experiment paper` at its default scale gives docs/results.md.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from conftest import free_port
from fleet.experiments.paper import PaperConfig, run_paper


@pytest.mark.slow
def test_ci_sized_paper_experiment_writes_every_table(tmp_path: Path) -> None:
    config = PaperConfig(
        episodes=48, trials=4, stage1_epochs=1, stage2_epochs=1, curve_shares=(0.5, 1.0),
        out=tmp_path / "docs", work_dir=tmp_path / "work", endpoint=f"tcp/127.0.0.1:{free_port()}", command="test",
    )
    report = run_paper(config, progress=lambda msg: None).read_text()
    for heading in ("Table 1", "Table 2", "Table 3", "NMN: top-1", "Beyond the paper", "Learning curves", "Reading the results"):
        assert f"## {heading}" in report, heading
    for row in ("Patch-Grasp / Lab", "Robust-Grasp / Home", "Depth baseline", "Patch-Grasp (Lab)", "| r2 |"):
        assert row in report, row
    assert report.count("[") > 30 and "(n=" in report  # every figure with its interval and count
    assert (tmp_path / "docs" / "results-nmn-field.png").stat().st_size > 1000
