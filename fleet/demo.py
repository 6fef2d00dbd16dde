"""The demo: a simulated fleet that collects, retrains, promotes, pushes, and gets better.

What `fleet demo` (and `make demo`) runs on the embedded defaults: a coordinator with scheduling
and retraining on, four robots with different biases in three homes; each model is judged on
held-out grasps of those homes, a model that would replace a current one runs on a canary first
(half the robots) and reaches the rest only once shown better live there, and the closing table
(the CLI's) measures the last one live in a home of novel objects that training never saw. It
runs until `trainings` models have been trained, no model is in canary, and the last promoted one
has been used for `episodes_per_model` grasps per robot, then prints what happened. The
simulated robots are given by the CLI command (the one place of `fleet` that knows the simulator).
"""

from __future__ import annotations

import shlex
import shutil
import time
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

from rich.console import Console, Group
from rich.live import Live
from rich.table import Table
from sqlalchemy.exc import OperationalError
from sqlalchemy.orm import Session, sessionmaker

from fleet.coordinator.canary import describe, figures_from_json
from fleet.store.database import open_engine, session_factory, store_url
from fleet.store.queries import canaries_by_age, grasps_by_robot_and_model, models_by_age
from fleet.supervisor import LocalFleet


@dataclass(kw_only=True)
class DemoConfig:
    # Coordinator data folder (wiped first).
    data_dir: Path = Path("fleet-data/demo")
    endpoint: str = "tcp/127.0.0.1:7447"
    # Models to train before the demo ends (each on all data so far).
    trainings: int = 3
    # Retrain after this many new episodes.
    retrain_after: int = 500
    # Grasps per robot with the last promoted model before the demo ends.
    episodes_per_model: int = 60
    # Arguments for each `fleet train` run. The gate judges each model on a fifth of the episodes
    # (stable by id) of the homes it serves; how it does in a home it never saw is the closing
    # table's question (home-eval, live). Cross-fitted, as the coordinator retrains by default
    # (one robot out at a time: the folds are cut to the demo's four robots).
    train_args: str = (
        "--stage1-epochs 4 --stage2-epochs 10 --workers 1 --held-out-share 0.2 --crossfit-folds 6"
    )
    # Models judge grasps by the robots' depth images too (`fleet train --depth`), not by RGB
    # alone as the paper's do (docs/learning.md, section 13).
    depth: bool = True
    clock_speed: float = 60.0
    # A model that passes the gate against a current one goes first to half the robots (2 of 4),
    # judged at 40, 80 and 120 of their grasps on it: with two canaries at the demo's ~1 grasp/s
    # each, a look every ~20 s and a decision within about a minute.
    canary_args: str = "--canary 0.5 --canary-min-grasps 40 --canary-max-grasps 120"
    # Stop after this many minutes (wall clock) whatever happened.
    max_minutes: float = 15.0
    # Also serve the live Rerun viewer (`fleet viewer --serve`) at http://127.0.0.1:9090.
    viewer: bool = False


@dataclass
class Snapshot:
    per_robot_model: dict[
        tuple[str, str], tuple[int, int]
    ]  # (robot, model or "random") -> (episodes, successes)
    models: list[
        tuple
    ]  # version, status, episodes used, AUC, its interval (lo, hi), log-loss, the base rate's, note
    total: int
    # version, against, status, robots, figures, reason: each canary, in start order
    canaries: list[tuple] = field(default_factory=list)


# A model's figures the models table shows, from its manifest's metrics.
_MODEL_FIGURES = (
    "heldout_auc",
    "heldout_auc_lo",
    "heldout_auc_hi",
    "heldout_logloss",
    "heldout_base_logloss",
)


def snapshot(sessions: sessionmaker[Session]) -> Snapshot:
    """What the store holds now; empty while the coordinator has not yet made its schema."""
    try:
        per = grasps_by_robot_and_model(sessions)
        models = [
            (m.version, m.status, m.episodes_used, *(m.metrics.get(k) for k in _MODEL_FIGURES), m.note)
            for m in models_by_age(sessions)
        ]
        canaries = [
            (c.version, c.base_version, c.status, c.robots, c.figures, c.reason)
            for c in canaries_by_age(sessions)
        ]
    except OperationalError:
        return Snapshot({}, [], 0)
    return Snapshot(per, models, sum(n for n, _ in per.values()), canaries)


