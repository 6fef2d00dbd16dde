"""The agent process: `fleet agent --robot-id ID`.

Three loops share one robot and one outbox:
- collection (the calling thread): when a session is on, observe, choose a grasp, execute it,
  and put the episode in the outbox before anything else happens;
- delivery: sends the oldest outbox episodes to the coordinator and drops each once acknowledged;
- heartbeat: battery, state, home and model version, about once a second.
"""

from __future__ import annotations

import json
import logging
import queue
import threading
import time
import uuid
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from agent.link import AgentLink
from agent.metrics import serve_metrics
from agent.model_updates import ModelUpdater
from agent.outbox import Outbox
from agent.policy import GraspPolicy, RandomGraspPolicy
from agent.robot import Observation, Robot
from fleet.protocol import (
    AckStatus,
    Battery,
    Command,
    CommandKind,
    Episode,
    Grasp,
    GroundTruth,
    Heartbeat,
    Keys,
    Refusal,
    RobotState,
    encode,
)
from fleet.protocol.keys import DEFAULT_FLEET_ID
from fleet.protocol.messages import encode_png
from fleet.protocol.session import DEFAULT_ENDPOINT, TlsFiles
from fleet.protocol.signing import ModelVerifier

log = logging.getLogger("fleet.agent")


@dataclass(kw_only=True)
class AgentConfig:
    # This robot's id.
    robot_id: str
    fleet_id: str = DEFAULT_FLEET_ID
    connect: list[str] = field(default_factory=lambda: [DEFAULT_ENDPOINT])
    # The durable outbox file; default: agent-data/<robot-id>/outbox.db.
    outbox_path: Path | None = None
    heartbeat_s: float = 1.0
    # How long to wait for an ack before trying again later.
    ack_timeout_s: float = 5.0
    # Episodes in flight at once while the outbox has a backlog (1: one at a time).
    delivery_window: int = 8
    # Collect at once, without waiting for a session (the coordinator's start_session command).
    collect: bool = False
    # Stop collecting after this many grasps, also within sessions the coordinator starts (default:
    # no limit).
    max_episodes: int | None = None
    # Exit once `max_episodes` grasps are collected and every one is acknowledged.
    exit_when_done: bool = False
    # This robot's credentials bundle (`fleet credentials robot ID`): mutual TLS with this robot's
    # certificate, and the fleet's public key, so that only signed models are loaded. Without one:
    # plain links, unsigned models.
    credentials: Path | None = None
    # Below this charge (base or computer) the agent stops and docks: no robot is driven flat.
    min_battery: float = 0.1
    # Seconds to wait between grasps (wall clock).
    grasp_interval_s: float = 0.0
    # Share of grasps a learned policy picks among its top few instead of the best (exploration).
    epsilon: float = 0.2
    # Seed of the random collection policy (with the robot id), for reproducible datasets.
    policy_seed: int | None = None
    # Move each commanded grasp against this robot's error as the model's NMN predicts it.
    correct_execution: bool = True
    # In --collect mode, a robot that docked on low battery starts again at this charge.
    resume_battery: float = 0.9
    # HOST:PORT to serve this agent's own metrics on, for Prometheus (agent/metrics.py); default:
    # not served.
    metrics_listen: str | None = None

    @property
    def outbox_file(self) -> Path:
        return self.outbox_path or Path("agent-data") / self.robot_id / "outbox.db"

    @property
    def model_dir(self) -> Path:
        return self.outbox_file.parent / "models"


@dataclass
class _Session:
    session_id: str | None
    target: int | None
    ends_at: float | None
    done: int = 0

    def to_json(self) -> str:
        return json.dumps(asdict(self))

    @classmethod
    def from_json(cls, text: str) -> _Session:
        return cls(**json.loads(text))


