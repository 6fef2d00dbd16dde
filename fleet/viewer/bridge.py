"""Turning fleet messages into Rerun logs.

Every log is stamped with the fleet's own clock (`fleet_time`: the simulated clock in the
simulator), so a recording replays as the fleet lived it. Malformed messages are refused by the
protocol's decoder, counted, and skipped; they never stop the viewer.
"""

from __future__ import annotations

import collections
import logging
import math
from collections.abc import Callable

import numpy as np
import rerun as rr

from fleet.protocol import Decoder, Episode, Event, Heartbeat, Keys, ProtocolError
from fleet.viewer.layout import blueprint, robot_path

log = logging.getLogger("fleet.viewer")

SUCCESS_WINDOW = 20
GRASP_HALF_LENGTH = 10.0  # pixels: half the drawn jaw stroke
GRASP_HALF_WIDTH = 4.0
GREEN, RED = (40, 200, 60), (220, 40, 40)
CANARY_EVENTS = {
    "canary_started": "canary",
    "canary_promoted": "promoted",
    "canary_rolled_back": "rolled back",
}

# (rgb image, robot id, the scene's fleet time) -> (commanded points (N, 2), predicted executed
# offsets (N, 2)). The time dates the robot's error for a noise model with a drift term.
CorrectionField = Callable[[np.ndarray, str, float], tuple[np.ndarray, np.ndarray]]


def grasp_outline(u: float, v: float, theta_deg: float) -> np.ndarray:
    """Corners of the jaw rectangle of a grasp at (u, v) closing along theta (closed loop)."""
    t = math.radians(theta_deg)
    along = np.array([math.cos(t), math.sin(t)]) * GRASP_HALF_LENGTH
    across = np.array([-math.sin(t), math.cos(t)]) * GRASP_HALF_WIDTH
    c = np.array([u, v])
    return np.array(
        [c - along - across, c + along - across, c + along + across, c - along + across, c - along - across]
    )


