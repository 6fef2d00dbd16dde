"""`fleet experiment paper`: the paper's tables in the simulated fleet, through the real system.

Datasets are collected by simulated robots through agents, the coordinator and its store, with
the random policy, as in the paper: Lab (one plain lab home, one accurate robot) and Home (three
homes, four robots, three of them biased), of equal size; held-out episodes of both (a stable
share by episode id) and from two unseen homes of novel objects. Patch-Grasp and Robust-Grasp are
trained on each, evaluated on each held-out set (table 1) and run live on robots in unseen homes
with novel objects (tables 2 and 3, and the execution correction the paper does not use). Every
figure comes with its count and a 95% Wilson interval.
"""

from __future__ import annotations

import hashlib
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from fleet.experiments.live import depth_chooser, live_success, model_chooser
from fleet.experiments.stats import fmt, wilson
from fleet.store.database import open_engine, session_factory, sqlite_url
from fleet.store.export import records
from fleet.supervisor import LocalFleet
from learner.config import ModelConfig
from learner.data import EpisodeRecord, load_rgb
from learner.evaluate import evaluate
from learner.inference import GraspPolicy
from learner.networks import RobustGrasp
from learner.train import TrainConfig, train
from sim_fleet.bias import RobotBias
from sim_fleet.config import make_fleet
from sim_fleet.homes import make_home


@dataclass(kw_only=True)
class PaperConfig:
    # Episodes per training dataset (Lab and Home alike); held-out episodes come on top.
    episodes: int = 1200
    # Live grasp trials per policy and robot.
    trials: int = 100
    seed: int = 0
    stage1_epochs: int = 5
    stage2_epochs: int = 15
    # Dataset sizes (shares of `episodes`) for the learning curves.
    curve_shares: tuple[float, ...] = (0.25, 0.5, 1.0)
    out: Path = Path("docs")
    work_dir: Path = Path("fleet-data/experiment")
    endpoint: str = "tcp/127.0.0.1:7457"
    command: str = "fleet experiment paper"
    held_out_share: float = 0.2
    unseen_episodes: int = 0  # 0: a quarter of `episodes`
    notes: list[str] = field(default_factory=list)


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