def render(snap: Snapshot, robots: list[str], elapsed: float) -> Group:
    versions = ["random"] + [m[0] for m in snap.models if any(k[1] == m[0] for k in snap.per_robot_model)]
    live = Table(
        title=f"Live grasp success per robot and model ({snap.total} episodes, {elapsed / 60:.1f} min)"
    )
    live.add_column("robot")
    for v in versions:
        live.add_column(v)
    for r in robots:
        cells = []
        for v in versions:
            n, s = snap.per_robot_model.get((r, v), (0, 0))
            cells.append(f"{s / n:.0%} of {n}" if n else "-")
        live.add_row(r, *cells)
    totals = []
    for v in versions:
        n = sum(snap.per_robot_model.get((r, v), (0, 0))[0] for r in robots)
        s = sum(snap.per_robot_model.get((r, v), (0, 0))[1] for r in robots)
        totals.append(f"{s / n:.0%} of {n}" if n else "-")
    live.add_row("training robots", *totals)
    models = Table(title="Models")
    for col in (
        "version",
        "status",
        "episodes used",
        "held-out AUC [95%]",
        "held-out log-loss",
        "base rate's",
        "note",
    ):
        models.add_column(col)
    for version, status, used, auc, lo, hi, loss, base, note in snap.models:
        models.add_row(
            version,
            status,
            str(used),
            "-" if auc is None else f"{auc:.3f} [{lo:.3f}, {hi:.3f}]",
            "-" if loss is None else f"{loss:.4f}",
            "-" if base is None else f"{base:.4f}",
            note,
        )
    return Group(models, *([canary_table(snap.canaries)] if snap.canaries else []), live)


def canary_table(canaries: list[tuple]) -> Table:
    """Each canary: where it ran, its live figures with their intervals, and what was decided."""
    table = Table(title="Canaries: a model that passed the gate, on a share of the robots first")
    for col in ("model", "against", "robots", "status", "figures (intervals at each look's level)", "reason"):
        table.add_column(col)
    for version, base, status, robots, figures, reason in canaries:
        table.add_row(
            version,
            base,
            ", ".join(robots),
            status.replace("_", " "),
            describe(figures_from_json(figures)) if figures else "-",
            reason,
        )
    return table


def run_demo(config: DemoConfig, robots: dict[str, dict], console: Console | None = None) -> Snapshot:
    """Run the demo with `robots`: robot id -> options of the `sim` driver (home, bias, battery)."""
    console = console or Console()
    shutil.rmtree(config.data_dir, ignore_errors=True)
    # Read-only here: the coordinator makes the schema; until it has, a snapshot is empty.
    engine = open_engine(store_url(config.data_dir, None), create=False)
    try:
        return _run(config, robots, console, session_factory(engine))
    finally:
        engine.dispose()


def _run(
    config: DemoConfig, robots: dict[str, dict], console: Console, db: sessionmaker[Session]
) -> Snapshot:
    start = time.time()
    with LocalFleet(config.data_dir / "run", config.endpoint) as local:
        local.register(
            config.data_dir, {robot_id: options["home"]["id"] for robot_id, options in robots.items()}
        )
        local.start_coordinator(
            config.data_dir,
            [
                "--schedule",
                "--target-grasps",
                "40",
                "--retrain-after",
                str(config.retrain_after),
                "--retrain-min",
                str(config.retrain_after),
                "--train-args",
                f"{config.train_args} --depth" if config.depth else config.train_args,
                *shlex.split(config.canary_args),
            ],
        )
        if config.viewer:
            local.start_viewer(["--serve"])
            console.print(
                "live viewer: http://127.0.0.1:9090/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A9876%2Fproxy"
            )
        for robot_id, options in robots.items():
            local.start_agent(robot_id, "sim", options | {"clock_start": start})
        names = list(robots)
        # Transient: the closing report prints the final tables once (a log file got them twice).
        live_view = Live(
            render(snapshot(db), names, 0), console=console, refresh_per_second=0.5, transient=True
        )
        with live_view as live:
            while True:
                time.sleep(2.0)
                snap = snapshot(db)
                live.update(render(snap, names, time.time() - start))
                if local.exited():
                    raise RuntimeError(
                        f"fleet processes exited early: {local.exited()}; logs in {config.data_dir / 'run'}"
                    )
                if _done(snap, config, names) or time.time() - start > 60 * config.max_minutes:
                    break
    return snapshot(db)


def _done(snap: Snapshot, config: DemoConfig, robots: list[str]) -> bool:
    if len(snap.models) < config.trainings or any(m[1] == "canary" for m in snap.models):
        return False
    promoted = [m[0] for m in snap.models if m[1] == "promoted"]
    if not promoted:
        return False
    counts = defaultdict(int)
    for (robot, version), (n, _) in snap.per_robot_model.items():
        if version == promoted[-1]:
            counts[robot] += n
    return all(counts[r] >= config.episodes_per_model for r in robots)
