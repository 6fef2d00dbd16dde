"""The viewer draws a robot's NMN correction field for the time of its latest scene: with a drift
term in the noise model, the field of a scene made late in the robot's life is not its early one."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import rerun as rr
import torch
from rerun.chunk import RrdReader
from support.episodes import make_episode

from fleet.protocol import Keys, encode
from fleet.viewer.service import ViewerService
from learner.config import ModelConfig
from learner.inference import GraspPlanner
from learner.networks import RobustGrasp


def _drifting_model() -> RobustGrasp:
    """A drift model whose robot r1 moves towards the last candidate as its grasps age."""
    model = RobustGrasp(ModelConfig(robot_ids=["r1"], drift=True, drift_origin=1000.0, drift_span_s=100.0))
    with torch.no_grad():
        model.nmn.robot_drift.weight[-1, 0] = 4.0
    return model.eval()


def _predicted_arrows(path: Path) -> list[np.ndarray]:
    """The vectors of each Arrows2D row logged at r1's predicted field, in logging order."""
    out = []
    for chunk in RrdReader(path).stream().to_chunks():
        if str(chunk.entity_path).endswith("r1/nmn/predicted"):
            for row in chunk.to_record_batch().to_pydict()["Arrows2D:vectors"]:
                out.append(np.array(row, dtype=np.float64))
    return out


def test_the_field_is_predicted_at_the_scenes_own_time(tmp_path: Path) -> None:
    rrd = tmp_path / "field.rrd"
    rec = rr.RecordingStream("fleet-field-test")
    rec.save(rrd)
    viewer = ViewerService(rec, connect=[])  # not entered: no Zenoh, the bridge is fed directly
    viewer._policy = GraspPlanner(_drifting_model())  # as a promoted model would be loaded
    # The oldest and the newest grasp of the model's training span; a robot's first episode draws
    # its field by itself, and a new model redraws every robot's (`log_correction`).
    episodes = [make_episode("r1", time=t) for t in (950.0, 1050.0)]
    for e in episodes:
        viewer.bridge.episode_payload(Keys().episodes("r1"), encode(e))
    viewer.bridge.log_correction("r1")
    rec.flush()
    rec.disconnect()
    viewer._model_dir.cleanup()  # what closing the viewer does, less its Zenoh session

    drawn = _predicted_arrows(rrd)
    assert len(drawn) == 2
    early, late = drawn
    assert np.linalg.norm(late - early, axis=1).min() > 1.0, (early, late)
    for arrows, e in zip(drawn, episodes, strict=True):
        _, shifts = viewer._correction_field(e.rgb(), "r1", e.time)
        assert np.allclose(arrows, 3.0 * shifts, atol=1e-4)