class FleetBridge:
    def __init__(
        self, recording: rr.RecordingStream, keys: Keys, correction_field: CorrectionField | None = None
    ) -> None:
        self.rec = recording
        self.keys = keys
        self.decoder = Decoder()
        self.correction_field = correction_field
        self.robots: list[str] = []
        self.online: set[str] = set()
        self._outcomes: dict[str, collections.deque] = collections.defaultdict(
            lambda: collections.deque(maxlen=SUCCESS_WINDOW)
        )
        self._episodes: collections.Counter[str] = collections.Counter()
        self._per_home: collections.Counter[str] = collections.Counter()
        self._true: dict[str, collections.deque] = collections.defaultdict(
            lambda: collections.deque(maxlen=200)
        )
        self._last_scene: dict[str, tuple[np.ndarray, float]] = {}  # robot -> (rgb, fleet time)
        self._flagged: dict[str, set[str]] = {}  # robot -> its episodes flagged now

    # -- raw Zenoh payloads -------------------------------------------------------------------
    def heartbeat_payload(self, key: str, payload: bytes) -> None:
        try:
            robot = self.keys.robot_id_of(key)
            self.heartbeat(self.decoder.decode(Heartbeat, payload, key_robot_id=robot))
        except ProtocolError:
            return

    def episode_payload(self, key: str, payload: bytes) -> None:
        try:
            robot = self.keys.robot_id_of(key)
            self.episode(self.decoder.decode(Episode, payload, key_robot_id=robot))
        except ProtocolError:
            return

    def event_payload(self, payload: bytes) -> None:
        try:
            self.event(self.decoder.decode(Event, payload))
        except ProtocolError:
            return

    # -- typed messages -----------------------------------------------------------------------
    def _join(self, robot_id: str) -> None:
        if robot_id not in self.robots:
            self.robots.append(robot_id)
            self.robots.sort()
            self.rec.send_blueprint(blueprint(self.robots))

    def presence(self, robot_id: str, online: bool, at: float | None = None) -> None:
        self._join(robot_id)
        (self.online.add if online else self.online.discard)(robot_id)
        if at is not None:
            self.rec.set_time("fleet_time", timestamp=at)
        if not online:
            self.rec.log(robot_path(robot_id, "state"), rr.TextDocument("offline"))
        self.rec.log("fleet/events", rr.TextLog(f"{robot_id} {'joined' if online else 'left'}", level="INFO"))

    def heartbeat(self, hb: Heartbeat) -> None:
        self._join(hb.robot_id)
        self.rec.set_time("fleet_time", timestamp=hb.time)
        self.rec.log(robot_path(hb.robot_id, "battery/base"), rr.Scalars(hb.battery.base))
        self.rec.log(robot_path(hb.robot_id, "battery/computer"), rr.Scalars(hb.battery.computer))
        text = (
            f"{hb.state.value}  home {hb.home_id or '-'}  "
            f"model {hb.model_version or 'random'}  pending {hb.pending_episodes}"
        )
        self.rec.log(robot_path(hb.robot_id, "state"), rr.TextDocument(text))

    def episode(self, e: Episode) -> None:
        self._join(e.robot_id)
        self.rec.set_time("fleet_time", timestamp=e.time)
        rgb = e.rgb()
        self._last_scene[e.robot_id] = (rgb, e.time)
        cam = robot_path(e.robot_id, "camera")
        self.rec.log(cam, rr.Image(rgb))
        color = GREEN if e.success else RED
        self.rec.log(
            f"{cam}/grasp",
            rr.LineStrips2D(
                [grasp_outline(e.grasp.u, e.grasp.v, e.grasp.theta_deg)],
                colors=[color],
                radii=[0.8],
                labels=[f"{e.grasp.theta_deg:+.0f}°"],
            ),
        )
        outcomes = self._outcomes[e.robot_id]
        outcomes.append(e.success)
        self._episodes[e.robot_id] += 1
        self._per_home[e.home_id] += 1
        self.rec.log(robot_path(e.robot_id, "success_rate"), rr.Scalars(sum(outcomes) / len(outcomes)))
        self.rec.log(robot_path(e.robot_id, "episodes"), rr.Scalars(self._episodes[e.robot_id]))
        self.rec.log(f"fleet/homes/{e.home_id}/episodes", rr.Scalars(self._per_home[e.home_id]))
        if e.ground_truth is not None:
            truth = self._true[e.robot_id]
            truth.append(
                (
                    e.grasp.u,
                    e.grasp.v,
                    e.ground_truth.executed_u - e.grasp.u,
                    e.ground_truth.executed_v - e.grasp.v,
                )
            )
            arr = np.array(truth)
            self.rec.log(
                robot_path(e.robot_id, "nmn/true"),
                rr.Arrows2D(origins=arr[:, :2], vectors=arr[:, 2:], colors=[(250, 170, 30)]),
            )
        if self.correction_field is not None and self._episodes[e.robot_id] % 10 == 1:
            self.log_correction(e.robot_id)

    def log_correction(self, robot_id: str) -> None:
        """The NMN's predicted correction field for this robot, on its latest scene and at its time."""
        scene = self._last_scene.get(robot_id)
        if scene is None or self.correction_field is None:
            return
        rgb, now = scene
        points, shifts = self.correction_field(rgb, robot_id, now)
        self.rec.set_time("fleet_time", timestamp=now)  # a redraw for a new model: at the scene's time
        self.rec.log(
            robot_path(robot_id, "nmn/predicted"),
            rr.Arrows2D(origins=points, vectors=shifts * 3.0, colors=[(60, 140, 255)]),
        )

    def event(self, ev: Event) -> None:
        self.rec.set_time("fleet_time", timestamp=ev.time)
        data = ev.data
        self.rec.log("fleet/events", rr.TextLog(f"{ev.kind}: {data}", level="INFO"))
        if ev.kind == "training_finished":
            metrics = data.get("metrics", {})
            # Each figure beside what a constant scores: AUC beside 0.5, log-loss beside the base rate's.
            for name in (
                "heldout_auc",
                "heldout_logloss",
                "heldout_base_logloss",
                "heldout_ece",
                "heldout_accuracy",
                "heldout_majority_rate",
                "train_loss",
            ):
                if name in metrics:
                    self.rec.log(f"fleet/models/{name}", rr.Scalars(float(metrics[name])))
        if ev.kind == "model_promoted":
            self.rec.log("fleet/models/promoted", rr.TextLog(f"promoted {data.get('version')}", level="INFO"))
        if ev.kind == "episode_curated" and data.get("robot"):
            # Flagged episodes leave training and exports: mark them on the robot, apart from the rest.
            robot = str(data["robot"])
            action, episode = data.get("action"), data.get("episode")
            what = {"flag": "FLAGGED", "unflag": "unflagged", "relabel": "relabelled"}.get(action, action)
            label = (
                ""
                if data.get("success_after") is None
                else f" as {'success' if data['success_after'] else 'failure'}"
            )
            self.rec.log(
                robot_path(robot, "curation"),
                rr.TextLog(
                    f"{what} episode {episode}{label}: {data.get('reason')} ({data.get('by')})",
                    level="WARN" if action == "flag" else "INFO",
                ),
            )
            flagged = self._flagged.setdefault(robot, set())
            if action == "flag":
                flagged.add(episode)
            elif action == "unflag":
                flagged.discard(episode)
            self.rec.log(robot_path(robot, "flagged_episodes"), rr.Scalars(float(len(flagged))))
        if ev.kind in CANARY_EVENTS:
            # The decision with its figures and intervals (the event's summary, canary.describe).
            text = f"{CANARY_EVENTS[ev.kind]} {data.get('version')} against {data.get('base')}: "
            text += str(data.get("summary") or ", ".join(data.get("robots") or []))
            level = "WARN" if ev.kind == "canary_rolled_back" else "INFO"
            self.rec.log("fleet/models/canary", rr.TextLog(text, level=level))