def collect(config: PaperConfig) -> tuple[list[EpisodeRecord], Path]:
    """Run the fleets for the datasets through agents and a coordinator; return the store's records."""
    shutil.rmtree(config.work_dir, ignore_errors=True)
    data = config.work_dir / "store"
    home_fleet = make_fleet(4, 3, config.seed, clock_speed=60.0)
    total = int(config.episodes / (1 - config.held_out_share)) + 1
    unseen = config.unseen_episodes or max(config.episodes // 4, 8)
    jobs = [("lab-1", {"home": {"id": "lab", "kind": "lab"}}, total)]
    per_robot = total // len(home_fleet.robots) + 1
    for r in home_fleet.robots:
        jobs.append((r.id, home_fleet.to_options(r.id), per_robot))
    for i, (rid, bias) in enumerate((("u1", RobotBias()), ("u2", home_fleet.robots[1].bias))):
        options = {"home": {"id": f"unseen-{i + 1}", "kind": "home", "novel_objects": True}, "bias": {"offset_m": list(bias.offset_m), "scale": bias.scale, "rotation_deg": bias.rotation_deg, "jitter_m": bias.jitter_m}}
        jobs.append((rid, options, unseen // 2 + 1))
    with LocalFleet(config.work_dir / "run", config.endpoint) as local:
        local.register(data, {rid: options["home"]["id"] for rid, options, _ in jobs})
        local.start_coordinator(data, ["--retrain-after", "0"])
        for rid, options, n in jobs:
            local.start_agent(rid, "sim", options | {"seed": config.seed, "clock_speed": 60.0}, ["--collect", "--max-episodes", str(n), "--exit-when-done", "--policy-seed", str(config.seed)])
        while len(local.exited()) < len(jobs):
            time.sleep(1.0)
        failed = {k: v for k, v in local.exited().items() if v != 0}
        if failed:
            raise RuntimeError(f"collection failed: {failed}; see {config.work_dir / 'run'}")
    engine = open_engine(sqlite_url(data / "fleet.db"))
    try:
        return list(records(session_factory(engine))), data / "blobs"
    finally:
        engine.dispose()


def run_paper(config: PaperConfig, progress=print) -> Path:  # noqa: ANN001
    t0 = time.time()
    progress("collecting the Lab, Home and unseen-home datasets through the fleet...")
    recs, blobs = collect(config)
    lab = [r for r in recs if r.home_id == "lab"]
    home = [r for r in recs if r.home_id.startswith("home-")]
    unseen = [r for r in recs if r.home_id.startswith("unseen-")]
    split = lambda rs: ([r for r in rs if not _held_out(r, config.held_out_share)], [r for r in rs if _held_out(r, config.held_out_share)])  # noqa: E731
    lab_train, lab_test = split(lab)
    home_train, home_test = split(home)
    n = min(len(lab_train), len(home_train), config.episodes)
    lab_train, home_train = _first(lab_train, n), _first(home_train, n)
    robot_ids = sorted({r.robot_id for r in home_train})
    tc = lambda patch_only: TrainConfig(stage1_epochs=config.stage1_epochs, stage2_epochs=config.stage2_epochs, workers=1, seed=config.seed, patch_only=patch_only)  # noqa: E731
    models: dict[str, RobustGrasp] = {}
    for name, data, patch_only in (("Patch-Grasp / Lab", lab_train, True), ("Robust-Grasp / Lab", lab_train, False), ("Patch-Grasp / Home", home_train, True), ("Robust-Grasp / Home", home_train, False)):
        progress(f"training {name} on {len(data)} episodes...")
        models[name], _ = train(data, blobs, ModelConfig(robot_ids=sorted({r.robot_id for r in data})), tc(patch_only))
    tests = {"Lab": lab_test, "Home": home_test, "Unseen homes, novel objects": unseen}
    table1 = {}
    for name, model in models.items():
        for test_name, test in tests.items():
            e = evaluate(model, test, blobs, patch_only=name.startswith("Patch"))
            table1[(name, test_name)] = (round(e.accuracy * e.n), e.n)
    nmn = evaluate(models["Robust-Grasp / Home"], home_test, blobs)

    progress("live grasps in unseen homes with novel objects...")
    unseen_homes = [make_home(f"eval-{i}", config.seed + 100, novel_objects=True) for i in range(3)]
    biased_robot = make_fleet(4, 3, config.seed).robots[1]
    policy = lambda name: GraspPolicy(models[name], seed=config.seed)  # noqa: E731
    t = config.trials
    table2 = {
        "Robust-Grasp trained on Home": live_success(model_chooser(policy("Robust-Grasp / Home")), biased_robot.id, unseen_homes, biased_robot.bias, t, config.seed),
        "Robust-Grasp trained on Lab": live_success(model_chooser(policy("Robust-Grasp / Lab")), biased_robot.id, unseen_homes, biased_robot.bias, t, config.seed),
        "Depth baseline (centroid and axis, noisy depth)": live_success(depth_chooser(config.seed), biased_robot.id, unseen_homes, biased_robot.bias, t, config.seed),
    }
    accurate = RobotBias(jitter_m=0.002)
    table3 = {
        "Robust-Grasp (Home)": live_success(model_chooser(policy("Robust-Grasp / Home")), "accurate-test", unseen_homes, accurate, t, config.seed),
        "Patch-Grasp (Home)": live_success(model_chooser(policy("Patch-Grasp / Home")), "accurate-test", unseen_homes, accurate, t, config.seed),
        "Patch-Grasp (Lab)": live_success(model_chooser(policy("Patch-Grasp / Lab")), "accurate-test", unseen_homes, accurate, t, config.seed),
    }
    correction = {}
    for r in make_fleet(4, 3, config.seed).robots:
        without = live_success(model_chooser(policy("Robust-Grasp / Home"), correct=False), r.id, unseen_homes, r.bias, t, config.seed)
        with_c = live_success(model_chooser(policy("Robust-Grasp / Home"), correct=True), r.id, unseen_homes, r.bias, t, config.seed)
        correction[r.id] = (r.bias, without, with_c)

    progress("learning curves...")
    curves = []
    for share in config.curve_shares:
        k = max(8, int(n * share))
        row = [k]
        for kind, patch_only in (("Patch-Grasp", True), ("Robust-Grasp", False)):
            model = models[f"{kind} / Home"] if k == n else train(home_train[:k], blobs, ModelConfig(robot_ids=sorted({r.robot_id for r in home_train[:k]})), tc(patch_only))[0]
            e = evaluate(model, home_test, blobs, patch_only=patch_only)
            live = live_success(model_chooser(GraspPolicy(model, seed=config.seed), correct=not patch_only), biased_robot.id, unseen_homes, biased_robot.bias, max(t // 2, 2), config.seed)
            row += [(round(e.accuracy * e.n), e.n), live]
        curves.append(row)

    figure = config.out / "results-nmn-field.png"
    draw_fields(models["Robust-Grasp / Home"], home_test, blobs, figure)
    path = config.out / "results.md"
    write_report(path, config, n, robot_ids, tests, table1, nmn, table2, table3, correction, curves, figure, time.time() - t0)
    progress(f"wrote {path} and {figure} in {(time.time() - t0) / 60:.1f} min")
    return path


def draw_fields(model: RobustGrasp, test: list[EpisodeRecord], blobs: Path, out: Path) -> None:
    """The paper's figure 4: per robot, predicted corrections (blue) beside true offsets (orange)."""
    panels = []
    policy = GraspPolicy(model)
    for robot in sorted({r.robot_id for r in test}):
        mine = [r for r in test if r.robot_id == robot and r.executed_u is not None]
        if not mine:
            continue
        rgb = load_rgb(blobs, mine[0].image_sha256)
        h, w = rgb.shape[:2]
        us, vs = np.meshgrid(np.linspace(w * 0.1, w * 0.9, 6), np.linspace(h * 0.1, h * 0.9, 6))
        pts = np.stack([us.ravel(), vs.ravel()], 1)
        shifts = policy.expected_shift(rgb, pts, robot)
        scale = 4
        big = cv2.resize(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), (w * scale, h * scale), interpolation=cv2.INTER_NEAREST)
        pred, true = big.copy(), big.copy()
        for (u, v), (du, dv) in zip(pts, shifts):
            cv2.arrowedLine(pred, (int(u * scale), int(v * scale)), (int((u + 2 * du) * scale), int((v + 2 * dv) * scale)), (255, 140, 60), 2, tipLength=0.3)
        for r in mine[:40]:
            cv2.arrowedLine(true, (int(r.u * scale), int(r.v * scale)), (int((r.u + 2 * (r.executed_u - r.u)) * scale), int((r.v + 2 * (r.executed_v - r.v)) * scale)), (30, 170, 250), 2, tipLength=0.3)
        panel = np.hstack([pred, true])
        cv2.putText(panel, f"{robot}: NMN predicted | true (x2)", (8, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (255, 255, 255), 2)
        panels.append(panel)
    if panels:
        out.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(out), np.vstack(panels))


def write_report(path: Path, c: PaperConfig, n: int, robot_ids, tests, table1, nmn, table2, table3, correction, curves, figure: Path, seconds: float) -> None:  # noqa: ANN001
    L = [
        "# The paper's experiments in the simulated fleet",
        "",
        f"Generated by `{c.command}` (seed {c.seed}; {n} training episodes per dataset, {c.trials} live trials per cell,",
        f"{c.stage1_epochs} + {c.stage2_epochs} epochs) in {seconds / 60:.1f} minutes on this machine. Every figure is a",
        "proportion with its 95% Wilson interval and its count. The data were collected by simulated robots",
        "through agents, the coordinator and its store, with random grasps. Run the same command to regenerate",
        "this page; the results are what they are, nothing is tuned per table.",
        "",
        f"Held-out sets: Lab {len(tests['Lab'])}, Home {len(tests['Home'])}, unseen homes with novel objects {len(tests['Unseen homes, novel objects'])} episodes.",
        f"Home robots: {', '.join(robot_ids)} (r1 accurate, the others biased by 2-4 cm).",
        "",
        "## Table 1: held-out binary classification accuracy",
        "",
        "| model / trained on | " + " | ".join(tests) + " |",
        "| --- | " + " | ".join("---" for _ in tests) + " |",
    ]
    models = sorted({m for m, _ in table1}, key=lambda m: (m.split(" / ")[1], m))
    for m in models:
        L.append(f"| {m} | " + " | ".join(fmt(*table1[(m, t)]) for t in tests) + " |")
    L += ["", "## Table 2: grasp success, novel objects in unseen homes, biased robot", "", "| policy | success |", "| --- | --- |"]
    L += [f"| {k} | {fmt(*v)} |" for k, v in table2.items()]
    L += ["", "## Table 3: grasp success, novel objects in unseen homes, accurate robot (unknown to the NMN)", "", "| policy | success |", "| --- | --- |"]
    L += [f"| {k} | {fmt(*v)} |" for k, v in table3.items()]
    L += ["", "## NMN: top-1 agreement with the true executed patch (Home held-out; chance 1 in 9)", "", "| robot | top-1 | predicted mean shift (px) | true mean shift (px) |", "| --- | --- | --- | --- |"]
    for robot in sorted(nmn.nmn_top1):
        k = nmn.nmn_top1_n[robot]
        pu, pv = nmn.predicted_shift_px[robot]
        tu, tv = nmn.true_shift_px.get(robot, (float("nan"), float("nan")))
        L.append(f"| {robot} | {fmt(round(nmn.nmn_top1[robot] * k), k)} | {pu:+.1f}, {pv:+.1f} | {tu:+.1f}, {tv:+.1f} |")
    L += ["", f"![NMN correction fields]({figure.name})", "", "Predicted correction fields (left, blue) beside the true executed offsets (right, orange), per robot (the paper's figure 4).", ""]
    L += ["## Beyond the paper: correcting execution with the NMN", "", "Robust-Grasp (Home) on each Home robot in unseen homes with novel objects, commanding the best patch as is, or moved against the robot's predicted error.", "", "| robot | bias (cm) | without correction | with correction |", "| --- | --- | --- | --- |"]
    for robot, (bias, without, with_c) in correction.items():
        b = "accurate" if bias.accurate else f"{100 * bias.offset_m[0]:+.1f}, {100 * bias.offset_m[1]:+.1f}"
        L.append(f"| {robot} | {b} | {fmt(*without)} | {fmt(*with_c)} |")
    L += ["", "## Learning curves (Home data)", "", "Held-out Home accuracy and live success on the biased robot in unseen homes (Robust-Grasp with correction).", "", "| episodes | Patch-Grasp accuracy | Patch-Grasp live | Robust-Grasp accuracy | Robust-Grasp live |", "| --- | --- | --- | --- | --- |"]
    for k, pa, pl, ra, rl in curves:
        L.append(f"| {k} | {fmt(*pa)} | {fmt(*pl)} | {fmt(*ra)} | {fmt(*rl)} |")
    L += ["", "## Reading the results", ""]
    L += [_verdict("Home-trained Robust-Grasp beats Lab-trained on unseen-home data (table 1)", table1[("Robust-Grasp / Home", "Unseen homes, novel objects")], table1[("Robust-Grasp / Lab", "Unseen homes, novel objects")])]
    L += [_verdict("Robust-Grasp beats Patch-Grasp on Home held-out data (table 1)", table1[("Robust-Grasp / Home", "Home")], table1[("Patch-Grasp / Home", "Home")])]
    L += [_verdict("Home beats Lab in live success on a biased robot (table 2)", table2["Robust-Grasp trained on Home"], table2["Robust-Grasp trained on Lab"])]
    L += [_verdict("Home-trained Robust-Grasp beats the depth baseline (table 2)", table2["Robust-Grasp trained on Home"], table2["Depth baseline (centroid and axis, noisy depth)"])]
    L += [_verdict("Robust-Grasp beats Patch-Grasp, both on Home, on an accurate robot (table 3)", table3["Robust-Grasp (Home)"], table3["Patch-Grasp (Home)"])]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(L) + "\n")


def _verdict(claim: str, a: tuple[int, int], b: tuple[int, int]) -> str:
    lo_a, hi_b = wilson(*a)[0], wilson(*b)[1]
    pa, pb = a[0] / max(a[1], 1), b[0] / max(b[1], 1)
    if lo_a > hi_b:
        return f"- {claim}: reproduced, with non-overlapping intervals ({100 * pa:.1f}% vs {100 * pb:.1f}%)."
    if pa > pb:
        return f"- {claim}: same direction ({100 * pa:.1f}% vs {100 * pb:.1f}%), but the intervals overlap: not shown at this scale."
    return f"- {claim}: not reproduced ({100 * pa:.1f}% vs {100 * pb:.1f}%)."
