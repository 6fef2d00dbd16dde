"""The simulator: reproducible homes and grasps, bias in the right direction, batteries."""

from __future__ import annotations

import math
import sqlite3
from pathlib import Path

import numpy as np
import pybullet as p
import pytest
from support.processes import Processes

from sim_fleet.battery import Battery, BatterySpec
from sim_fleet.bias import RobotBias, candidate_offsets, patch_index
from sim_fleet.clock import SimClock
from sim_fleet.config import load_fleet, make_fleet
from sim_fleet.homes import is_novel_object, make_home
from sim_fleet.robot import SimRobot


def _robot(
    bias: RobotBias | None = None, seed: int = 3, home: str = "home-a", kind: str = "home"
) -> SimRobot:
    """A simulated robot; by default accurate and without jitter."""
    from sim_fleet.robot import SimRobotConfig

    bias = bias if bias is not None else RobotBias(jitter_m=0.0)
    return SimRobot("r1", make_home(home, seed, kind=kind), bias, config=SimRobotConfig(seed=seed))


def test_same_seed_same_home_and_different_homes_differ() -> None:
    assert make_home("home-a", 1) == make_home("home-a", 1)
    a, b = make_home("home-a", 1), make_home("home-b", 1)
    assert (
        a.object_ids != b.object_ids and a.floor_rgb != b.floor_rgb and a.camera_height_m != b.camera_height_m
    )


def test_novel_objects_only_in_novel_homes() -> None:
    for i in range(20):
        assert not any(is_novel_object(o) for o in make_home(f"h{i}", 0).object_ids)
        assert all(is_novel_object(o) for o in make_home(f"h{i}", 0, novel_objects=True).object_ids)


def test_same_seed_same_images_and_grasp_outcomes() -> None:
    outcomes = []
    for _ in range(2):
        robot = _robot(RobotBias(offset_m=(0.02, 0.0), jitter_m=0.003))
        run = []
        for k in range(6):
            obs = robot.observe()
            u0, v0, u1, v1 = obs.objects[0]
            result = robot.grasp((u0 + u1) / 2, (v0 + v1) / 2, -90.0 + 30 * k)
            run.append((obs.rgb.tobytes(), result.success, result.executed_uv))
        robot.close()
        outcomes.append(run)
    assert outcomes[0] == outcomes[1]


def _good_spot(robot: SimRobot) -> tuple[float, float, float]:
    """An object's centre and a grasp angle across its narrow side, from its segmentation."""
    obs = robot.observe()
    rgb, depth, _ = robot.world.render()
    mask = depth < depth.max() - 0.01  # everything above the floor
    vs, us = np.nonzero(mask)
    assert len(us) > 20
    u0, v0, u1, v1 = obs.objects[0]
    inside = (us >= u0) & (us < u1) & (vs >= v0) & (vs < v1)
    pts = np.stack([us[inside], vs[inside]], 1).astype(float)
    centre = pts.mean(0)
    cov = np.cov((pts - centre).T)
    w, v = np.linalg.eigh(cov)
    minor = v[:, 0]  # close across the narrow side
    theta = math.degrees(math.atan2(minor[1], minor[0]))
    theta = (theta + 90) % 180 - 90
    return float(centre[0]), float(centre[1]), float(np.round(theta / 10) * 10) if theta < 85 else -90.0


def test_accurate_robot_succeeds_at_a_good_spot_biased_robot_misses_towards_its_bias() -> None:
    accurate_wins, biased_wins, directions = 0, 0, []
    bias = RobotBias(offset_m=(0.06, 0.0), jitter_m=0.0)
    for seed in range(6):
        accurate, biased = _robot(seed=seed, kind="lab"), _robot(bias, seed=seed, kind="lab")
        u, v, theta = _good_spot(accurate)
        _good_spot(biased)  # same scene: same seed
        a, b = accurate.grasp(u, v, theta), biased.grasp(u, v, theta)
        accurate_wins += a.success
        biased_wins += b.success
        # The executed point moved by the bias, in the robot's frame.
        moved = np.subtract(b.executed_world_xyz[:2], b.world_xyz[:2])
        yaw = biased.world.base_pose[2]
        expected = np.array([math.cos(yaw) * 0.06, math.sin(yaw) * 0.06])
        directions.append(float(np.dot(moved, expected) / 0.06**2))
        accurate.close()
        biased.close()
    assert accurate_wins >= 4, accurate_wins
    assert biased_wins <= 2, biased_wins
    assert all(abs(d - 1.0) < 0.05 for d in directions), directions


def test_a_grasp_settles_the_scene_only_when_it_is_pictured_again(monkeypatch: pytest.MonkeyPatch) -> None:
    """The first grasp of a scene leaves it at rest for the next picture; the last one leaves the
    settling to the new scene that replaces it; either way the next picture shows nothing moving."""
    robot = _robot()
    settles = 0
    settle = robot.world.settle

    def counted() -> int:
        nonlocal settles
        settles += 1
        return settle()

    monkeypatch.setattr(robot.world, "settle", counted)
    for k in range(4):
        obs = robot.observe()
        # A new scene before grasps 0 and 2, a settle after grasp 0 and 2 only: one per picture.
        assert settles == k + 1, (k, settles)
        moving = [
            np.linalg.norm(p.getBaseVelocity(b, physicsClientId=robot.world.client)[0])
            for b in robot.world.in_scene
        ]
        assert max(moving) < 0.05, (k, moving)
        u0, v0, u1, v1 = obs.objects[0]
        robot.grasp((u0 + u1) / 2, (v0 + v1) / 2, 0.0)
    robot.close()


