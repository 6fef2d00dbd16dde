"""`fleet experiment noise`: robot errors beyond the paper's, measured through the real system.

The paper's noise model weighs 9 candidate patches 8 pixels apart, one distribution per robot
id. Real cheap robots also miss by less than that spacing, by more than it, by a rotation or a
scale of their calibration, and drift over their life; and new robots join. One fleet of such
robots collects through agents and the coordinator; Robust-Grasp is trained on its grid of 3x3
candidates 8 px apart (the paper's), on a 5x5 grid 5 px apart (finer, and wider: +-10 px), and with
a continuous Gaussian offset integrated over a 5x5 grid of nodes 4 px apart (its mean can lie
between them), and Patch-Grasp beside them. For each robot, on its held-out grasps: the NMN's
predicted mean shift against the true one (simulator ground truth), and live success with and
without the NMN's correction. A robot that training never saw is calibrated on its first 25 to
200 grasps alone (learner/calibrate.py) and its shift error is followed; a drifting robot is
followed over its life, with and without recalibrating it on its most recent grasps.
"""

from __future__ import annotations

import hashlib
import math
import shutil
import time
from collections.abc import Callable, Hashable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from fleet.experiments.collection import Job, collect_through_fleet, store_records
from fleet.experiments.live import (
    Chooser,
    depth_chooser,
    model_chooser,
    oracle_chooser,
    random_chooser,
    shifted_chooser,
    untrained_policy,
)
from fleet.experiments.live_pool import Cell, run_cells
from fleet.experiments.stats import fmt, wilson
from fleet.experiments.workers import in_workers
from learner.calibrate import calibrate
from learner.config import ModelConfig
from learner.data import EpisodeRecord
from learner.evaluate import Evaluation, Evaluator, NoiseRecovery
from learner.inference import GraspPlanner
from learner.metrics import Interval, paired_logloss_difference
from learner.networks import RobustGrasp
from learner.score_cache import ScoreCache
from learner.train import TrainConfig, train
from sim_fleet.bias import RobotBias
from sim_fleet.camera import FOV_DEG
from sim_fleet.homes import HomeSpec, make_home

# Metres on the floor per image pixel at the image centre (measured: an offset of 27.2 mm moved
# the executed grasp 7.9 px). A robot's +x is the image's -v (up), its +y the image's -u (left).
M_PER_PX = 0.00343


def offset_px(du: float, dv: float) -> tuple[float, float]:
    """The robot-frame offset (metres) that shifts grasps by (du, dv) pixels at the image centre."""
    return (round(-dv * M_PER_PX, 5), round(-du * M_PER_PX, 5))


# The fleet: what each robot's error is, in words and as a bias. Homes are assigned in turn.
ROBOTS: dict[str, tuple[str, RobotBias]] = {
    "acc-1": ("accurate", RobotBias()),
    "acc-2": ("accurate", RobotBias()),
    "on-grid": (
        "offset of one paper spacing (+8, 0 px), on a paper candidate",
        RobotBias(offset_m=offset_px(8, 0)),
    ),
    "half": (
        "offset of half a spacing (0, +4 px), between paper candidates",
        RobotBias(offset_m=offset_px(0, 4)),
    ),
    "small": ("small offset (-2.5, 0 px)", RobotBias(offset_m=offset_px(-2.5, 0))),
    "large": ("large offset (0, -10 px), beyond one paper spacing", RobotBias(offset_m=offset_px(0, -10))),
    "rotated": ("rotation of its calibration only (8 degrees)", RobotBias(rotation_deg=8.0)),
    "scaled": ("scale of its calibration only (+10%)", RobotBias(scale=0.10)),
    "drifting": (
        "offset drifting with its grasps (from 0, +3.5 px towards +v per 100 grasps)",
        RobotBias(drift_m_per_100_grasps=offset_px(0, 3.5)),
    ),
}
# Never in training: calibrated on its own first grasps. Biased like "on-grid", so that its live
# success after calibration can be set beside an equally biased robot that was in training.
NEWCOMER = (
    "newcomer",
    "new robot, offset like on-grid's (+8, 0 px), never in training",
    RobotBias(offset_m=offset_px(8, 0)),
)
HOMES = ("home-1", "home-2", "home-3")
# Robots take the homes in turn; the newcomer shares on-grid's, so their live figures compare.
HOME_OF = {rid: HOMES[i % len(HOMES)] for i, rid in enumerate(ROBOTS)}
HOME_OF[NEWCOMER[0]] = HOME_OF["on-grid"]
# The robot in training that the newcomer is biased like, in the same home.
TWIN = "on-grid"


