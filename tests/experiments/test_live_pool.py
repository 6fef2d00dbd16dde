"""Live cells run in worker processes come out as they do one after another in this process."""

from __future__ import annotations

from fleet.experiments.live import depth_chooser, model_chooser, random_chooser, untrained_policy
from fleet.experiments.live_pool import Cell, run_cells
from learner.score_cache import ScoreCache
from sim_fleet.bias import RobotBias
from sim_fleet.homes import make_home


def cells() -> dict[str, Cell]:
    """Fresh choosers (their random draws start with the cell), two cells sharing a score cache."""
    homes = [make_home(f"eval-{i}", 100, novel_objects=True) for i in range(2)]
    biased = RobotBias(offset_m=(0.02, -0.01), jitter_m=0.002)
    planner = untrained_policy(0, ["r1"])
    planner.scores = ScoreCache(planner.model, size=8)
    return {
        "random": Cell(random_chooser(0), "r1", biased, 6, homes, 3),
        "depth": Cell(depth_chooser(0), "r2", RobotBias(), 6, homes, 3),
        "untrained": Cell(model_chooser(planner), "r1", biased, 2, homes, 3, group="untrained"),
        "untrained, corrected": Cell(
            model_chooser(planner, correct=True), "r1", biased, 2, homes, 3, group="untrained"
        ),
        "random, own home, later life": Cell(
            random_chooser(1), "r1", biased, 4, [make_home("home-1", 5)], 4, life=(3600.0, 500)
        ),
    }


def test_cells_in_worker_processes_match_the_same_cells_run_here() -> None:
    here = run_cells(cells(), workers=1)
    seen: list[str] = []
    pooled = run_cells(cells(), workers=2, progress=seen.append)
    assert pooled == here
    assert set(pooled) == set(cells())
    assert [n for _, n in pooled.values()] == [6, 6, 2, 2, 4]
    # Four groups (the two untrained cells are one), each reported as it comes back.
    assert seen[0] == "  live: 5 cells in 4 groups, 2 processes"
    assert len(seen) == 5 and seen[-1].endswith("4 of 4 groups of cells done")
