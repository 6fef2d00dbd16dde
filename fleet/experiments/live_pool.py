"""Live trials of many policies at once, spread over this machine's cores.

An experiment's live tables are cells: a policy on a robot for some trials (`live_success`). The
cells are independent single-core jobs (physics steps and one GPN pass at a time), run in forked
worker processes (fleet/experiments/workers.py); each cell's (successes, trials) travels back.

Cells of one group run in one worker, in order: cells of one model on one robot meet the same
scenes, and a score cache shared between them (learner/score_cache.py) scores each scene once.
A cell's outcome does not depend on where or with what it ran.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable, Mapping
from dataclasses import dataclass

from fleet.experiments.live import Chooser, live_success
from fleet.experiments.workers import cores, in_workers
from sim_fleet.bias import RobotBias
from sim_fleet.homes import HomeSpec


@dataclass(frozen=True)
class Cell:
    """A policy on a robot: `trials` fresh scenes over the homes, from the seed (`live_success`)."""

    choose: Chooser
    robot_id: str
    bias: RobotBias
    trials: int
    homes: list[HomeSpec]
    seed: int
    # Cells with the same group run in the same worker, in the order given (a shared score cache).
    group: Hashable = None
    # (fleet clock, grasps made) the robot goes on from (`live_success`'s `life`).
    life: tuple[float, int] = (0.0, 0)


def run_cells(
    cells: Mapping[Hashable, Cell],
    *,
    workers: int | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict[Hashable, tuple[int, int]]:
    """Every cell's (successes, trials), keyed and ordered as given. `workers`: processes (default
    one per core; 1 runs the cells here, one group after another)."""
    groups: dict[tuple[str, Hashable], list[Hashable]] = {}
    for key, cell in cells.items():
        groups.setdefault(("cell", key) if cell.group is None else ("group", cell.group), []).append(key)
    # The longest groups first, so that no worker is left with a long one at the end.
    order = sorted(groups.values(), key=lambda keys: -sum(cells[k].trials for k in keys))

    def job(keys: list[Hashable]) -> Callable[[], list[tuple[int, int]]]:
        def run() -> list[tuple[int, int]]:
            return [
                live_success(c.choose, c.robot_id, c.homes, c.bias, c.trials, c.seed, life=c.life)
                for c in (cells[k] for k in keys)
            ]

        return run

    if progress:
        progress(
            f"  live: {len(cells)} cells in {len(order)} groups, "
            f"{min(workers or cores(), len(order))} processes"
        )

    def report(i: int, _: object) -> None:
        # A line a tenth of the way, not one a group.
        if progress and (i + 1) * 10 // len(order) > i * 10 // len(order):
            progress(f"  live: {i + 1} of {len(order)} groups of cells done")

    results = in_workers([job(keys) for keys in order], workers=workers, done=report)
    out = {k: r for keys, rs in zip(order, results, strict=True) for k, r in zip(keys, rs, strict=True)}
    return {k: out[k] for k in cells}
