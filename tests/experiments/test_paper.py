"""The paper's experiment at CI size: the pipeline runs end to end and writes every table.

It checks that each table and figure is produced with intervals and beside its baselines (a
constant, an untrained network, the random policy, the oracle), not what the figures are (at this
scale they mean nothing); `fleet experiment paper --scale paper` gives docs/results.md.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from conftest import free_port
from fleet.experiments.paper import PaperConfig, run_paper


@pytest.mark.slow
def test_ci_sized_paper_experiment_writes_every_table(tmp_path: Path) -> None:
    config = PaperConfig(
        episodes=48, trials=4, stage1_epochs=1, stage2_epochs=2, curve_sizes=(24, 48), home_counts=(1, 3),
        out=tmp_path / "docs", work_dir=tmp_path / "work", endpoint=f"tcp/127.0.0.1:{free_port()}", command="test",
    )
    report = run_paper(config, progress=lambda msg: None).read_text()
    for heading in ("Table 1a: held-out ROC-AUC", "Table 1b", "Table 1c", "Is the simulator learnable", "Learning curves", "Table 2", "Table 3", "NMN recovery", "Beyond the paper", "Robust-Grasp against Patch-Grasp", "Targets, as measured"):
        assert f"## {heading}" in report, heading
    for row in ("| Patch-Grasp / Lab |", "| Robust-Grasp / Home |", "| Untrained network |", "| base-rate predictor |", "| majority class |", "Random policy", "Untrained network, same inference pipeline", "Simulator oracle", "Depth heuristic", "| r2 |"):
        assert row in report, row
    assert report.count("[") > 60 and "(n=" in report  # every figure with its interval and count
    for figure in ("results-nmn-field.png", "results-reliability.png"):
        assert (tmp_path / "docs" / figure).stat().st_size > 1000
