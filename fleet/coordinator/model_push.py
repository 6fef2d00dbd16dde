"""Serving model weights to agents and telling them when a new one is promoted.

`models/current` answers with the promoted model's manifest; `models/<version>` with the manifest
and the weight file, for the promoted model and a running canary's model only: a rejected, retired
or tainted model is never served, and each served manifest carries its signed promotion record, so
an agent can refuse to go back to an older one (a replay); a canary's record names its robots, and
any other robot refuses it (fleet/protocol/signing.py). Weight files are read on a worker thread,
not in Zenoh's callback. Pushing is level-triggered: every few seconds, any online robot whose
heartbeat reports another version than its own (the canary's model for a canary robot, the current
model for every other) is told (again) that it is available, so an agent that was offline or
missed the message catches up when it returns.
"""

from __future__ import annotations

import logging
import time
import uuid
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import zenoh
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from fleet.coordinator.canary_rollout import running_canary
from fleet.coordinator.model_registry import ModelRegistry
from fleet.protocol import Command, CommandKind, Keys, ModelFile, ModelManifest, encode
from fleet.protocol.keys import CURRENT
from fleet.store.schema import Model, RobotRow

log = logging.getLogger("fleet.models")


def wire_manifest(row: Model, canary_robots: list[str] | None = None) -> ModelManifest:
    m = row.manifest
    dataset = {k: v for k, v in m.get("dataset", {}).items() if k != "curves"}
    return ModelManifest(
        version=row.version,
        sha256=row.sha256,
        size_bytes=int(m["size_bytes"]),
        created_at=float(m["created_at"]),
        backbone=m["backbone"],
        config=m["config"],
        metrics={k: float(v) for k, v in row.metrics.items()},
        dataset=dataset,
        signature=row.signature,
        promotion_seq=row.promotion_seq,
        promotion_kind=row.promotion_kind,
        promotion_signature=row.promotion_signature,
        canary_robots=list(canary_robots) if canary_robots is not None else None,
    )


class ModelServer:
    def __init__(
        self, sessions: sessionmaker[Session], keys: Keys, registry: ModelRegistry, *, repush_s: float = 5.0
    ) -> None:
        self.sessions = sessions
        self.keys = keys
        self.registry = registry
        self.repush_s = repush_s
        self._last_push: dict[tuple[str, str], float] = {}
        self.pushes = 0
        self._pool = ThreadPoolExecutor(2, thread_name_prefix="fleet-models")

    def close(self) -> None:
        self._pool.shutdown(wait=True)

    def on_query(self, query: zenoh.Query) -> None:
        """Zenoh callback: answer on a worker thread (a weight file can take a while to read)."""
        try:
            self._pool.submit(self._answer, query)
        except RuntimeError:  # shutting down
            query.drop()

    def _answer(self, query: zenoh.Query) -> None:
        version = str(query.key_expr).rsplit("/", 1)[-1]
        try:
            current = self.registry.current()
            if current is None:
                query.reply_err(b"no model promoted yet")
                return
            current = self.registry.sign_promotion(current)
            if version == CURRENT:
                query.reply(query.key_expr, encode(wire_manifest(current)))
                return
            canary = running_canary(self.sessions)
            if canary is not None and version == canary.version:
                row = self.registry.get(version)
                manifest = wire_manifest(row, list(canary.robots))
            elif version == current.version:
                row, manifest = current, wire_manifest(current)
            else:
                why = f"model {version} is not the promoted one ({current.version}); only that is served"
                query.reply_err(why.encode())
                return
            path = Path(row.path)
            weights = (path.parent / row.manifest["weights"]).read_bytes()
            query.reply(
                query.key_expr,
                encode(ModelFile(manifest=manifest, learner_manifest=path.read_text(), weights=weights)),
            )
        except Exception as exc:  # a broken file must not kill the queryable
            log.exception("serving model %s failed", version)
            query.reply_err(f"cannot serve model {version}: {exc}".encode())
        finally:
            query.drop()

    def tick(self, session: zenoh.Session, now: float | None = None) -> None:
        """Tell every online robot on another version than its own that its model is available."""
        current = self.registry.current()
        if current is None:
            return
        canary = running_canary(self.sessions)
        now = now or time.monotonic()
        with self.sessions() as db:
            robots = [
                (r.robot_id, r.model_version)
                for r in db.scalars(select(RobotRow).where(RobotRow.online.is_(True)))
            ]
        for robot_id, version in robots:
            wanted = canary.version if canary is not None and robot_id in canary.robots else current.version
            if version == wanted:
                continue
            key = (robot_id, wanted)
            if now - self._last_push.get(key, -1e9) < self.repush_s:
                continue
            self._last_push[key] = now
            command = Command(
                command_id=uuid.uuid4().hex,
                robot_id=robot_id,
                kind=CommandKind.MODEL_AVAILABLE,
                time=time.time(),
                model_version=wanted,
            )
            session.put(self.keys.commands(robot_id), encode(command))
            self.pushes += 1
            log.info(
                "told %s that model %s is available (it runs %s)", robot_id, wanted, version or "no model"
            )
