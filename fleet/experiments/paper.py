"""`fleet experiment paper`: the paper's tables in the simulated fleet, through the real system.

Datasets are collected by simulated robots through agents, the coordinator and its store, with
the random policy, as in the paper: Lab (one plain lab home, accurate robots) and Home (several
homes, robots most of them biased), of equal size; held-out episodes of both (a stable share by
what the episode is) and from two unseen homes of novel objects. Patch-Grasp and Robust-Grasp are
trained on each and judged by what a constant cannot pass (ROC-AUC, log-loss beside the base
rate's, calibration; table 1), then run live on robots in unseen homes with novel objects
(tables 2 and 3) beside the random policy, the same pipeline with an untrained network, a depth
heuristic and the simulator's oracle. Diagnosis experiments ask whether the simulator is
learnable at all (a GPN trained on the true executed patch) and how learning grows with data and
with homes. Every figure comes with its count and a 95% interval.
"""

from __future__ import annotations

import dataclasses
import hashlib
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import torch

from fleet.experiments.collection import Job, collect_through_fleet, store_records, stored
from fleet.experiments.figures import draw_fields, draw_reliability
from fleet.experiments.live import (
    Chooser,
    depth_chooser,
    model_chooser,
    oracle_chooser,
    random_chooser,
    untrained_policy,
)
from fleet.experiments.live_pool import Cell, run_cells
from fleet.experiments.report import Results, write_report
from fleet.experiments.workers import cores, in_workers
from learner.calibrate import calibrate
from learner.config import ModelConfig
from learner.data import EpisodeRecord
from learner.evaluate import Evaluator
from learner.inference import GraspPlanner
from learner.networks import RobustGrasp
from learner.score_cache import ScoreCache
from learner.train import TrainConfig, train
from learner.weights import save
from sim_fleet.bias import RobotBias
from sim_fleet.camera import FOV_DEG
from sim_fleet.config import FleetConfig, make_fleet
from sim_fleet.homes import make_home

SCALES: dict[str, dict] = {
    # Minutes on two cores: what CI and a first look can afford.
    "small": dict(
        episodes=1200,
        trials=100,
        curve_sizes=(300, 600, 1200),
        home_counts=(1, 3),
        home_robots=4,
        homes=3,
        accurate_robots=1,
        lab_robots=1,
    ),
    # The paper's fleet (six homes, two accurate robots) at a fifth of its data: 22 minutes here
    # with depth, so that several seeds fit in a session (`--seeds 0,1,2`).
    "medium": dict(
        episodes=6000,
        trials=100,
        stage2_epochs=10,
        curve_sizes=(1500, 6000),
        home_counts=(1, 4),
        home_robots=6,
        homes=6,
        accurate_robots=2,
        lab_robots=2,
        model_curve=False,
    ),
    # The paper's dataset size (about 28,000 grasps each side): 153 minutes here with depth, before
    # the trainings and live trials ran on both cores (docs/learning.md, section 24).
    # Robust-Grasp's own curve over data is left out at this scale for time (the GPN's is there).
    "paper": dict(
        episodes=28000,
        trials=100,
        stage2_epochs=8,
        curve_sizes=(1000, 4000, 16000, 28000),
        home_counts=(1, 2, 4, 6),
        home_robots=6,
        homes=6,
        accurate_robots=2,
        lab_robots=3,
        model_curve=False,
    ),
}