def home_options(robot_id: str) -> dict[str, str]:
    """The robot's home as its agent's driver options name it."""
    return {"id": HOME_OF[robot_id], "kind": "home"}


def own_home(robot_id: str, seed: int) -> HomeSpec:
    """The home a robot collected in (what its agent's driver builds from the job's options): its
    live trials are there. A home's seed makes the whole home (camera mount, light, objects), so
    fresh scenes come from the live robot's own seed, not from another home seed."""
    return make_home(HOME_OF[robot_id], seed, kind=home_options(robot_id)["kind"])


# The noise models compared: what `--models` names each, its name in the tables, and its
# ModelConfig settings. The paper's is always trained: the rest are set beside it.
NOISE_MODELS: dict[str, tuple[str, dict[str, int | str | bool]]] = {
    "paper": ("3x3, 8 px (the paper's)", {"grid": 3, "spacing": 8}),
    "5x5": ("5x5, 5 px", {"grid": 5, "spacing": 5}),
    "gaussian": ("Gaussian on 5x5 nodes, 4 px", {"grid": 5, "spacing": 4, "noise": "gaussian"}),
    "drift": ("3x3, 8 px, with a drift term", {"grid": 3, "spacing": 8, "drift": True}),
    "field": ("3x3, 8 px, with a field term", {"grid": 3, "spacing": 8, "pixel_field": True}),
}
PAPER_GRID, DRIFT_MODEL = NOISE_MODELS["paper"][0], NOISE_MODELS["drift"][0]
# The run-time correction's two rules: held-out evidence (the default), and the NMN's confidence.
SUPPORTED = "corrected where held-out evidence supports it"
CONFIDENT = "corrected where P(commanded patch) < 0.5"
# The policies without learning every learned one is set beside (fleet/experiments/live.py).
RANDOM, UNTRAINED, DEPTH, ORACLE = "random policy", "untrained network", "depth heuristic", "oracle"
BASELINES = (RANDOM, UNTRAINED, DEPTH, ORACLE)
BEGIN, END = "<!-- fleet experiment noise: begin -->", "<!-- fleet experiment noise: end -->"


@dataclass(kw_only=True)
class NoiseConfig:
    # Grasps each of the ten robots collects (a fifth held out of training and of calibration).
    episodes_per_robot: int = 360
    # Live grasp trials per policy and robot.
    trials: int = 50
    # Live trials of each cell that sets the calibrated newcomer beside the equally biased robot
    # that was in training (its scenes corrected as calibrated, by the twin's trained parameters and
    # against its true mean shift; the twin on its own); 0: as many as --trials. More narrows that
    # comparison's intervals without running every other cell as often.
    newcomer_trials: int = 0
    # Seed of homes, collection, training and trials.
    seed: int = 0
    # Epochs of the GPN alone.
    stage1_epochs: int = 4
    # Epochs of the GPN and the NMN together.
    stage2_epochs: int = 10
    # Random grasps the oracle tries per scene in saved physics states before executing the best.
    oracle_k: int = 10
    # Comma-separated noise models to set beside the paper's: 5x5 (a finer, wider grid), gaussian
    # (a continuous offset), drift (the paper's grid with a drift term), field (the paper's grid
    # with a per-robot field over the image).
    models: str = "5x5,gaussian,drift"
    # Every model judges grasps by the robots' noisy depth images too, not by RGB alone as the
    # paper's do (ModelConfig.depth); the untrained network beside them gets the same inputs.
    depth: bool = False
    # Every model's patches also say which side of the grasp the camera's nadir lies and how far a
    # point's height moves its floor in the image there (ModelConfig.parallax_channel); needs --depth.
    parallax_channel: bool = False
    # Every model's patches show the image as the floor below each point shows it, centred where the
    # jaws close (ModelConfig.floor_patches); needs --depth.
    floor_patches: bool = False
    # Every Robust-Grasp is trained cross-fitted in at most this many folds of robots: its NMN warms
    # up on scores from GPNs that never saw the scored robot's grasps (TrainConfig.crossfit_folds);
    # 0: the paper's order.
    crossfit_folds: int = 0
    # The newcomer's calibration curve: its first N grasps.
    calibration_sizes: tuple[int, ...] = (25, 50, 100, 200)
    # The drifting robot's life in this many windows, each recalibrated on the one before.
    drift_windows: int = 4
    held_out_share: float = 0.2
    # Folder whose results.md gets (or has replaced) the noise section.
    out: Path = Path("docs")
    # Folder for the experiment's store and logs (wiped first).
    work_dir: Path = Path("fleet-data/noise")
    # Router endpoint of the experiment's coordinator.
    endpoint: str = "tcp/127.0.0.1:7467"
    # Worker processes for the trainings and the live trials (0: one per core this process may use).
    workers: int = 0
    command: str = "fleet experiment noise"

    def __post_init__(self) -> None:
        # Refused before anything is collected, not when the first model is built.
        for wanted, flag in (
            (self.parallax_channel, "--parallax-channel"),
            (self.floor_patches, "--floor-patches"),
        ):
            if wanted and not self.depth:
                raise ValueError(f"{flag} is made from the depth image: add --depth")
        if self.newcomer_trials < 0:
            raise ValueError(f"--newcomer-trials is a count of trials, not {self.newcomer_trials}")
        if self.workers < 0:
            raise ValueError(f"--workers is a count of processes (0: one per core), not {self.workers}")
        TrainConfig(
            crossfit_folds=self.crossfit_folds, stage2_epochs=self.stage2_epochs
        )  # refused as training would

    def patch_inputs(self) -> dict[str, object]:
        """The ModelConfig settings of what every GPN of this experiment sees in a grasp's patch
        (the untrained network beside the learned ones included)."""
        return {
            "depth": self.depth,
            "parallax_channel": self.parallax_channel,
            "floor_patches": self.floor_patches,
            "camera_fov_deg": FOV_DEG if self.parallax_channel or self.floor_patches else None,
        }

    def inputs_in_words(self) -> str:
        """What the models judge, for the report."""
        if not self.depth:
            return "RGB alone, as the paper"
        extra = [
            w
            for on, w in (
                (self.parallax_channel, "the parallax channel"),
                (self.floor_patches, "floor patches"),
            )
            if on
        ]
        return "RGB and the noisy depth image" + (f", with {' and '.join(extra)}" if extra else "")

    def noise_models(self) -> dict[str, dict[str, int | str | bool]]:
        """Table name -> ModelConfig settings of the models to train, the paper's first; an
        unknown name is refused, naming the known ones."""
        keys = ["paper", *(k.strip() for k in self.models.split(",") if k.strip() and k.strip() != "paper")]
        unknown = [k for k in keys if k not in NOISE_MODELS]
        if unknown:
            raise ValueError(
                f"unknown noise model {', '.join(map(repr, unknown))} (known: {', '.join(NOISE_MODELS)})"
            )
        return dict(NOISE_MODELS[k] for k in dict.fromkeys(keys))


