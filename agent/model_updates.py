"""Fetching a promoted model from the coordinator, verifying it, and loading it off the grasp loop.

The weights arrive as a reply to `models/<version>`; their sha256 must match the manifest, and
where the agent holds the fleet's public signing key the manifest's signature must verify, before
anything is written; the learner checks the hash again when it loads the safetensors file (which
never unpickles). Whatever fails, the agent keeps the policy it has.

Each served model carries its promotion record (number, kind, signature). The agent keeps the
number of the last record it accepted (`promotion.json` in its model folder, so a restart keeps
it) and refuses any record numbered below it: a replayed old model is a downgrade. A rollback is a
new promotion, with a higher number, and is taken.

A canary record (kind "canary") authorizes a model that passed the offline gate for the robots it
names alone: taken only by a robot whose id is in its list, its signature covering the list. It
is numbered from the same counter, so the same rule refuses it once the canary is decided and a
later record was taken.
"""

from __future__ import annotations

import hashlib
import json
import logging
import threading
from collections.abc import Callable
from pathlib import Path

from agent.learned_policy import LearnedPolicy
from agent.link import AgentLink
from fleet.protocol import ModelFile, ModelManifest, ProtocolError, decode
from fleet.protocol.errors import SignatureError
from fleet.protocol.signing import ModelVerifier
from learner.weights import save_received

log = logging.getLogger("fleet.agent.models")

MAX_MODEL_BYTES = 512 * 1024 * 1024


class ModelUpdater:
    def __init__(
        self,
        link: AgentLink,
        folder: Path,
        on_ready: Callable[[LearnedPolicy], None],
        *,
        epsilon: float = 0.2,
        correct_execution: bool = True,
        verifier: ModelVerifier | None = None,
        robot_id: str | None = None,
    ) -> None:
        self.link = link
        # Which robot this is: a canary record is taken only by a robot it names (None: none is).
        self.robot_id = robot_id
        # None: models are accepted unsigned (a fleet without credentials, on loopback).
        self.verifier = verifier
        self.folder = Path(folder)
        self.on_ready = on_ready
        self.epsilon = epsilon
        self.correct_execution = correct_execution
        self._busy = threading.Lock()
        self.failures = 0
        self._record = self.folder / "promotion.json"

    @property
    def accepted_seq(self) -> int:
        """The promotion number of the model this robot last accepted (0: none yet)."""
        try:
            return int(json.loads(self._record.read_text())["seq"])
        except (FileNotFoundError, ValueError, KeyError, TypeError):
            return 0

    @property
    def busy(self) -> bool:
        """A fetch is running (a loaded model is handed to on_ready before it ends)."""
        return self._busy.locked()

    def request(self, version: str) -> None:
        """Fetch and load `version` in the background, unless a fetch is already running."""
        if self._busy.acquire(blocking=False):
            threading.Thread(
                target=self._fetch, args=(version,), name="fleet-agent-model", daemon=True
            ).start()

    def current_version(self, timeout_s: float = 5.0) -> str | None:
        """The promoted model's version, asked of the coordinator (None if none or no answer)."""
        for reply in self.link.get(self.link.keys.current_model, timeout_s):
            if reply.ok is not None:
                try:
                    return decode(ModelManifest, reply.ok.payload.to_bytes()).version
                except ProtocolError:
                    return None
        return None

    def _fetch(self, version: str) -> None:
        try:
            policy = self._download_and_load(version)
            if policy is not None:
                self.on_ready(policy)
        except Exception:  # anything at all: keep the old policy
            self.failures += 1
            log.exception("loading model %s failed; keeping the current policy", version)
        finally:
            self._busy.release()

    def _download_and_load(self, version: str) -> LearnedPolicy | None:
        replies = self.link.get(self.link.keys.model(version), 60.0)
        if not replies or replies[0].ok is None:
            why = replies[0].err.payload.to_string() if replies else "no answer"
            log.warning("model %s not fetched: %s", version, why)
            self.failures += 1
            return None
        model = decode(ModelFile, replies[0].ok.payload.to_bytes(), max_bytes=MAX_MODEL_BYTES)
        actual = hashlib.sha256(model.weights).hexdigest()
        if actual != model.manifest.sha256:
            log.error(
                "model %s refused: weights hash %s... does not match the manifest's %s...",
                version,
                actual[:12],
                model.manifest.sha256[:12],
            )
            self.failures += 1
            return None
        refusal = self.refusal(version, model)
        if refusal is not None:
            log.error("model %s refused: %s", version, refusal)
            self.failures += 1
            return None
        learner_manifest = save_received(self.folder, version, model.learner_manifest, model.weights)
        policy = LearnedPolicy(
            learner_manifest,
            expected_sha256=model.manifest.sha256,
            epsilon=self.epsilon,
            correct_execution=self.correct_execution,
        )
        self.accept(model.manifest)
        log.info(
            "model %s loaded (promotion %d, %s)",
            version,
            model.manifest.promotion_seq,
            model.manifest.promotion_kind,
        )
        return policy

    def accept(self, manifest: ModelManifest) -> None:
        """Record the promotion this robot now runs: nothing older is taken from here on."""
        self.folder.mkdir(mode=0o700, parents=True, exist_ok=True)
        self._record.write_text(
            json.dumps(
                {"seq": manifest.promotion_seq, "version": manifest.version, "kind": manifest.promotion_kind}
            )
        )

    def refusal(self, version: str, model: ModelFile) -> str | None:
        """Why this model must not be loaded (signatures, promotion record), or None."""
        m = model.manifest
        if m.version != version:
            return f"the reply is for model {m.version}"
        if m.promotion_seq is None or m.promotion_kind is None:
            return "it carries no promotion record"
        canary = m.promotion_kind == "canary"
        if canary and self.robot_id not in (m.canary_robots or ()):
            return (
                f"its canary record is for {', '.join(m.canary_robots or ()) or 'no robot'}, not this robot"
            )
        if self.verifier is not None:
            try:
                self.verifier.verify(m.signature, version, m.sha256, model.learner_manifest)
                if canary:
                    self.verifier.verify_canary(
                        m.promotion_signature, version, m.sha256, m.promotion_seq, m.canary_robots
                    )
                else:
                    self.verifier.verify_promotion(
                        m.promotion_signature, version, m.sha256, m.promotion_seq, m.promotion_kind
                    )
            except SignatureError as exc:
                return str(exc)
        if m.promotion_seq < self.accepted_seq:
            return (
                f"its promotion record ({m.promotion_seq}) "
                f"is older than the one this robot runs ({self.accepted_seq}): a downgrade"
            )
        return None
