"""The viewer process: subscribes to the fleet over Zenoh (nothing else of the coordinator) and
logs to a Rerun recording. The NMN field comes from the current model, fetched over Zenoh like an
agent fetches it, and is refreshed whenever a promotion is announced."""

from __future__ import annotations

import logging
import tempfile
import threading
from pathlib import Path

import numpy as np
import rerun as rr
import zenoh

from fleet.protocol import Event, Keys, ModelFile, ModelManifest, ProtocolError, decode
from fleet.protocol.session import TlsFiles, zenoh_config
from fleet.viewer.bridge import FleetBridge

log = logging.getLogger("fleet.viewer")
GRID = 6  # NMN arrows on a GRID x GRID lattice of pixel locations


class ViewerService:
    def __init__(
        self,
        recording: rr.RecordingStream,
        connect: list[str],
        fleet_id: str = "default",
        tls: TlsFiles | None = None,
    ) -> None:
        self.keys = Keys(fleet_id)
        self.connect = connect
        self.tls = tls
        self.bridge = FleetBridge(recording, self.keys, correction_field=self._correction_field)
        self._lock = threading.Lock()
        self._policy = None
        self._model_dir = tempfile.TemporaryDirectory(prefix="fleet-viewer-")
        self._entities: list = []

    def __enter__(self) -> ViewerService:
        self.session = zenoh.open(zenoh_config("client", connect=self.connect, tls=self.tls))
        s, k = self.session, self.keys
        self._entities = [
            s.declare_subscriber(
                k.all_robots("heartbeat"),
                lambda x: self._locked(self.bridge.heartbeat_payload, str(x.key_expr), x.payload.to_bytes()),
            ),
            s.declare_subscriber(
                k.all_robots("stored"),
                lambda x: self._locked(self.bridge.episode_payload, str(x.key_expr), x.payload.to_bytes()),
            ),
            s.declare_subscriber(k.all_events, self._event),
            s.liveliness().declare_subscriber(k.all_robots("alive"), self._presence, history=True),
        ]
        threading.Thread(target=self._load_current_model, daemon=True).start()
        return self

    def __exit__(self, *exc: object) -> None:
        for e in self._entities:
            e.undeclare()
        self.session.close()
        self._model_dir.cleanup()

    def _locked(self, fn, *args) -> None:
        with self._lock:
            try:
                fn(*args)
            except Exception:  # the viewer must survive anything a message does to it
                log.exception("viewer failed to log a message")

    def _presence(self, sample: zenoh.Sample) -> None:
        try:
            robot = self.keys.robot_id_of(str(sample.key_expr))
        except ProtocolError:
            return
        self._locked(self.bridge.presence, robot, sample.kind == zenoh.SampleKind.PUT)

    def _event(self, sample: zenoh.Sample) -> None:
        payload = sample.payload.to_bytes()
        self._locked(self.bridge.event_payload, payload)
        try:
            if decode(Event, payload).kind == "model_promoted":
                threading.Thread(target=self._load_current_model, daemon=True).start()
        except ProtocolError:
            pass

    def _load_current_model(self) -> None:
        """Fetch the promoted model over Zenoh; then draw every robot's NMN field with it."""
        from learner.inference import GraspPlanner
        from learner.weights import load, save_received

        try:
            replies = list(self.session.get(self.keys.current_model, timeout=5.0))
            if not replies or replies[0].ok is None:
                return
            version = decode(ModelManifest, replies[0].ok.payload.to_bytes()).version
            replies = list(self.session.get(self.keys.model(version), timeout=60.0))
            if not replies or replies[0].ok is None:
                return
            model_file = decode(ModelFile, replies[0].ok.payload.to_bytes(), max_bytes=512 * 1024 * 1024)
            path = save_received(
                Path(self._model_dir.name), version, model_file.learner_manifest, model_file.weights
            )
            model, _ = load(path, expected_sha256=model_file.manifest.sha256)
            self._policy = GraspPlanner(model, version=version)
            log.info("viewer drawing NMN fields of model %s", version)
            for robot in list(self.bridge.robots):
                self._locked(self.bridge.log_correction, robot)
        except Exception:
            log.exception("viewer could not load the current model")

    def _correction_field(self, rgb: np.ndarray, robot_id: str, now: float) -> tuple[np.ndarray, np.ndarray]:
        policy = self._policy
        h, w = rgb.shape[:2]
        us, vs = np.meshgrid(np.linspace(w * 0.1, w * 0.9, GRID), np.linspace(h * 0.1, h * 0.9, GRID))
        points = np.stack([us.ravel(), vs.ravel()], 1)
        if policy is None:
            return points, np.zeros_like(points)
        return points, policy.expected_shift(rgb, points, robot_id, now=now)