@dataclass
class RobotFigures:
    robot: str
    what: str
    recovery: dict[str, NoiseRecovery]  # noise model -> NMN recovery on its held-out grasps
    # noise model -> held-out log-loss minus that of "no error" (below zero: correcting it is supported)
    evidence: dict[str, Interval] = field(default_factory=dict)
    live: dict[str, tuple[int, int]] = field(default_factory=dict)  # policy -> (successes, trials)
    # What a policy without learning reaches on the same scenes: random, untrained, depth, oracle.
    baselines: dict[str, tuple[int, int]] = field(default_factory=dict)


@dataclass(frozen=True)
class BesideTwin:
    """The calibrated newcomer beside the equally biased robot that was in training (the paper's
    grid, corrected where held-out evidence supports it), each live cell (successes, trials)."""

    calibrated: tuple[int, int]  # the newcomer's scenes, its calibrated noise parameters
    as_twin: tuple[int, int]  # the same scenes, corrected by the twin's parameters as trained
    twin: tuple[int, int]  # the twin on its own scenes, in its own home
    # The same scenes, commanded against the newcomer's true mean shift: what an exact calibration
    # of a constant shift would reach with this GPN.
    true_shift: tuple[int, int]
    # The mean shift each set of parameters predicts on the newcomer's held-out grasps (px).
    calibrated_shift_px: tuple[float, float]
    twin_shift_px: tuple[float, float]
    # Whether each robot's held-out evidence supported correcting it: where not, its cells ran
    # uncorrected (the newcomer's calibrated cell; the twin's own and as-twin cells).
    newcomer_corrected: bool = True
    twin_corrected: bool = True


@dataclass
class NoiseResults:
    config: NoiseConfig
    rows: list[RobotFigures]
    robust_vs_patch: Interval  # biased robots' held-out log-loss, Robust minus Patch (paper grid)
    biased_n: int
    # noise model -> the newcomer's curve: (its first N grasps, shift error px, predicted shift)
    calibration: dict[str, list[tuple[int, float, tuple[float, float]]]]
    newcomer_true_px: tuple[float, float]
    # noise model -> per window of the drifting robot's life: window, true shift, error as trained,
    # error recalibrated on the window before
    drift: dict[str, list[tuple[str, tuple[float, float], float, float]]]
    episodes: int
    minutes: float
    beside_twin: BesideTwin | None = None


