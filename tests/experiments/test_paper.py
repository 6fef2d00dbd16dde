"""The paper's experiment at CI size: the pipeline runs end to end and writes every table.

It checks that each table and figure is produced with intervals and beside its baselines (a
constant, an untrained network, the random policy, the oracle), not what the figures are (at this
scale they mean nothing); `fleet experiment paper --scale paper` gives docs/results.md.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from support.ports import free_port

from fleet.experiments.paper import PaperConfig, paper_results
from fleet.experiments.report import PHASES, write_report
from fleet.experiments.seeds import DEPTH, LEARNED, RANDOM, record_of, write_summary
from learner.evaluate import evaluate
from learner.weights import load


def _first_grasps(res: object) -> set[str]:
    """The episodes each unseen robot was calibrated on: its first `calibrate_after`, in time."""
    first: set[str] = set()
    for robot in res.unseen_robots:
        mine = sorted(
            (r for r in res.tests["Unseen homes, novel objects"] if r.robot_id == robot), key=lambda r: r.time
        )
        first |= {r.episode_id for r in mine[: res.calibrate_after]}
    return first


@pytest.mark.slow
def test_ci_sized_paper_experiment_writes_every_table(tmp_path: Path) -> None:
    config = PaperConfig(
        episodes=48,
        trials=4,
        stage1_epochs=1,
        stage2_epochs=2,
        curve_sizes=(24, 48),
        home_counts=(1, 3),
        out=tmp_path / "docs",
        work_dir=tmp_path / "work",
        endpoint=f"tcp/127.0.0.1:{free_port()}",
        command="test",
    )
    res = paper_results(config, progress=lambda msg: None)
    write_report(config.out / "results.md", res)
    # The four models are kept in the work folder as the report judged them.
    for name, version in (
        ("Patch-Grasp / Lab", "patch-grasp-lab"),
        ("Robust-Grasp / Home", "robust-grasp-home"),
    ):
        kept, manifest = load(config.work_dir / "models" / f"{version}.json")
        patch_only = manifest["kind"] == "patch-grasp"
        assert patch_only == name.startswith("Patch-Grasp")
        again = evaluate(kept, res.tests["Home"], config.work_dir / "store" / "blobs", patch_only=patch_only)
        assert np.allclose(again.probabilities, res.table1[(name, "Home")].probabilities, atol=1e-6), name
    report = (config.out / "results.md").read_text()
    for heading in (
        "Table 1a: held-out ROC-AUC",
        "Table 1b",
        "Table 1c",
        "Table 1d",
        "Table 1e",
        "Is the simulator learnable",
        "Learning curves",
        "Table 2",
        "Table 3",
        "NMN recovery",
        "Beyond the paper",
        "Robust-Grasp against Patch-Grasp",
        "Targets, as measured",
    ):
        assert f"## {heading}" in report, heading
    for row in (
        "| Patch-Grasp / Lab |",
        "| Robust-Grasp / Home |",
        "| Untrained network |",
        "| base-rate predictor |",
        "| majority class |",
        "Random policy",
        "Untrained network, same inference pipeline",
        "Simulator oracle",
        "Depth heuristic",
        "| r2 |",
    ):
        assert row in report, row
    assert report.count("[") > 60 and "(n=" in report  # every figure with its interval and count
    # The header says where the run's minutes went, phase by phase.
    assert "(collection " in report and all(words in report for words in PHASES.values())
    for figure in ("results-nmn-field.png", "results-reliability.png"):
        assert (tmp_path / "docs" / figure).stat().st_size > 1000
    assert "| u1 (accurate) | u2 (offset" in report and "GPN alone, executed patches" in report
    # Table 1e: each unseen robot calibrated on its first grasps, all judged on the same later ones.
    assert "| Robust-Grasp / Home, calibrated |" in report and "| Patch-Grasp / Home, as trained |" in report
    assert (
        f"- The same after calibrating each unseen robot on its first {res.calibrate_after} grasps" in report
    )
    later = {r.episode_id for r in res.unseen_later}
    assert res.calibrate_after >= 1 and later and not later & _first_grasps(res)
    trained, calibrated = (
        res.calibrated[("Robust-Grasp / Home", how)] for how in ("as trained", "calibrated")
    )
    assert trained.n == calibrated.n == len(later)
    assert (trained.probabilities != calibrated.probabilities).any(), "calibration changed nothing"

    # Over seeds, a direction is reproduced only if it holds in every seed.
    def seed(k: int, learned: tuple[int, int], depth: tuple[int, int] = (70, 100)) -> object:
        return record_of(
            dataclasses.replace(
                res,
                config=dataclasses.replace(config, seed=k),
                table3=res.table3 | {LEARNED: learned, RANDOM: (10, 100), DEPTH: depth},
            ),
            commit="abc1234",
        )

    claim = "| Live, accurate robot: Robust-Grasp (Home) above the random policy |"
    target = "| Live, accurate robot: the target"
    for seeds, verdict, target_verdict in (
        ([seed(0, (90, 100)), seed(1, (90, 100))], "| yes |", "| yes |"),
        ([seed(0, (90, 100)), seed(1, (90, 100), depth=(85, 100))], "| yes |", "| no |"),
        ([seed(0, (90, 100)), seed(1, (15, 100))], "| no |", "| no |"),
    ):
        write_summary(tmp_path / "seeds.md", seeds)
        row = next(
            line for line in (tmp_path / "seeds.md").read_text().splitlines() if line.startswith(target)
        )
        assert row.endswith(target_verdict), row
        row = next(
            line for line in (tmp_path / "seeds.md").read_text().splitlines() if line.startswith(claim)
        )
        assert row.endswith(verdict), row
    # Table 1e's direction reads the calibrated and as-trained models on the same later grasps.
    calibration_row = next(
        line
        for line in (tmp_path / "seeds.md").read_text().splitlines()
        if line.startswith("| Calibrating each unseen robot")
    )
    assert calibration_row.count(" -> ") == 2, calibration_row
    # Do no harm: one robot that correction makes worse than its interval fails the direction.
    harmless = {"r1": ((40, 50), (41, 50)), "r3": ((10, 50), (45, 50))}
    harmful = harmless | {"r1": ((40, 50), (25, 50))}
    for corrections, verdict in (((harmless, harmless), "| yes |"), ((harmless, harmful), "| no |")):
        write_summary(
            tmp_path / "seeds.md",
            [record_of(dataclasses.replace(res, correction=c), commit="abc1234") for c in corrections],
        )
        row = next(
            line
            for line in (tmp_path / "seeds.md").read_text().splitlines()
            if line.startswith("| Do no harm")
        )
        assert row.endswith(verdict) and "r1: 80.0%" in row, row


def test_robust_grasp_alone_is_trained_cross_fitted_where_asked() -> None:
    """Patch-Grasp has no noise network to warm up, so only Robust-Grasp takes the folds."""
    from fleet.experiments.paper import training_of

    config = PaperConfig(crossfit_folds=6)
    assert training_of(config, patch_only=False).crossfit_folds == 6
    assert training_of(config, patch_only=True).crossfit_folds == 0
    assert training_of(PaperConfig(), patch_only=False).crossfit_folds == 0