@dataclass(kw_only=True)
class PaperConfig:
    scale: str = "small"
    # Episodes per training dataset (Lab and Home alike); held-out episodes come on top.
    episodes: int = 1200
    # Live grasp trials per policy and robot.
    trials: int = 100
    seed: int = 0
    stage1_epochs: int = 5
    stage2_epochs: int = 15
    # Training-set sizes of the learning curves (episodes).
    curve_sizes: tuple[int, ...] = (300, 600, 1200)
    # Numbers of training homes of the generalisation curve (same episode count for each).
    home_counts: tuple[int, ...] = (1, 3)
    # Also train Patch-Grasp and Robust-Grasp at each curve size on the noisy patches.
    model_curve: bool = True
    # Every model judges grasps by the depth image too, not by RGB alone as the paper's do
    # (ModelConfig.depth); the untrained network beside them gets the same inputs.
    depth: bool = False
    # What a depth model's channel is measured from (ModelConfig.depth_reference).
    depth_reference: str = "point"
    # Robust-Grasp's noise network gives each robot a field over the image too (ModelConfig.pixel_field),
    # not only the paper's constant per-robot term.
    nmn_field: bool = False
    # Robust-Grasp's noise model (ModelConfig.grid, spacing, noise): the paper's 3x3 grid 8 px
    # apart by default; a 5x5 grid 4 px apart expresses errors between the paper's candidates, and
    # a Gaussian offset a mean anywhere among them. Patch-Grasp has no noise model to change.
    grid: int = 3
    spacing: int = 8
    noise: str = "grid"
    # Every GPN's patches have the view channel too (ModelConfig.view_channel): which way the
    # image's v axis runs in the turned patch. The untrained network gets it as well.
    view_channel: bool = False
    # Every GPN's patches have the parallax channel too (ModelConfig.parallax_channel; it needs
    # `depth`): which side of the grasp the camera's nadir lies and how far a point's height moves
    # its floor in the image there, from each depth image's floor and the simulator's field of view.
    parallax_channel: bool = False
    # Every GPN's patches show the image as the floor below each point shows it, centred where the
    # jaws close (ModelConfig.floor_patches; it needs `depth`), so that they show what a grasp meets.
    floor_patches: bool = False
    # Robust-Grasp's NMN warms up on scores from GPNs that did not see the scored robot's grasps,
    # in this many folds of robots, before its GPN's stage 1 (TrainConfig.crossfit_folds; 0: the
    # paper's order).
    crossfit_folds: int = 0
    # Rounds of those folds' GPNs, each after the first trained on the patches the NMN warmed up on
    # the round before names (TrainConfig.crossfit_rounds).
    crossfit_rounds: int = 1
    # Reuse the store a previous run collected in `work_dir` (same scale and seed) instead of
    # collecting; where there is none, collect.
    reuse_store: bool = False
    # The Home fleet: robots (the first `accurate_robots` calibrated, the rest biased) in homes.
    home_robots: int = 4
    homes: int = 3
    accurate_robots: int = 1
    # Accurate robots sharing the lab (more than one only to spread the collection over cores).
    lab_robots: int = 1
    # Random grasps the oracle tries per scene in saved physics states before executing the best.
    oracle_k: int = 10
    # A robot new to the model is calibrated on its first this many grasps (the coordinator's
    # --calibrate-after) before its other grasps are judged (table 1e); at most half of its grasps.
    calibrate_after: int = 200
    # Worker processes for the trainings and the live trials (0: one per core this process may use).
    # The figures do not depend on it: every job computes on one thread wherever it runs.
    workers: int = 0
    out: Path = Path("docs")
    work_dir: Path = Path("fleet-data/experiment")
    endpoint: str = "tcp/127.0.0.1:7457"
    command: str = "fleet experiment paper"
    held_out_share: float = 0.2
    unseen_episodes: int = 0  # 0: a quarter of `episodes`
    notes: list[str] = field(default_factory=list)

    @classmethod
    def at_scale(cls, scale: str, **overrides: object) -> PaperConfig:
        if scale not in SCALES:
            raise ValueError(f"scale must be one of {sorted(SCALES)}, not {scale!r}")
        return cls(scale=scale, **(SCALES[scale] | {k: v for k, v in overrides.items() if v is not None}))


def patch_inputs(config: PaperConfig) -> dict[str, object]:
    """The ModelConfig settings of what every GPN of this experiment sees in a grasp's patch."""
    return {
        "depth": config.depth,
        "depth_reference": config.depth_reference,
        "view_channel": config.view_channel,
        "parallax_channel": config.parallax_channel,
        "floor_patches": config.floor_patches,
        "camera_fov_deg": FOV_DEG if config.parallax_channel or config.floor_patches else None,
    }