def _held_out(r: EpisodeRecord, share: float) -> bool:
    """Stable by what the episode is, so the same seed holds out the same grasps."""
    key = f"{r.robot_id}/{r.image_sha256}/{r.u:.3f}/{r.v:.3f}/{r.angle_bin}"
    return int(hashlib.sha256(key.encode()).hexdigest()[:8], 16) < share * 2**32


def collect(config: NoiseConfig, progress: Callable[[str], None]) -> tuple[list[EpisodeRecord], Path]:
    """Every robot's episodes, robot by robot, each robot's in the order it made them: not in the
    order they reached the store (ten agents deliver side by side), which training would follow
    and a rerun of the same seed would not repeat."""
    shutil.rmtree(config.work_dir, ignore_errors=True)
    everyone = {rid: bias for rid, (_, bias) in ROBOTS.items()} | {NEWCOMER[0]: NEWCOMER[2]}
    jobs = [
        Job(
            rid,
            {"home": home_options(rid), "bias": bias.to_table()},
            config.episodes_per_robot,
        )
        for i, (rid, bias) in enumerate(everyone.items())
    ]
    recs, blobs = store_records(
        collect_through_fleet(jobs, config.work_dir, config.endpoint, config.seed, progress)
    )
    return sorted(recs, key=lambda r: (r.robot_id, r.time)), blobs