class Agent:
    def __init__(self, config: AgentConfig, robot: Robot, policy: GraspPolicy | None = None) -> None:
        self.config = config
        self.robot = robot
        seed = None if config.policy_seed is None else [config.policy_seed, *config.robot_id.encode()]
        self.policy: GraspPolicy = policy or RandomGraspPolicy(seed)
        self.keys = Keys(config.fleet_id)
        self.outbox = Outbox(config.outbox_file)
        tls, verifier = _credentials(config.credentials)
        self.link = AgentLink(config.robot_id, self.keys, config.connect, self._commands_put, tls=tls)
        self.models = ModelUpdater(
            self.link,
            config.model_dir,
            self._policy_ready,
            epsilon=config.epsilon,
            correct_execution=config.correct_execution,
            verifier=verifier,
            robot_id=config.robot_id,
        )
        self._next_policy: GraspPolicy | None = None
        self._policy_lock = threading.Lock()
        self.collected = 0
        self.acknowledged = 0
        self._commands: queue.Queue[Command] = queue.Queue(maxsize=100)
        self._session: _Session | None = (
            _Session(None, config.max_episodes, None) if config.collect else self._resumed_session()
        )
        self._state = RobotState.COLLECTING if self._session is not None else RobotState.IDLE
        # What heartbeats report, refreshed by the collection thread: only it may touch the robot.
        self._battery = robot.battery()
        self._docked = robot.docked
        self._clock = robot.now()
        self._stop = threading.Event()
        self._wake_delivery = threading.Event()
        self._threads = [
            threading.Thread(target=self._delivery_loop, name="fleet-agent-delivery", daemon=True),
            threading.Thread(target=self._heartbeat_loop, name="fleet-agent-heartbeat", daemon=True),
            threading.Thread(target=self._catch_up_on_model, name="fleet-agent-catch-up", daemon=True),
        ]

    # -- lifecycle ---------------------------------------------------------------------------
    def run(self, stop: threading.Event) -> None:
        """Run until `stop` is set (or, with exit_when_done, until all is collected and acked)."""
        # First: an address that is taken fails before the robot moves.
        self._metrics = (
            serve_metrics(self.config.metrics_listen, self) if self.config.metrics_listen else None
        )
        self.link.start()
        for t in self._threads:
            t.start()
        try:
            while not stop.is_set() and not self._done():
                self._battery, self._docked, self._clock = (
                    self.robot.battery(),
                    self.robot.docked,
                    self.robot.now(),
                )
                self._swap_policy()
                self._handle_commands()
                self._resume_after_charge()
                if self._session is not None and self._may_collect():
                    self._collect_one()
                    if self.config.grasp_interval_s:
                        stop.wait(self.config.grasp_interval_s)
                else:
                    stop.wait(0.05)
        finally:
            self._shutdown()

    def _done(self) -> bool:
        c = self.config
        return (
            c.exit_when_done
            and c.max_episodes is not None
            and self.collected >= c.max_episodes
            and len(self.outbox) == 0
        )

    def _shutdown(self) -> None:
        # Give the outbox a moment to drain; whatever is left stays on disk for the next run.
        deadline = time.monotonic() + 2.0
        while len(self.outbox) and self.link.connected and time.monotonic() < deadline:
            self._wake_delivery.set()
            time.sleep(0.05)
        self._stop.set()
        self._wake_delivery.set()
        for t in self._threads:
            t.join(timeout=self.config.ack_timeout_s + 1)
        self.link.close()
        if self._metrics is not None:
            self._metrics.shutdown()
            self._metrics.server_close()
        log.info(
            "agent %s stopped: %d collected, %d acknowledged, %d left in the outbox",
            self.config.robot_id,
            self.collected,
            self.acknowledged,
            len(self.outbox),
        )
        self.outbox.close()

    def _resumed_session(self) -> _Session | None:
        """The coordinator's session this robot was in when its agent last stopped, if any."""
        saved = self.outbox.load_session()
        if saved is None:
            return None
        session = _Session.from_json(saved)
        log.info(
            "resuming session %s: %d of %s grasps done", session.session_id, session.done, session.target
        )
        return session

    def _save_session(self) -> None:
        s = self._session
        self.outbox.save_session(s.to_json() if s is not None and s.session_id is not None else None)

    # -- models ------------------------------------------------------------------------------
    def _policy_ready(self, policy: GraspPolicy) -> None:
        with self._policy_lock:
            self._next_policy = policy

    def _swap_policy(self) -> None:
        """Between grasps: take the newly loaded model, if there is one. No restart needed."""
        with self._policy_lock:
            policy, self._next_policy = self._next_policy, None
        if policy is not None:
            log.info("policy swapped: %s -> %s", self.policy.version or "random", policy.version)
            self.policy = policy

    def _catch_up_on_model(self) -> None:
        """Once connected, ask which model is current and fetch it if ours differs."""
        while not self.link.connected:
            if self._stop.wait(0.1):
                return
        version = self.models.current_version()
        if version is not None and version != self.policy.version:
            self.models.request(version)

    # -- commands ----------------------------------------------------------------------------
    def _commands_put(self, command: Command) -> None:
        try:
            self._commands.put_nowait(command)
        except queue.Full:
            log.warning("command queue full, dropped %s", command.kind.value)

    def _handle_commands(self) -> None:
        while True:
            try:
                command = self._commands.get_nowait()
            except queue.Empty:
                return
            self.handle(command)

    def handle(self, command: Command) -> None:
        """Apply one coordinator command (called between grasps)."""
        log.info("command %s", command.kind.value)
        if command.kind is CommandKind.START_SESSION:
            if self.robot.docked:
                self.robot.undock()
            self._session = _Session(command.session_id, command.target_grasps, command.ends_at)
            self._save_session()
            self._state = RobotState.COLLECTING
        elif command.kind is CommandKind.STOP_SESSION:
            self._end_session("stopped by coordinator")
        elif command.kind is CommandKind.CHARGE:
            self._end_session("sent to charge")
            self.robot.dock()
            self._state = RobotState.CHARGING
        elif (
            command.kind is CommandKind.MODEL_AVAILABLE
            and command.model_version
            and command.model_version != self.policy.version
        ):
            self.models.request(command.model_version)

    def _end_session(self, why: str) -> None:
        if self._session is not None:
            log.info("session %s ends: %s", self._session.session_id, why)
        self._session = None
        self._save_session()
        self._state = RobotState.CHARGING if self.robot.docked else RobotState.IDLE

    def _resume_after_charge(self) -> None:
        """In --collect mode the agent is its own scheduler: back to work once charged."""
        if (
            self.config.collect
            and self._session is None
            and self._state is RobotState.CHARGING
            and not self._done_collecting()
        ):
            if min(self._battery.base, self._battery.computer) >= self.config.resume_battery:
                self.robot.undock()
                self._session = _Session(None, self._remaining(), None)
                self._state = RobotState.COLLECTING

    def _done_collecting(self) -> bool:
        return self.config.max_episodes is not None and self.collected >= self.config.max_episodes

    def _remaining(self) -> int | None:
        return None if self.config.max_episodes is None else self.config.max_episodes - self.collected

    # -- collection --------------------------------------------------------------------------
    def _may_collect(self) -> bool:
        s = self._session
        assert s is not None
        if min(self._battery.base, self._battery.computer) < self.config.min_battery:
            self._end_session("battery low")
            self.robot.dock()
            self._state = RobotState.CHARGING
            return False
        if s.target is not None and s.done >= s.target:
            self._end_session("target reached")
            return False
        if self._done_collecting():
            # The agent's own cap, whoever started the session: a coordinator's session may ask
            # for more grasps than this agent was told to collect.
            self._end_session(f"--max-episodes ({self.config.max_episodes}) reached")
            return False
        if s.ends_at is not None and self.robot.now() >= s.ends_at:
            self._end_session("time window over")
            return False
        return True

    def _collect_one(self) -> None:
        obs = self.robot.observe()
        if obs.time is None:  # a driver that does not date what it sees: the robot's clock does
            obs = replace(obs, time=self.robot.now())
        choice = self.policy.choose(obs, self.config.robot_id)
        result = self.robot.grasp(choice.u, choice.v, choice.theta_deg)
        episode = self._episode(obs, choice.u, choice.v, choice.angle_bin, choice.theta_deg, result)
        s = self._session
        assert s is not None
        s.done += 1
        self.outbox.put(
            episode.episode_id, encode(episode), session=s.to_json() if s.session_id is not None else None
        )
        self.collected += 1
        self._wake_delivery.set()

    def _episode(self, obs: Observation, u: float, v: float, angle_bin: int, theta: float, result) -> Episode:
        h, w = obs.rgb.shape[:2]
        battery = self.robot.battery()
        truth = None
        if result.executed_uv is not None and result.patch_index is not None:
            truth = GroundTruth(
                executed_u=float(result.executed_uv[0]),
                executed_v=float(result.executed_uv[1]),
                patch_index=result.patch_index,
                executed_world_xyz=result.executed_world_xyz,
            )
        depth = None
        if obs.depth is not None:
            depth = encode_png(np.clip(obs.depth * 1000.0, 0, 65535).astype(np.uint16))
        return Episode(
            episode_id=str(uuid.uuid4()),
            robot_id=self.config.robot_id,
            home_id=self.robot.home_id,
            session_id=self._session.session_id if self._session else None,
            model_version=self.policy.version,
            time=self.robot.now(),
            image_png=encode_png(obs.rgb),
            image_width=w,
            image_height=h,
            depth_png=depth,
            grasp=Grasp(u=u, v=v, theta_deg=theta, angle_bin=angle_bin, world_xyz=result.world_xyz),
            success=result.success,
            battery=Battery(base=_fraction(battery.base), computer=_fraction(battery.computer)),
            base_pose=tuple(float(x) for x in obs.base_pose),
            ground_truth=truth,
        )

    # -- delivery and heartbeats -------------------------------------------------------------
    def _delivery_loop(self) -> None:
        backoff = 0.1
        while not self._stop.is_set():
            pending = self.outbox.oldest(self.config.delivery_window)
            if not pending:
                self._wake_delivery.wait(1.0)
                self._wake_delivery.clear()
                continue
            answers = self.link.deliver([payload for _, payload in pending], self.config.ack_timeout_s)
            failed = None
            for (episode_id, _), answer in zip(pending, answers, strict=True):
                if isinstance(answer, str):
                    failed = failed or answer
                    log.debug("episode %s not acknowledged: %s", episode_id, answer)
                elif answer.status is AckStatus.REJECTED:
                    log.error("episode %s refused by the coordinator: %s", episode_id, answer.reason)
                    self.outbox.refused(
                        episode_id, answer.reason, keep_payload=answer.refusal is not Refusal.NO_CONSENT
                    )
                else:
                    self.outbox.acknowledged(episode_id)
                    self.acknowledged += 1
            if failed is None:
                backoff = 0.1
            else:
                self._stop.wait(backoff)
                backoff = min(backoff * 2, 2.0)

    def _heartbeat_loop(self) -> None:
        while not self.link.connected and not self._stop.wait(0.05):
            pass
        while not self._stop.is_set():
            self._send_heartbeat()
            self._stop.wait(self.config.heartbeat_s)

    def _send_heartbeat(self) -> None:
        self.link.heartbeat(self.status())

    def status(self) -> Heartbeat:
        """What this robot reports now (its heartbeat, and its own metrics)."""
        b = self._battery
        return Heartbeat(
            robot_id=self.config.robot_id,
            time=self._clock,
            battery=Battery(base=_fraction(b.base), computer=_fraction(b.computer)),
            state=self._state,
            home_id=self.robot.home_id,
            session_id=self._session.session_id if self._session else None,
            model_version=self.policy.version,
            docked=self._docked,
            pending_episodes=len(self.outbox),
        )


def _credentials(folder: Path | None) -> tuple[TlsFiles | None, ModelVerifier | None]:
    if folder is None:
        return None, None
    return TlsFiles.from_bundle(folder), ModelVerifier(Path(folder) / "model-signing.pub")


def _fraction(x: float) -> float:
    return float(min(1.0, max(0.0, x)))
