"""Fetching a promoted model from the coordinator, verifying it, and loading it off the grasp loop.

The weights arrive as a reply to `models/<version>`; their sha256 must match the manifest, and
where the agent holds the fleet's public signing key the manifest's signature must verify, before
anything is written; the learner checks the hash again when it loads the safetensors file (which
never unpickles). Whatever fails, the agent keeps the policy it has.
"""

from __future__ import annotations

import hashlib
import logging
import threading
from collections.abc import Callable
from pathlib import Path

from agent.learned_policy import LearnedPolicy
from agent.link import AgentLink
from fleet.protocol import ModelFile, ModelManifest, ProtocolError, decode
from fleet.protocol.signing import ModelVerifier, SignatureError
from learner.weights import save_received

log = logging.getLogger("fleet.agent.models")

MAX_MODEL_BYTES = 512 * 1024 * 1024


class ModelUpdater:
    def __init__(self, link: AgentLink, folder: Path, on_ready: Callable[[LearnedPolicy], None], *, epsilon: float = 0.2, correct_execution: bool = True, verifier: ModelVerifier | None = None) -> None:
        self.link = link
        # None: models are accepted unsigned (a fleet without credentials, on loopback).
        self.verifier = verifier
        self.folder = Path(folder)
        self.on_ready = on_ready
        self.epsilon = epsilon
        self.correct_execution = correct_execution
        self._busy = threading.Lock()
        self.failures = 0

    @property
    def busy(self) -> bool:
        """A fetch is running (a loaded model is handed to on_ready before it ends)."""
        return self._busy.locked()

    def request(self, version: str) -> None:
        """Fetch and load `version` in the background, unless a fetch is already running."""
        if self._busy.acquire(blocking=False):
            threading.Thread(target=self._fetch, args=(version,), name="fleet-agent-model", daemon=True).start()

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
            log.error("model %s refused: weights hash %s... does not match the manifest's %s...", version, actual[:12], model.manifest.sha256[:12])
            self.failures += 1
            return None
        if self.verifier is not None:
            try:
                self.verifier.verify(model.manifest.signature, version, model.manifest.sha256, model.learner_manifest)
            except SignatureError as exc:
                log.error("model %s refused: %s", version, exc)
                self.failures += 1
                return None
        learner_manifest = save_received(self.folder, version, model.learner_manifest, model.weights)
        policy = LearnedPolicy(learner_manifest, expected_sha256=model.manifest.sha256, epsilon=self.epsilon, correct_execution=self.correct_execution)
        log.info("model %s loaded", version)
        return policy