def noise_settings(config: PaperConfig) -> dict[str, object]:
    """The ModelConfig settings of Robust-Grasp's noise model in this experiment."""
    return {
        "pixel_field": config.nmn_field,
        "grid": config.grid,
        "spacing": config.spacing,
        "noise": config.noise,
    }


def training_of(config: PaperConfig, *, patch_only: bool) -> TrainConfig:
    """How every model of this experiment is trained: the scale's epochs, the experiment's seed."""
    return TrainConfig(
        stage1_epochs=config.stage1_epochs,
        stage2_epochs=config.stage2_epochs,
        workers=1,
        seed=config.seed,
        patch_only=patch_only,
        crossfit_folds=0 if patch_only else config.crossfit_folds,
        crossfit_rounds=1 if patch_only else config.crossfit_rounds,
    )


def _held_out(r: EpisodeRecord, share: float) -> bool:
    """A stable share of episodes by what they are (robot, image, grasp), not by their random ids,
    so that the same seed holds out the same episodes."""
    key = f"{r.robot_id}/{r.image_sha256}/{r.u:.3f}/{r.v:.3f}/{r.angle_bin}"
    return int(hashlib.sha256(key.encode()).hexdigest()[:8], 16) < share * 2**32


def _first(rs: list[EpisodeRecord], n: int) -> list[EpisodeRecord]:
    """The first n episodes taken robot by robot in turn, each robot's in its own order: the same
    selection whatever order the robots' episodes reached the store in."""
    per_robot: dict[str, list[EpisodeRecord]] = {}
    for r in sorted(rs, key=lambda r: (r.robot_id, r.time)):
        per_robot.setdefault(r.robot_id, []).append(r)
    out: list[EpisodeRecord] = []
    queues = [iter(v) for _, v in sorted(per_robot.items())]
    while len(out) < n and queues:
        for q in list(queues):
            r = next(q, None)
            if r is None:
                queues.remove(q)
            elif len(out) < n:
                out.append(r)
    return out


def unseen_robots(home_fleet: FleetConfig) -> dict[str, RobotBias]:
    """The robots of the two unseen homes, one per home: one accurate, one with the last Home
    robot's bias. Neither is known to a model trained on Lab or Home."""
    return {"u1": RobotBias(), "u2": home_fleet.robots[-1].bias}


def executed(rs: list[EpisodeRecord]) -> list[EpisodeRecord]:
    """The episodes with their patches cut where they were really executed (simulator ground
    truth): moved by the execution error from where the commanded grasp's patches are centred."""
    return [
        dataclasses.replace(r, patch_du=r.executed_u - r.u, patch_dv=r.executed_v - r.v)
        for r in rs
        if r.executed_u is not None
    ]


