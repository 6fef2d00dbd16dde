"""The viewer on a short simulated run, saved as .rrd and read back with Rerun's own reader."""

from __future__ import annotations

import collections
import threading
from pathlib import Path

import rerun as rr
import zenoh
from rerun.chunk import RrdReader
from support.waiting import wait_for

from agent.agent import Agent, AgentConfig
from fleet.coordinator.service import Coordinator, CoordinatorConfig
from fleet.protocol import Keys
from fleet.protocol.session import zenoh_config
from fleet.viewer.service import ViewerService
from learner.config import ModelConfig
from learner.networks import RobustGrasp
from learner.weights import save
from sim_fleet.bias import RobotBias
from sim_fleet.homes import make_home
from sim_fleet.robot import SimRobot, SimRobotConfig


def _rows_per_entity(path: Path) -> dict[str, int]:
    rows: collections.Counter[str] = collections.Counter()
    for chunk in RrdReader(path).stream().to_chunks():
        rows[str(chunk.entity_path)] += chunk.num_rows
    return dict(rows)


def test_viewer_records_every_robot_and_survives_joins_leaves_and_garbage(
    tmp_path: Path, endpoint: str
) -> None:
    rrd = tmp_path / "run.rrd"
    rec = rr.RecordingStream("fleet-test")
    rec.save(rrd)
    stop = threading.Event()
    with Coordinator(
        CoordinatorConfig(require_consent=False, data_dir=tmp_path / "coord", listen=[endpoint], tick_s=0.2)
    ) as c:
        c.registry.register(save(RobustGrasp(ModelConfig(robot_ids=["r1", "r2"])), tmp_path / "models", "v1"))
        c.registry.promote("v1")
        with ViewerService(rec, [endpoint]) as viewer:
            agents, threads = [], []
            for i, bias in ((1, RobotBias()), (2, RobotBias(offset_m=(0.03, 0.0)))):
                robot = SimRobot(
                    f"r{i}", make_home(f"home-{i}", 0), bias, config=SimRobotConfig(image_size=64)
                )
                agent = Agent(
                    AgentConfig(
                        robot_id=f"r{i}",
                        connect=[endpoint],
                        outbox_path=tmp_path / f"r{i}" / "outbox.db",
                        collect=True,
                        max_episodes=12,
                        exit_when_done=True,
                        heartbeat_s=0.1,
                        grasp_interval_s=0.05,
                    ),
                    robot,
                )
                agents.append(agent)
                threads.append(threading.Thread(target=agent.run, args=(stop,)))
            with zenoh.open(zenoh_config("client", connect=[endpoint])) as s:
                keys = Keys()
                threads[0].start()
                wait_for(lambda: "r1" in viewer.bridge.online, 30, "r1 in the viewer")  # r2 joins later
                threads[1].start()
                for key in (
                    keys.heartbeat("r1"),
                    keys.stored("r1"),
                    "fleet/default/events/x",
                    keys.stored("r9"),
                ):
                    s.put(key, b"\x00garbage")
            for t in threads:
                t.join(timeout=120)
            wait_for(lambda: set(viewer.bridge.robots) == {"r1", "r2"}, 10, "both robots in the viewer")
            wait_for(lambda: not viewer.bridge.online, 20, "both robots seen leaving")
            assert viewer.bridge.decoder.rejected.total >= 3
    rec.flush()
    rec.disconnect()
    stop.set()
    rows = _rows_per_entity(rrd)
    for r in ("r1", "r2"):
        assert rows.get(f"/robots/{r}/camera", 0) >= 10, rows
        assert rows.get(f"/robots/{r}/camera/grasp", 0) >= 10
        assert rows.get(f"/robots/{r}/battery/base", 0) >= 3
        assert rows.get(f"/robots/{r}/nmn/predicted", 0) >= 1
        assert rows.get(f"/robots/{r}/nmn/true", 0) >= 10
        assert rows.get(f"/robots/{r}/state", 0) >= 2
    assert any(k.startswith("/fleet/homes/") for k in rows)