def run_noise(config: NoiseConfig, progress: Callable[[str], None] = print) -> NoiseResults:
    t0 = time.time()

    def say(msg: str) -> None:
        progress(f"[{(time.time() - t0) / 60:5.1f} min] {msg}")

    say(
        f"collecting {config.episodes_per_robot} grasps for each of {len(ROBOTS) + 1} robots "
        "through the fleet..."
    )
    recs, blobs = collect(config, say)
    # Every model is judged on crops cut once per set of grasps and kind of patch.
    with Evaluator(blobs) as judge:
        train_set = [r for r in recs if r.robot_id != NEWCOMER[0] and not _held_out(r, config.held_out_share)]
        test_set = [r for r in recs if r.robot_id != NEWCOMER[0] and _held_out(r, config.held_out_share)]
        newcomer = sorted((r for r in recs if r.robot_id == NEWCOMER[0]), key=lambda r: r.time)

        def fit(settings: dict[str, int | str | bool], patch_only: bool = False) -> Callable[[], RobustGrasp]:
            def run() -> RobustGrasp:
                config_ = ModelConfig(
                    **settings, robot_ids=sorted({r.robot_id for r in train_set}), **config.patch_inputs()
                )
                tc = TrainConfig(
                    stage1_epochs=config.stage1_epochs,
                    stage2_epochs=config.stage2_epochs,
                    workers=1,
                    seed=config.seed,
                    patch_only=patch_only,
                    crossfit_folds=0 if patch_only else config.crossfit_folds,
                )
                return train(train_set, blobs, config_, tc)[0]

            return run

        settings = config.noise_models()
        say(
            "training "
            + ", ".join(f"Robust-Grasp ({name})" for name in settings)
            + f" and Patch-Grasp on {len(train_set)} episodes, spread over the cores..."
        )
        # Patch-Grasp, the cheapest (no noise network), last.
        *robust, patch = in_workers(
            [fit(s) for s in settings.values()] + [fit({}, patch_only=True)], workers=config.workers or None
        )
        models = dict(zip(settings, robust, strict=True))
        evaluations: dict[str, Evaluation] = {name: judge(m, test_set) for name, m in models.items()}
        paper_grid = PAPER_GRID
        biased = np.array([ROBOTS[r.robot_id][0] != "accurate" for r in test_set])
        patch_eval = judge(patch, test_set, patch_only=True)
        robust_vs_patch = paired_logloss_difference(
            evaluations[paper_grid].probabilities[biased],
            patch_eval.probabilities[biased],
            evaluations[paper_grid].labels[biased],
        )
        rows = [
            RobotFigures(
                rid,
                what,
                {name: e.recovery[rid] for name, e in evaluations.items()},
                {name: e.evidence[rid] for name, e in evaluations.items() if rid in e.evidence},
            )
            for rid, (what, _) in ROBOTS.items()
        ]

        say("calibrating the newcomer on its first grasps...")
        calib_test = [r for r in newcomer if _held_out(r, config.held_out_share)]
        calib_pool = [r for r in newcomer if not _held_out(r, config.held_out_share)]
        sizes = sorted({min(n, len(calib_pool)) for n in config.calibration_sizes})
        calibration: dict[str, list[tuple[int, float, tuple[float, float]]]] = {}
        calibrated: dict[str, RobustGrasp] = {}  # noise model -> calibrated on the newcomer's most grasps
        newcomer_row = RobotFigures(NEWCOMER[0], NEWCOMER[1], {})
        for name, model in models.items():
            calibration[name] = []
            for n in sizes:
                calibrated[name], _ = calibrate(model, NEWCOMER[0], calib_pool[:n], blobs, seed=config.seed)
                rec = judge(calibrated[name], calib_test).recovery[NEWCOMER[0]]
                calibration[name].append((n, rec.shift_error_px, rec.predicted_shift_px))
            after = judge(calibrated[name], calib_test)
            newcomer_row.recovery[name] = after.recovery[NEWCOMER[0]]
            if NEWCOMER[0] in after.evidence:
                newcomer_row.evidence[name] = after.evidence[NEWCOMER[0]]
        rows.append(newcomer_row)
        # What the twin's trained parameters make of the newcomer's grasps, as if it had made them.
        as_twin = [replace(r, robot_id=TWIN) for r in calib_test]
        twin_on_newcomer = judge(models[paper_grid], as_twin).recovery[TWIN].predicted_shift_px

        say("following the drifting robot over its life...")
        drifting = [r for r in recs if r.robot_id == "drifting"]
        drift = {
            name: _follow_drift(models[name], drifting, blobs, judge, config)
            for name in (PAPER_GRID, DRIFT_MODEL)
            if name in models
        }

    say(f"live trials ({config.trials} per cell), with and without the NMN's correction...")
    untrained = untrained_policy(config.seed, sorted(ROBOTS), **config.patch_inputs())
    s = config.seed
    cells: dict[tuple[str, str, str], Cell] = {}  # (robot, baselines or live, policy)
    for row in rows:
        # Made afresh for each cell: a chooser's own random draws start where the cell starts.
        baselines = {
            RANDOM: random_chooser(s),
            UNTRAINED: model_chooser(untrained),
            DEPTH: depth_chooser(s),
            ORACLE: oracle_chooser(s, config.oracle_k),
        }
        for key, choose in baselines.items():
            cells[(row.robot, "baselines", key)] = _live_cell(row.robot, recs, config, config.trials, choose)
        for name, model in models.items():
            if row.robot == NEWCOMER[0]:
                model = calibrated[name]
            supported = {row.robot} if name in row.evidence and row.evidence[name].hi < 0 else set()
            policies = {name: (None, False), f"{name}, {SUPPORTED}": (supported, True)}
            if name == paper_grid:  # the rule before evidence: the NMN's own confidence
                policies[f"{name}, {CONFIDENT}"] = (None, True)
            # The model's policies meet the same scenes, in one worker: each scene judged once.
            scores = ScoreCache(model, size=config.trials)
            for key, (correct_robots, correct) in policies.items():
                policy = GraspPlanner(model, seed=config.seed, correct_robots=correct_robots, scores=scores)
                cells[(row.robot, "live", key)] = _live_cell(
                    row.robot,
                    recs,
                    config,
                    config.trials,
                    model_chooser(policy, correct=correct),
                    (name, row.robot),
                )
    twin_cells = _beside_twin_cells(rows, models[paper_grid], calibrated[paper_grid], recs, config)
    say(
        f"  live: {len(rows)} robots; the newcomer beside {TWIN} at "
        f"{config.newcomer_trials or config.trials} trials a cell"
    )
    beside = {("beside twin", k): c for k, c in twin_cells.items()}
    outcome = run_cells(cells | beside, workers=config.workers or None, progress=say)
    for row in rows:
        for robot, table, key in cells:
            if robot == row.robot:
                (row.baselines if table == "baselines" else row.live)[key] = outcome[(robot, table, key)]
    beside_twin = _beside_twin(
        rows, {k: outcome[("beside twin", k)] for k in twin_cells}, config, twin_on_newcomer
    )
    return NoiseResults(
        config,
        rows,
        robust_vs_patch,
        int(biased.sum()),
        calibration,
        newcomer_row.recovery[paper_grid].true_shift_px,
        drift,
        len(recs),
        (time.time() - t0) / 60,
        beside_twin,
    )


