"""The noise experiment's section of docs/results.md: written once, replaced on a rerun, and kept
when the paper experiment rewrites the rest of the page."""

from __future__ import annotations

from pathlib import Path

from fleet.experiments import report
from fleet.experiments.noise import (
    BEGIN,
    END,
    NEWCOMER,
    SUPPORTED,
    NoiseConfig,
    NoiseResults,
    RobotRow,
    write_section,
)
from learner.evaluate import NoiseRecovery
from learner.metrics import Interval


def _results(shift: float) -> NoiseResults:
    rec = NoiseRecovery(100, 0.9, 80, 0.95, (shift, 0.0), (8.0, 0.0), (0.1,) * 9)
    grid = "3x3, 8 px (the paper's)"
    live = {grid: (20, 50), f"{grid}, {SUPPORTED}": (30, 50)}
    evidence = {grid: Interval(-0.05, -0.08, -0.02)}
    rows = [
        RobotRow("on-grid", "offset", {grid: rec}, evidence, live=dict(live)),
        RobotRow(NEWCOMER[0], NEWCOMER[1], {grid: rec}, evidence, live=dict(live)),
    ]
    return NoiseResults(
        NoiseConfig(),
        rows,
        Interval(-0.05, -0.08, -0.02),
        120,
        [(25, 3.0, (5.0, 0.0)), (200, 0.8, (7.2, 0.0))],
        (8.0, 0.0),
        [("grasps 1-90", (0.0, 1.0), 1.0, 1.0)],
        3600,
        30.0,
    )


def test_the_section_is_replaced_not_repeated_and_survives_the_paper_page(tmp_path: Path) -> None:
    page = tmp_path / "results.md"
    page.write_text("# The paper's experiments\n\nTable 1 ...\n")
    write_section(page, _results(6.0))
    write_section(page, _results(7.5))
    text = page.read_text()
    assert text.count(BEGIN) == 1 and text.count(END) == 1
    assert "+7.5, +0.0; 0.5 px" in text and "+6.0, +0.0" not in text
    assert "-0.050 [-0.080, -0.020]" in text and "No robot's live success fell" in text
    assert text.startswith("# The paper's experiments") and "drifting robot" in text.lower()
    # The paper experiment rewrites the page and keeps what the noise experiment wrote.
    assert report._kept_sections(page).strip() == text[text.index(BEGIN) : text.index(END) + len(END)]
