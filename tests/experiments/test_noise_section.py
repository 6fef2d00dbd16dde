"""The noise experiment's section of docs/results.md: written once, replaced on a rerun, and kept
when the paper experiment rewrites the rest of the page."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from fleet.experiments import report
from fleet.experiments.noise import (
    BASELINES,
    BEGIN,
    END,
    HOME_OF,
    NEWCOMER,
    SUPPORTED,
    BesideTwin,
    NoiseConfig,
    NoiseResults,
    RobotFigures,
    home_options,
    own_home,
    write_section,
)
from learner.evaluate import NoiseRecovery
from learner.metrics import Interval
from sim_fleet.driver import make_robot


def _results(
    shift: float, depth: bool = False, beside_twin: BesideTwin | None = None, **patch_inputs: bool
) -> NoiseResults:
    rec = NoiseRecovery(100, 0.9, 80, 0.95, (shift, 0.0), (8.0, 0.0), (0.1,) * 9)
    grid = "3x3, 8 px (the paper's)"
    live = {grid: (20, 50), f"{grid}, {SUPPORTED}": (30, 50)}
    evidence = {grid: Interval(-0.05, -0.08, -0.02)}
    # The baselines as distinct counts, so that each can be found in its own column.
    baselines = {name: (10 + i, 50) for i, name in enumerate(BASELINES)}
    rows = [
        RobotFigures("on-grid", "offset", {grid: rec}, evidence, live=dict(live), baselines=baselines),
        RobotFigures(NEWCOMER[0], NEWCOMER[1], {grid: rec}, evidence, live=dict(live)),
    ]
    return NoiseResults(
        NoiseConfig(depth=depth, **patch_inputs),
        rows,
        Interval(-0.05, -0.08, -0.02),
        120,
        {grid: [(25, 3.0, (5.0, 0.0)), (200, 0.8, (7.2, 0.0))]},
        (8.0, 0.0),
        {
            grid: [("grasps 1-90", (0.0, 1.0), 1.0, 1.0)],
            "3x3, 8 px, with a drift term": [("grasps 1-90", (0.0, 1.0), 0.4, 0.3)],
        },
        3600,
        30.0,
        beside_twin,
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
    assert "| 200 | +7.2, +0.0; 0.8 px |" in text  # the newcomer's calibration curve
    assert text.startswith("# The paper's experiments") and "drifting robot" in text.lower()
    assert "| grasps 1-90 | +0.0, +1.0 | 1.0 | 1.0 | 0.4 | 0.3 |" in text  # both models over its life
    # The paper experiment rewrites the page and keeps what the noise experiment wrote.
    assert report._kept_sections(page).strip() == text[text.index(BEGIN) : text.index(END) + len(END)]


def test_the_live_table_sets_each_robot_beside_the_policies_without_learning(tmp_path: Path) -> None:
    page = tmp_path / "results.md"
    write_section(page, _results(6.0))
    lines = page.read_text().splitlines()
    header = next(line for line in lines if line.startswith("| robot | random policy"))
    columns = [c.strip() for c in header.strip("|").split("|")]
    assert columns[1:5] == list(BASELINES) and columns[5] == "3x3, 8 px (the paper's)"
    cells = [
        c.strip()
        for c in next(line for line in lines if line.startswith("| on-grid | 20.0%")).strip("|").split("|")
    ]
    # random, untrained, depth, oracle: 10, 11, 12, 13 of 50; then the learned policy's 20 of 50.
    assert [c.split("%")[0] for c in cells[1:6]] == ["20.0", "22.0", "24.0", "26.0", "40.0"]
    newcomer = next(line for line in lines if line.startswith(f"| {NEWCOMER[0]} | -"))
    assert newcomer.count("| - ") == 4  # no baselines measured for it here: shown as missing, not zero


def test_the_newcomer_is_set_beside_its_twin_on_its_scenes_and_on_the_twins(tmp_path: Path) -> None:
    page = tmp_path / "results.md"
    write_section(page, _results(6.0))
    assert "the calibrated newcomer" not in page.read_text()  # no comparison run: none claimed
    beside = BesideTwin((75, 100), (90, 100), (80, 100), (70, 100), (7.2, 0.1), (6.0, -2.2))
    write_section(page, _results(6.0, beside_twin=beside))
    text = " ".join(page.read_text().split())
    # 75 of 100 lies inside 80 of 100's interval [71.1, 86.7] and outside 90 of 100's [82.6, 94.5].
    assert "the calibrated newcomer 75.0% [65.7, 82.5] (n=100)" in text
    assert "80.0% [71.1, 86.7] (n=100) on its own scenes (within its interval)" in text
    assert "as trained, 90.0% [82.6, 94.5] (n=100) (outside its interval)" in text
    assert "(simulator ground truth), 70.0% [60.4, 78.1] (n=100) (within its interval)" in text
    assert "mean shift of +7.2, +0.1 px, on-grid's as trained +6.0, -2.2 px (true +8.0, +0.0)" in text
    assert "(uncorrected: its held-out evidence" not in text
    # Where the twin's evidence did not support correcting it, its cells say they ran uncorrected.
    write_section(page, _results(6.0, beside_twin=dataclasses.replace(beside, twin_corrected=False)))
    text = " ".join(page.read_text().split())
    assert "on its own scenes (uncorrected: its held-out evidence does not support correcting it)" in text
    assert "as trained, 90.0% [82.6, 94.5] (n=100) (uncorrected: its held-out evidence" in text


def test_the_section_says_what_the_models_judged_grasps_by(tmp_path: Path) -> None:
    cases = [
        ({}, "models judge RGB alone"),
        ({"depth": True}, "models judge RGB and the noisy depth image)"),
        ({"depth": True, "floor_patches": True}, "the noisy depth image, with floor patches)"),
        (
            {"depth": True, "parallax_channel": True, "floor_patches": True},
            "with the parallax channel and floor patches)",
        ),
    ]
    for inputs, words in cases:
        write_section(tmp_path / "results.md", _results(6.0, **inputs))
        assert words in (tmp_path / "results.md").read_text(), inputs


def test_the_models_and_the_untrained_network_see_the_same_patches() -> None:
    from learner.config import ModelConfig

    inputs = NoiseConfig(depth=True, floor_patches=True).patch_inputs()
    assert ModelConfig(**inputs).patch_inputs()["floor_patches"] is True
    assert inputs["camera_fov_deg"] is not None and NoiseConfig().patch_inputs()["camera_fov_deg"] is None


def test_live_trials_are_in_the_home_the_robot_collected_in() -> None:
    # A home's seed makes the whole home (camera mount, light, objects): live trials in another
    # seed's home of the same name would judge each robot's noise model in a home it never saw.
    for rid in HOME_OF:
        robot = make_robot(rid, {"home": home_options(rid), "seed": 3})
        try:
            assert robot.world.home == own_home(rid, 3), rid
        finally:
            robot.close()
    assert own_home("acc-1", 3) != own_home("acc-1", 4)