def collect(config: PaperConfig, progress: Callable[[str], None]) -> tuple[list[EpisodeRecord], Path]:
    """Run the fleets for the datasets through agents and a coordinator; return the store's records."""
    data = config.work_dir / "store"
    if config.reuse_store:
        if (data / "fleet.db").exists():
            progress(f"  reusing the {stored(data):,} episodes stored in {data}")
            return store_records(data)
        progress(f"  no store at {data} to reuse: collecting")
    shutil.rmtree(config.work_dir, ignore_errors=True)
    home_fleet = make_fleet(
        config.home_robots, config.homes, config.seed, accurate=config.accurate_robots, clock_speed=60.0
    )
    total = int(config.episodes / (1 - config.held_out_share)) + 1
    unseen = config.unseen_episodes or max(config.episodes // 4, 8)
    jobs = [
        Job(f"lab-{i + 1}", {"home": {"id": "lab", "kind": "lab"}}, total // config.lab_robots + 1)
        for i in range(config.lab_robots)
    ]
    per_robot = total // len(home_fleet.robots) + 1
    for r in home_fleet.robots:
        jobs.append(Job(r.id, home_fleet.to_options(r.id), per_robot))
    for i, (rid, bias) in enumerate(unseen_robots(home_fleet).items()):
        options = {
            "home": {"id": f"unseen-{i + 1}", "kind": "home", "novel_objects": True},
            "bias": bias.to_table(),
        }
        jobs.append(Job(rid, options, unseen // 2 + 1))
    return store_records(collect_through_fleet(jobs, config.work_dir, config.endpoint, config.seed, progress))


def fit_models(
    jobs: dict[str, tuple[list[EpisodeRecord], bool]],
    blobs: Path,
    config: PaperConfig,
    timings: dict[str, float],
    say: Callable[[str], None],
) -> dict[str, RobustGrasp]:
    """Each named model trained on its episodes (Patch-Grasp where the flag says so), the trainings
    spread over the cores (fleet/experiments/workers.py), the costliest first (Robust-Grasp's stage
    2 scores 9 patches a grasp); each one's seconds go into `timings`."""
    names = sorted(jobs, key=lambda k: (not jobs[k][1], len(jobs[k][0])), reverse=True)
    say(
        f"training {len(names)} models in {min(config.workers or cores(), len(names))} processes: "
        + "; ".join(f"{k} on {len(jobs[k][0])} episodes" for k in names)
    )

    def job(data: list[EpisodeRecord], patch_only: bool) -> Callable[[], tuple[RobustGrasp, float]]:
        def run() -> tuple[RobustGrasp, float]:
            t = time.time()
            model = train(
                data,
                blobs,
                ModelConfig(
                    robot_ids=sorted({r.robot_id for r in data}),
                    **patch_inputs(config),
                    **({} if patch_only else noise_settings(config)),  # Patch-Grasp has no NMN to change
                ),
                training_of(config, patch_only=patch_only),
            )[0]
            return model, time.time() - t

        return run

    def done(i: int, result: tuple[RobustGrasp, float]) -> None:
        timings[f"train {names[i]}"] = result[1]
        say(f"  trained {names[i]} in {result[1] / 60:.1f} min")

    trained = in_workers([job(*jobs[k]) for k in names], workers=config.workers or None, done=done)
    return {k: model for k, (model, _) in zip(names, trained, strict=True)}


def keep_models(models: dict[str, RobustGrasp], data: dict[str, list[EpisodeRecord]], folder: Path) -> Path:
    """Each trained model as a weight file and manifest in `folder`, named for it ("Robust-Grasp /
    Home": robust-grasp-home.json), with what it was trained on: so that a model the report judged
    can be judged again (`fleet eval`) or taken apart without training it again."""
    for name, model in models.items():
        version = name.lower().replace(" / ", "-").replace(" ", "-")
        train_set = data[name]
        save(
            model,
            folder,
            version,
            kind="patch-grasp" if name.startswith("Patch-Grasp") else "robust-grasp",
            dataset={
                "episodes": len(train_set),
                "homes": sorted({r.home_id for r in train_set}),
                "robots": sorted({r.robot_id for r in train_set}),
                "success_rate": _rate(train_set),
            },
        )
    return folder


def run_paper(config: PaperConfig, progress: Callable[[str], None] = print) -> Path:
    """Run the experiment and write docs/results.md (in `config.out`) with its figures."""
    res = paper_results(config, progress)
    path = config.out / "results.md"
    write_report(path, res)
    progress(f"wrote {path}, {res.fields_png.name} and {res.reliability_png.name}")
    return path


def paper_results(config: PaperConfig, progress: Callable[[str], None] = print) -> Results:
    """Collect, train, evaluate and run the live trials of one seed; the figures, not yet written."""
    t0 = time.time()

    def say(msg: str) -> None:
        progress(f"[{(time.time() - t0) / 60:5.1f} min] {msg}")

    say(f"collecting the Lab, Home and unseen-home datasets through the fleet ({config.scale} scale)...")
    recs, blobs = collect(config, say)
    # Every model is judged on crops cut once per held-out set and kind of patch.
    with Evaluator(blobs) as judge:
        res = Results(config=config)
        res.timings["collection"] = time.time() - t0
        lab = [r for r in recs if r.home_id == "lab"]
        home = [r for r in recs if r.home_id.startswith("home-")]
        unseen = [r for r in recs if r.home_id.startswith("unseen-")]
        lab_train, lab_test = (
            [r for r in lab if not _held_out(r, config.held_out_share)],
            [r for r in lab if _held_out(r, config.held_out_share)],
        )
        home_train, home_test = (
            [r for r in home if not _held_out(r, config.held_out_share)],
            [r for r in home if _held_out(r, config.held_out_share)],
        )
        # Equal sizes, as in the paper, unless one side's collection fell short (a stopped run reused
        # with --reuse-store): then each side takes what it has, and the report says so.
        n = min(len(home_train), config.episodes)
        lab_train, home_train = _first(lab_train, min(len(lab_train), n)), _first(home_train, n)
        res.n, res.n_lab = n, len(lab_train)
        res.tests = {"Lab": lab_test, "Home": home_test, "Unseen homes, novel objects": unseen}
        res.success_rates = {
            "Lab": _rate(lab_train),
            "Home": _rate(home_train),
            "Unseen homes, novel objects": _rate(unseen),
        }
        fleet = make_fleet(config.home_robots, config.homes, config.seed, accurate=config.accurate_robots)
        res.biases = {r.id: r.bias for r in fleet.robots}

        main = {
            "Patch-Grasp / Lab": (lab_train, True),
            "Robust-Grasp / Lab": (lab_train, False),
            "Patch-Grasp / Home": (home_train, True),
            "Robust-Grasp / Home": (home_train, False),
        }
        t = time.time()
        trained = fit_models(main, blobs, config, res.timings, say)
        res.timings["training"] = time.time() - t
        models: dict[str, RobustGrasp] = {name: trained[name] for name in main}
        kept = keep_models(models, {k: data for k, (data, _) in main.items()}, config.work_dir / "models")
        say(f"  the four models are in {kept} (`fleet eval` takes --data-dir {config.work_dir / 'store'})")
        torch.manual_seed(config.seed)
        models["Untrained network"] = RobustGrasp(
            ModelConfig(
                robot_ids=sorted({r.robot_id for r in home_train}),
                **patch_inputs(config),
                **noise_settings(config),
            )
        )
        say("evaluating on the held-out sets...")
        t = time.time()
        for name, model in models.items():
            for test_name, test in res.tests.items():
                res.table1[(name, test_name)] = judge(model, test, patch_only=name.startswith("Patch"))
        exec_train, exec_unseen, exec_home = executed(home_train), executed(unseen), executed(home_test)
        # The unseen homes' robots are unknown to every NMN, and one of them is biased: its commanded
        # patch is not where it grasped. Each GPN alone on the executed patches says what it learnt
        # from the camera, apart from what no model can know about a robot it never saw.
        res.unseen_robots = unseen_robots(fleet)
        for name, model in models.items():
            res.gpn_executed[name] = judge(model, exec_unseen, patch_only=True)
        say("calibrating the unseen robots on their first grasps...")
        _calibrated_unseen(res, models, unseen, blobs, judge, config)

        # The held-out share is by hash, so a dataset can fall a little short of `episodes`: its
        # largest curve point is then all there is.
        sizes = sorted({min(k, n) for k in config.curve_sizes})
        learnability = {k: f"GPN on executed patches ({k})" for k in sizes if k <= len(exec_train)}
        jobs = {name: (exec_train[:k], True) for k, name in learnability.items()}
        for k in sizes if config.model_curve else []:
            for kind in ("Patch-Grasp", "Robust-Grasp") if k != n else ():
                jobs[f"{kind} / Home ({k})"] = (home_train[:k], kind == "Patch-Grasp")
        homes_sorted = sorted({r.home_id for r in home_train})
        per_count = (
            min(len([r for r in exec_train if r.home_id == h]) for h in homes_sorted) if homes_sorted else 0
        )
        by_homes = {
            h: f"GPN on executed patches, {h} home(s)"
            for h in config.home_counts
            if h <= len(homes_sorted) and per_count
        }
        for h, name in by_homes.items():
            jobs[name] = (_first([r for r in exec_train if r.home_id in homes_sorted[:h]], per_count), True)
        res.timings["judging"] = time.time() - t
        say("learnability (a GPN trained on the true executed patch) and learning curves...")
        t = time.time()
        curve_models = fit_models(jobs, blobs, config, res.timings, say)
        for k, name in learnability.items():
            res.learnability[k] = (
                judge(curve_models[name], exec_home, patch_only=True),
                judge(curve_models[name], exec_unseen, patch_only=True),
            )
        for k in sizes if config.model_curve else []:
            res.size_curve[k] = {
                kind: judge(
                    models[f"{kind} / Home"] if k == n else curve_models[f"{kind} / Home ({k})"],
                    unseen,
                    patch_only=kind == "Patch-Grasp",
                )
                for kind in ("Patch-Grasp", "Robust-Grasp")
            }
        for h, name in by_homes.items():
            subset = jobs[name][0]
            res.home_curve[h] = (
                len({r.robot_id for r in subset}),
                len(subset),
                judge(curve_models[name], exec_unseen, patch_only=True),
            )

        res.timings["curves"] = time.time() - t
    say("live grasps in unseen homes with novel objects...")
    t = time.time()
    live_homes = [make_home(f"eval-{i}", config.seed + 100, novel_objects=True) for i in range(3)]
    biased = next(r for r in fleet.robots if not r.bias.accurate)

    # Each model's policies meet the same scenes (with and without correction): judged once.
    scores = {name: ScoreCache(model, size=config.trials) for name, model in models.items()}

    def policy(name: str) -> GraspPlanner:
        """The model as the agents run it: correcting only the robots its Home held-out grasps
        support correcting."""
        evidence = res.table1[(name, "Home")].evidence
        return GraspPlanner(
            models[name],
            seed=config.seed,
            correct_robots={r for r, e in evidence.items() if e.hi < 0},
            scores=scores[name],
        )

    untrained = untrained_policy(config.seed, sorted(res.biases), **patch_inputs(config))
    s = config.seed
    oracle = f"Simulator oracle (best of {config.oracle_k} random grasps tried in saved states)"
    # Made afresh for each cell: a chooser's own random draws start where the cell starts.
    baselines: dict[str, Callable[[], Chooser]] = {
        "Random policy (the data-collection policy)": lambda: random_chooser(s),
        "Untrained network, same inference pipeline": lambda: model_chooser(untrained),
        "Depth heuristic (centroid and axis, noisy depth)": lambda: depth_chooser(s),
        oracle: lambda: oracle_chooser(s, config.oracle_k),
    }
    robust_home = policy("Robust-Grasp / Home")
    accurate = RobotBias(jitter_m=0.002)
    cells: dict[tuple[str, str], Cell] = {}

    def add(
        table: str, row: str, choose: Chooser, robot_id: str, bias: RobotBias, group: str, trials: int
    ) -> None:
        # Cells of one policy's model on one robot share a worker: they meet the same scenes.
        cells[(table, row)] = Cell(choose, robot_id, bias, trials, live_homes, s, group=(group, robot_id))

    res.biased_robot = biased.id
    for table, rid, bias, learned in (
        (
            "table2",
            biased.id,
            biased.bias,
            {
                "Patch-Grasp trained on Home": ("Patch-Grasp / Home", False),
                "Robust-Grasp trained on Lab": ("Robust-Grasp / Lab", False),
                "Robust-Grasp trained on Home": ("Robust-Grasp / Home", False),
                "Robust-Grasp trained on Home, execution corrected by its NMN": ("Robust-Grasp / Home", True),
            },
        ),
        (
            "table3",
            "accurate-test",
            accurate,
            {
                "Patch-Grasp trained on Lab": ("Patch-Grasp / Lab", False),
                "Patch-Grasp trained on Home": ("Patch-Grasp / Home", False),
                "Robust-Grasp trained on Home": ("Robust-Grasp / Home", False),
            },
        ),
    ):
        for row, chooser in baselines.items():
            add(table, row, chooser(), rid, bias, row, config.trials)
        for row, (name, correct) in learned.items():
            planner = robust_home if name == "Robust-Grasp / Home" else policy(name)
            add(table, row, model_chooser(planner, correct=correct), rid, bias, name, config.trials)
    for r in fleet.robots:
        for correct in (False, True):
            add(
                "correction",
                f"{r.id} {correct}",
                model_chooser(robust_home, correct=correct),
                r.id,
                r.bias,
                "Robust-Grasp / Home",
                max(config.trials // 2, 2),
            )
    say(f"  live: tables 2 and 3, and each of {len(fleet.robots)} Home robots with and without correction")
    outcome = run_cells(cells, workers=config.workers or None, progress=say)
    res.table2 = {row: outcome[("table2", row)] for table, row in cells if table == "table2"}
    res.table3 = {row: outcome[("table3", row)] for table, row in cells if table == "table3"}
    for r in fleet.robots:
        res.correction[r.id] = (
            outcome[("correction", f"{r.id} False")],
            outcome[("correction", f"{r.id} True")],
        )
    res.timings["live trials"] = time.time() - t

    config.out.mkdir(parents=True, exist_ok=True)
    res.fields_png = config.out / "results-nmn-field.png"
    draw_fields(models["Robust-Grasp / Home"], home_test, blobs, res.fields_png)
    res.reliability_png = config.out / "results-reliability.png"
    target = "Unseen homes, novel objects"
    draw_reliability(
        {
            name: (res.table1[(name, target)].probabilities, res.table1[(name, target)].labels)
            for name in ("Robust-Grasp / Home", "Patch-Grasp / Home", "Robust-Grasp / Lab")
        },
        res.reliability_png,
        "Reliability, unseen homes with novel objects (held out)",
    )
    res.timings["total"] = time.time() - t0
    return res


def _calibrated_unseen(
    res: Results,
    models: dict[str, RobustGrasp],
    unseen: list[EpisodeRecord],
    blobs: Path,
    judge: Evaluator,
    config: PaperConfig,
) -> None:
    """Table 1e: what a fleet does with a robot its model never saw. Each unseen robot's first
    grasps (in time) calibrate its own noise parameters, the rest of the model frozen
    (learner/calibrate.py, as the coordinator does after --calibrate-after grasps); the model is
    then judged on the robots' later grasps, beside the same model as trained and Patch-Grasp on
    those very grasps."""
    per_robot: dict[str, list[EpisodeRecord]] = {}
    for r in sorted(unseen, key=lambda r: (r.robot_id, r.time)):
        per_robot.setdefault(r.robot_id, []).append(r)
    k = min([config.calibrate_after] + [len(rs) // 2 for rs in per_robot.values()])
    if k < 1:
        return
    later = [r for rs in per_robot.values() for r in rs[k:]]
    res.calibrate_after, res.unseen_later = k, later
    for name, model in models.items():
        if name == "Untrained network":
            continue
        patch_only = name.startswith("Patch")
        res.calibrated[(name, "as trained")] = judge(model, later, patch_only=patch_only)
        if patch_only:
            continue
        calibrated = model
        for rid, rs in per_robot.items():
            calibrated, _ = calibrate(calibrated, rid, rs[:k], blobs, seed=config.seed)
        res.calibrated[(name, "calibrated")] = judge(calibrated, later)


def _rate(rs: list[EpisodeRecord]) -> float:
    return sum(r.success for r in rs) / max(len(rs), 1)