def test_a_trial_foretells_the_grasp_and_leaves_the_scene_as_it_was() -> None:
    """What the oracle rests on: a grasp tried in a saved physics state has the outcome the real
    grasp then has, jitter included, and the scene's picture is the same after the trial."""
    robot = _robot(RobotBias(offset_m=(0.01, 0.0), jitter_m=0.003), kind="lab")
    agreed, successes = 0, 0
    for _ in range(6):
        u, v, theta = _good_spot(robot)
        before = robot.world.render()[0]
        foretold = robot.trial(u, v, theta)
        assert np.array_equal(robot.world.render()[0], before)
        success = robot.grasp(u, v, theta).success
        agreed += foretold == success
        successes += success
    robot.close()
    assert agreed == 6 and 0 < successes, (agreed, successes)


def test_ground_truth_patch_matches_executed_offset() -> None:
    spacing = 8.0
    offsets = candidate_offsets(spacing)
    for k in range(9):
        assert (
            patch_index((50.0, 50.0), (50.0 + offsets[k][0] + 0.5, 50.0 + offsets[k][1] - 0.5), spacing) == k
        )
    robot = _robot(RobotBias(offset_m=(0.03, 0.01), jitter_m=0.0))
    robot.observe()
    result = robot.grasp(64.0, 64.0, 0.0)
    du, dv = result.executed_uv[0] - 64.0, result.executed_uv[1] - 64.0
    assert result.patch_index == int(np.argmin(np.linalg.norm(offsets - [du, dv], axis=1)))
    assert result.patch_index != 0  # a 3 cm bias is more than half the patch spacing here
    robot.close()


def test_batteries_drain_with_time_and_grasps_and_charge_docked() -> None:
    clock = SimClock(speed=0.0)
    battery = Battery(BatterySpec(base_hours=1.5, computer_hours=3.0, charge_hours=1.0), clock.now())
    clock.advance(45 * 60)
    battery.update(clock.now())
    assert battery.base == pytest.approx(0.5) and battery.computer == pytest.approx(0.75)
    before = battery.base
    battery.grasped()
    assert battery.base < before
    battery.docked = True
    clock.advance(30 * 60)
    battery.update(clock.now())
    assert battery.base == pytest.approx(0.5 - 0.0005 + 0.5) and battery.computer == 1.0


def test_sim_robot_battery_drains_over_grasps() -> None:
    robot = _robot()
    start = robot.battery()
    for _ in range(5):
        robot.observe()
        robot.grasp(64.0, 64.0, 0.0)
    end = robot.battery()
    assert end.base < start.base and end.computer < start.computer
    robot.dock()
    robot.clock.advance(3600)
    assert robot.battery().base == 1.0
    robot.close()


def test_fleet_file_round_trip(tmp_path: Path) -> None:
    f = tmp_path / "fleet.toml"
    f.write_text(
        '[fleet]\nseed = 4\n[[homes]]\nid = "lab"\nkind = "lab"\n[[homes]]\nid = "h2"\n'
        '[[robots]]\nid = "r1"\nhome = "lab"\n'
        '[[robots]]\nid = "r2"\nhome = "h2"\nbias = { offset_m = [0.03, 0.0], scale = 0.02 }\n'
    )
    fleet = load_fleet(f)
    assert (
        fleet.seed == 4 and fleet.robot("r2").bias.offset_m == (0.03, 0.0) and fleet.robot("r1").bias.accurate
    )
    assert fleet.home("lab").kind == "lab"
    made = make_fleet(robots=4, homes=2, seed=1)
    assert made.robots[0].bias.accurate and not any(r.bias.accurate for r in made.robots[1:])


@pytest.mark.slow
def test_fleet_of_three_in_two_homes_delivers_to_the_coordinator(
    procs: Processes, tmp_path: Path, endpoint: str
) -> None:
    proc = procs.fleet(
        "sim",
        "sim",
        "up",
        "--robots",
        "3",
        "--homes",
        "2",
        "--episodes",
        "8",
        "--listen",
        endpoint,
        "--data-dir",
        str(tmp_path / "data"),
        "--run-dir",
        str(tmp_path / "run"),
    )
    assert proc.wait(timeout=120) == 0, procs.log_of("sim")
    with sqlite3.connect(tmp_path / "data" / "fleet.db") as con:
        per_robot = dict(con.execute("SELECT robot_id, COUNT(*) FROM episodes GROUP BY robot_id"))
        homes = {h for (h,) in con.execute("SELECT DISTINCT home_id FROM episodes")}
        truth = con.execute("SELECT COUNT(*) FROM episodes WHERE ground_truth IS NOT NULL").fetchone()[0]
    assert per_robot == {"r1": 8, "r2": 8, "r3": 8}
    assert homes == {"home-1", "home-2"}
    assert truth == 24