def _live_cell(
    robot: str,
    recs: list[EpisodeRecord],
    config: NoiseConfig,
    trials: int,
    choose: Chooser,
    group: Hashable = None,
) -> Cell:
    """`robot` in its own home for `trials` fresh scenes, choosing with `choose`."""
    bias = NEWCOMER[2] if robot == NEWCOMER[0] else ROBOTS[robot][1]
    # Live trials go on from where the robot's collection left it: a drifting robot is as far gone
    # as after its last grasp, and its clock says so to a model with a drift term.
    mine = [r for r in recs if r.robot_id == robot]
    return Cell(
        choose,
        robot,
        bias,
        trials,
        [own_home(robot, config.seed)],
        config.seed + 1,  # other scenes than its collection's, in the same home
        group=group,
        life=(max(r.time for r in mine), len(mine)),
    )


def _supported(row: RobotFigures) -> set[str]:
    """The row's robot where its held-out evidence supports correcting it by the paper's grid."""
    e = row.evidence.get(PAPER_GRID)
    return {row.robot} if e is not None and e.hi < 0 else set()


def _beside_twin_cells(
    rows: list[RobotFigures],
    trained: RobustGrasp,
    calibrated: RobustGrasp,
    recs: list[EpisodeRecord],
    config: NoiseConfig,
) -> dict[str, Cell]:
    """The newcomer's comparison cells (paper grid, corrected where evidence supports it) that the
    live table does not hold: the calibrated newcomer and the twin on its own scenes where
    `newcomer_trials` differs from the table's trials; the as-twin and true-shift cells always."""
    twin = next(r for r in rows if r.robot == TWIN)
    newcomer_row = next(r for r in rows if r.robot == NEWCOMER[0])
    n = config.newcomer_trials or config.trials
    cells: dict[str, Cell] = {}
    if n != config.trials:
        calibrated_policy = GraspPlanner(
            calibrated, seed=config.seed, correct_robots=_supported(newcomer_row)
        )
        twin_policy = GraspPlanner(trained, seed=config.seed, correct_robots=_supported(twin))
        cells["calibrated"] = _live_cell(
            NEWCOMER[0], recs, config, n, model_chooser(calibrated_policy, correct=True)
        )
        cells["twin"] = _live_cell(TWIN, recs, config, n, model_chooser(twin_policy, correct=True))
    # Both cells run the trained model, so one cache serves them (one worker runs them); its GPN
    # is the calibrated model's too, so every newcomer cell commands against the same pick of grasp.
    scores = ScoreCache(trained, size=n)
    as_trained = GraspPlanner(trained, seed=config.seed, correct_robots=_supported(twin), scores=scores)
    true = newcomer_row.recovery[PAPER_GRID].true_shift_px
    exact = GraspPlanner(trained, seed=config.seed, scores=scores)
    cells["as_twin"] = _live_cell(
        NEWCOMER[0], recs, config, n, model_chooser(as_trained, correct=True, as_robot=TWIN), "twin's model"
    )
    cells["true_shift"] = _live_cell(
        NEWCOMER[0], recs, config, n, shifted_chooser(exact, true), "twin's model"
    )
    return cells


def _beside_twin(
    rows: list[RobotFigures],
    outcome: dict[str, tuple[int, int]],
    config: NoiseConfig,
    twin_on_newcomer: tuple[float, float],
) -> BesideTwin:
    """The newcomer beside its twin from the cells of `_beside_twin_cells` (`outcome`) and, where
    those did not run them, the live table's cells of the same length."""
    key = f"{PAPER_GRID}, {SUPPORTED}"
    twin = next(r for r in rows if r.robot == TWIN)
    newcomer_row = next(r for r in rows if r.robot == NEWCOMER[0])
    mine = outcome.get("calibrated", newcomer_row.live[key])
    theirs = outcome.get("twin", twin.live[key])
    return BesideTwin(
        mine,
        outcome["as_twin"],
        theirs,
        outcome["true_shift"],
        newcomer_row.recovery[PAPER_GRID].predicted_shift_px,
        twin_on_newcomer,
        newcomer_corrected=bool(_supported(newcomer_row)),
        twin_corrected=bool(_supported(twin)),
    )


def _follow_drift(
    model: RobustGrasp, episodes: list[EpisodeRecord], blobs: Path, judge: Evaluator, config: NoiseConfig
) -> list[tuple[str, tuple[float, float], float, float]]:
    """Per window of the robot's life: its true mean shift, the error of the model as trained, and
    that of the model recalibrated on the window before (the recent-window update)."""
    episodes = sorted(episodes, key=lambda r: r.time)
    size = math.ceil(len(episodes) / config.drift_windows)
    windows = [episodes[i : i + size] for i in range(0, len(episodes), size)]
    out = []
    for i, window in enumerate(windows):
        fixed = judge(model, window).recovery["drifting"]
        if i == 0:
            recent = fixed
        else:
            updated, _ = calibrate(model, "drifting", windows[i - 1], blobs, seed=config.seed)
            recent = judge(updated, window).recovery["drifting"]
        label = f"grasps {i * size + 1}-{i * size + len(window)}"
        out.append((label, fixed.true_shift_px, fixed.shift_error_px, recent.shift_error_px))
    return out


