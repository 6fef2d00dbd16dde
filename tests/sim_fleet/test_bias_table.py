"""A robot's bias as a fleet file declares it: one set of keys for `fleet sim up` and `fleet apply`,
each refused by name when unknown, and biases that drift with hours or grasps or step after a bump."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fleet.admin import fleet_file
from fleet.admin.errors import FleetFileError
from sim_fleet.bias import RobotBias
from sim_fleet.clock import SimClock
from sim_fleet.homes import make_home
from sim_fleet.robot import SimRobot, SimRobotConfig

FILE = """
[[homes]]
id = "home-1"

[[robots]]
id = "r1"
home = "home-1"
bias = { offset_m = [0.02, 0.0], wobble = 3 }
"""


def test_the_simulator_and_apply_know_the_same_bias_keys() -> None:
    assert fleet_file.SIMULATOR_BIAS_KEYS == {f.name for f in dataclasses.fields(RobotBias)}


def test_an_unknown_bias_key_is_refused_by_name_by_sim_and_apply(tmp_path: Path) -> None:
    path = tmp_path / "fleet.toml"
    path.write_text(FILE)
    with pytest.raises(FleetFileError, match="unknown bias key 'wobble'"):
        fleet_file.parse(FILE)
    for command in (
        ["apply", str(path), "--dry-run", "--data-dir", str(tmp_path / "d")],
        ["sim", "up", "--config", str(path), "--data-dir", str(tmp_path / "s")],
    ):
        result = subprocess.run(
            [sys.executable, "-m", "fleet", *command], capture_output=True, text=True, timeout=120
        )
        assert result.returncode != 0 and "wobble" in result.stderr + result.stdout, (command, result.stderr)
        assert "Traceback" not in result.stderr, result.stderr
    with pytest.raises(ValueError, match="offset_m must be two numbers"):
        RobotBias.from_table({"offset_m": [0.1]})


def test_a_bias_drifts_with_hours_and_grasps_and_steps_after_a_bump() -> None:
    bias = RobotBias.from_table(
        {
            "offset_m": [0.01, 0.0],
            "drift_m_per_hour": [0.002, 0.0],
            "drift_m_per_100_grasps": [0.0, -0.004],
            "step_after_grasps": 100,
            "step_offset_m": [0.0, 0.03],
        }
    )
    assert bias.offset_at(0.0, 0) == (0.01, 0.0) and not bias.accurate
    assert bias.offset_at(5.0, 99) == pytest.approx((0.02, -0.00396))
    assert bias.offset_at(5.0, 100) == pytest.approx((0.02, 0.026))
    assert RobotBias(drift_m_per_100_grasps=(0.001, 0.0)).drifts
    assert RobotBias.from_table(bias.to_table()) == bias
    # The simulated robot lives it: the same grasp lands elsewhere after the bump.
    robot = SimRobot(
        "r1",
        make_home("home-1", 0),
        RobotBias(jitter_m=0.0, step_after_grasps=3, step_offset_m=(0.03, 0.0)),
        clock=SimClock(speed=1e6),
        config=SimRobotConfig(image_size=96),
    )
    try:
        robot.observe()
        landed = []
        for _ in range(4):
            result = robot.grasp(48.0, 48.0, 0.0)
            landed.append(np.array(result.executed_uv))
            robot.observe()
        assert np.allclose(landed[0], landed[2], atol=0.5) and np.linalg.norm(landed[3] - landed[2]) > 2.0
    finally:
        robot.close()


def test_the_sim_drivers_options_are_checked_and_listed_by_the_agents_help() -> None:
    import re

    from sim_fleet.driver import OPTIONS, make_robot

    with pytest.raises(ValueError, match="'clockspeed'"):
        make_robot("r1", {"clockspeed": 60.0})
    help_text = subprocess.run(
        [sys.executable, "-m", "fleet", "agent", "--help"],
        capture_output=True,
        text=True,
        timeout=120,
        env={"COLUMNS": "300", "PATH": ""},
        check=True,
    ).stdout
    flat = re.sub(r"[│\s]+", " ", help_text)
    assert all(key in flat for key in OPTIONS), sorted(k for k in OPTIONS if k not in flat)