def write_section(path: Path, r: NoiseResults) -> None:
    """Write (or replace) the noise section of docs/results.md, leaving the rest of the page."""
    text = path.read_text() if path.exists() else ""
    if BEGIN in text:
        text = text[: text.index(BEGIN)].rstrip() + text[text.index(END) + len(END) :]
    path.write_text(text.rstrip() + "\n\n" + "\n".join(section(r)) + "\n")


def section(r: NoiseResults) -> list[str]:
    c = r.config
    grids = list(r.calibration)  # the noise models trained, the paper's first
    lines = [
        BEGIN,
        "## Beyond the paper's noise model: small, large, rotated, scaled, drifting and new robots",
        "",
        f"Generated by `{c.command}` (seed {c.seed}; {r.episodes:,} episodes, "
        f"{c.episodes_per_robot} per robot, a fifth held out; {c.stage1_epochs} + {c.stage2_epochs} "
        f"epochs; {c.trials} live trials per cell{_newcomer_trials(c)}; "
        f"models judge {c.inputs_in_words()}) "
        f"in {r.minutes:.1f} minutes on this machine. "
        f"Shifts are in image pixels (about {1000 * M_PER_PX:.1f} mm on the floor per pixel at the "
        "image centre); the true shift is the mean of where each held-out grasp really went minus "
        "where it was commanded (simulator ground truth), the predicted one the mean of the NMN's "
        "expected offset on the same grasps. Live trials are fresh scenes of the robot's own home.",
        "",
        "### Predicted against true mean shift, per robot and noise model",
        "",
        "The evidence column is what decides run-time correction: the robot's held-out log-loss under "
        "Robust-Grasp minus that of the same GPN taking the robot's error as none, with its 95% bootstrap "
        "interval; only a robot whose interval lies below zero is corrected (learner/inference.py). "
        "A model with a drift term is judged on each robot's newest half of those grasps (the robot as "
        "a correction finds it).",
        "",
        "| robot | its error | true shift (px) | "
        + " | ".join(f"{g}: predicted, error | {g}: evidence [95%]" for g in grids)
        + " |",
        "| --- | --- | --- | " + " | ".join("--- | ---" for _ in grids) + " |",
    ]
    for row in r.rows:
        first = next(iter(row.recovery.values()))
        cells = []
        for g in grids:
            rec, e = row.recovery.get(g), row.evidence.get(g)
            cells.append(
                "-" if rec is None else f"{_px(rec.predicted_shift_px)}; {rec.shift_error_px:.1f} px"
            )
            cells.append("-" if e is None else f"{e.value:+.3f} [{e.lo:+.3f}, {e.hi:+.3f}]")
        lines.append(f"| {row.robot} | {row.what} | {_px(first.true_shift_px)} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "(The newcomer's row is after calibration on its first "
        f"{next(iter(r.calibration.values()))[-1][0]} grasps.)",
        "",
        "### Live success with and without the NMN's correction [95% Wilson interval]",
        "",
    ]
    policies = list(dict.fromkeys(k for row in r.rows for k in row.live))
    lines += [
        "Beside each robot's learned policies, on the same scenes: the random policy (the "
        "data-collection policy), the same inference pipeline with an untrained network, the depth "
        f"heuristic and the simulator's oracle (the best of {c.oracle_k} random grasps tried in saved "
        "physics states): what the learning adds is the distance to the untrained network, and the "
        "oracle is the ceiling.",
        "",
        "| robot | " + " | ".join([*BASELINES, *policies]) + " |",
        "| --- | " + " | ".join("---" for _ in [*BASELINES, *policies]) + " |",
    ]
    for row in r.rows:
        figures = row.baselines | row.live
        lines.append(
            f"| {row.robot} | "
            + " | ".join(fmt(*figures[p]) if p in figures else "-" for p in [*BASELINES, *policies])
            + " |"
        )
    lines += ["", _harm(r), ""]
    lines += [
        "### A new robot calibrated on its own first grasps (the rest of the model frozen)",
        "",
        f"True mean shift of the newcomer: {r.newcomer_true_px[0]:+.1f}, {r.newcomer_true_px[1]:+.1f} px "
        "(on its held-out grasps). Target: within 1.5 px after 200 grasps.",
        "",
        "| its grasps used | "
        + " | ".join(f"{g}: predicted shift (px), error" for g in r.calibration)
        + " |",
        "| --- | " + " | ".join("---" for _ in r.calibration) + " |",
    ]
    curves = list(r.calibration.values())
    for i, (n, _, _) in enumerate(curves[0]):
        lines.append(
            f"| {n} | " + " | ".join(f"{_px(curve[i][2])}; {curve[i][1]:.1f} px" for curve in curves) + " |"
        )
    lines += ["", _newcomer_live(r), ""]
    lines += [
        "### A drifting robot over its life",
        "",
        "The paper's model holds one distribution for the robot, fitted to its whole life; the one "
        "with a drift term (ModelConfig.drift) lets the robot's distribution change with the grasp's "
        "time. The recent-window update recalibrates the robot alone on the window before (what "
        "`fleet robots calibrate` does on its latest grasps). Live, the robot is as far gone as "
        "after its last grasp (the table of live success above).",
        "",
        "| window | true shift (px) | "
        + " | ".join(
            f"{name}: as trained (px) | {name}: recalibrated on the window before (px)" for name in r.drift
        )
        + " |",
        "| --- | --- | " + " | ".join("--- | ---" for _ in r.drift) + " |",
    ]
    windows = next(iter(r.drift.values()))
    for i, (label, true, _, _) in enumerate(windows):
        cells = " | ".join(f"{rows[i][2]:.1f} | {rows[i][3]:.1f}" for rows in r.drift.values())
        lines.append(f"| {label} | {true[0]:+.1f}, {true[1]:+.1f} | {cells} |")
    d = r.robust_vs_patch
    lines += [
        "",
        "### Robust-Grasp against Patch-Grasp on the biased robots' held-out grasps (paper grid)",
        "",
        f"Log-loss of Robust-Grasp minus Patch-Grasp's on {r.biased_n} held-out grasps of the biased robots: "
        f"{d.value:+.4f} [{d.lo:+.4f}, {d.hi:+.4f}] "
        f"({'Robust-Grasp better, interval clear of zero' if d.hi < 0 else 'not shown better'}).",
        END,
    ]
    return lines


def _newcomer_trials(c: NoiseConfig) -> str:
    return f", the newcomer beside {TWIN} {c.newcomer_trials}" if c.newcomer_trials else ""


def _newcomer_live(r: NoiseResults) -> str:
    """The calibrated newcomer live beside its twin that was in training: on the twin's own scenes
    (the robots' scenes differ), and on the newcomer's scenes corrected by the twin's parameters."""
    b = r.beside_twin
    if b is None:
        return ""
    s, n = b.calibrated

    def within(other: tuple[int, int]) -> str:
        lo, hi = wilson(*other)
        return "within its interval" if n and lo <= s / n <= hi else "outside its interval"

    unsupported = " (uncorrected: its held-out evidence does not support correcting it)"
    return (
        f"Live with correction ({PAPER_GRID}, {SUPPORTED}): the calibrated newcomer {fmt(s, n)}"
        f"{'' if b.newcomer_corrected else unsupported}; the equally biased {TWIN} robot that was "
        f"in training {fmt(*b.twin)} on its own scenes{'' if b.twin_corrected else unsupported} "
        f"({within(b.twin)}); on the newcomer's scenes, corrected by {TWIN}'s noise parameters as "
        f"trained, {fmt(*b.as_twin)}{'' if b.twin_corrected else unsupported} ({within(b.as_twin)}); "
        "on them, commanded against the "
        f"newcomer's true mean shift (simulator ground truth), {fmt(*b.true_shift)} "
        f"({within(b.true_shift)}). On the newcomer's held-out grasps its "
        f"calibrated parameters predict a mean shift of {_px(b.calibrated_shift_px)} px, {TWIN}'s "
        f"as trained {_px(b.twin_shift_px)} px (true {_px(r.newcomer_true_px)})."
    )


def _harm(r: NoiseResults) -> str:
    """Do no harm: which robots' live success fell with correction beyond its interval."""
    harmed = []
    for row in r.rows:
        for key, (s, n) in row.live.items():
            for rule in (SUPPORTED, CONFIDENT):
                if key.endswith(f", {rule}"):
                    lo_base, _ = wilson(*row.live[key.removesuffix(f", {rule}")])
                    if n and s / n < lo_base:
                        harmed.append(f"{row.robot} ({key})")
    if harmed:
        return (
            "Correction made these robots worse, below the interval of their uncorrected success: "
            + "; ".join(harmed)
            + "."
        )
    return "No robot's live success fell with correction below the interval of its uncorrected success."


def _px(xy: tuple[float, float]) -> str:
    return f"{xy[0]:+.1f}, {xy[1]:+.1f}"
