"""Retraining on a schedule and on data, one training at a time, outside the ingest path.

A training is a separate process (`fleet train ... --baseline <current model>`), so ingest keeps
acknowledging episodes while a model trains. When it finishes, the new model is registered with
its held-out metrics and the current model's on the same held-out episodes, and judged by the
registry's gate.
"""

from __future__ import annotations

import collections
import json
import logging
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from sqlalchemy import func, select
from sqlalchemy.orm import Session, sessionmaker

from fleet.coordinator.model_registry import Fence, ModelRegistry, Verdict
from fleet.store.schema import EpisodeRow
from fleet.versions import new_version

log = logging.getLogger("fleet.retraining")


@dataclass(kw_only=True)
class RetrainConfig:
    # Also retrain every this many seconds (wall clock) when there is new data; None: not on a schedule.
    every_s: float | None = None
    # Retrain when this many new episodes arrived since the last training started; None: never on data.
    after_episodes: int | None = 500
    # No training before the store holds this many episodes.
    min_episodes: int = 200
    # How much lower a new model's held-out log-loss must be than the current one's to be promoted.
    margin: float = 0.0
    # Calibrate a robot the current model does not know into it once it has made this many grasps
    # (seconds, the rest of the model frozen; fleet/coordinator/calibrating.py); None: only by hand,
    # with `fleet robots calibrate`. Needs retraining on.
    calibrate_after: int | None = 200
    # Recalibrate a robot the model knows on its latest `--calibrate-after` grasps each time it has
    # made this many more (a camera that sags, a gripper that wears); the result is promoted only if
    # it predicts the robot's newest, held-out grasps better. 0: never.
    recalibrate_every: int = 0
    # Extra arguments for each `fleet train` run (epochs, backbone, held-out homes...); they replace
    # the default ones. By default cross-fitted in six folds of robots (`--crossfit-folds 6`): over
    # three paper-scale seeds the biased robots' corrected live success then beat the uncorrected
    # and Patch-Grasp's in every seed, which the paper's order did in one (docs/learning.md,
    # sections 26 and 27), for about twice the training time.
    train_args: list[str] = field(
        default_factory=lambda: ["--stage1-epochs", "5", "--stage2-epochs", "25", "--crossfit-folds", "6"]
    )


class Retrainer:
    def __init__(
        self,
        sessions: sessionmaker[Session],
        registry: ModelRegistry,
        data_dir: Path,
        db_url: str,
        config: RetrainConfig,
        *,
        require_consent: bool = True,
        on_event: Callable[[str, dict], None] = lambda kind, data: None,
        fence: Fence | None = None,
        canary: bool = False,
    ) -> None:
        self.sessions = sessions
        # A model that passes the gate goes to a canary first instead of the whole fleet.
        self.canary = canary
        # The trainer lease's check: a verdict is recorded only while this process holds it.
        self.fence = fence
        self.require_consent = require_consent
        # Tainted models a replacement was started for (once each).
        self._replacing: set[str] = set()
        self.registry = registry
        self.data_dir = Path(data_dir)
        self.db_url = db_url
        self.config = config
        self.on_event = on_event
        self._proc: subprocess.Popen | None = None
        self._version: str | None = None
        self._started_at = 0.0
        self._last_start_count = self._episodes_at_last_training()
        self._last_start_time = time.time()
        self.verdicts: list[tuple[str, Verdict]] = []
        # This process's finished and failed trainings and their seconds in all (for /metrics).
        self.runs: collections.Counter[str] = collections.Counter()
        self.run_seconds = 0.0

    @property
    def running(self) -> bool:
        return self._proc is not None

    def tick(self) -> None:
        if self._proc is not None:
            if self._proc.poll() is not None:
                self._finish()
            return
        total = self._episode_count()
        current = self.registry.current()
        if current is not None and current.tainted and current.version not in self._replacing and total > 0:
            # Trained on a forgotten home: replace it now, from what the store still holds.
            self._replacing.add(current.version)
            self.start(reason=f"replace {current.version}, trained on a forgotten home", total=total)
            return
        if total < self.config.min_episodes:
            return
        new = total - self._last_start_count
        c = self.config
        due_on_data = c.after_episodes is not None and new >= c.after_episodes
        due_on_time = c.every_s is not None and new > 0 and time.time() - self._last_start_time >= c.every_s
        if due_on_data or due_on_time:
            self.start(reason="data" if due_on_data else "schedule", total=total)

    def start(self, reason: str = "command", total: int | None = None) -> str:
        """Start a training now (if none runs); returns its model version."""
        if self._proc is not None:
            return self._version
        self._version = new_version()
        self._last_start_count = total if total is not None else self._episode_count()
        self._last_start_time = self._started_at = time.time()
        models = self.data_dir / "models"
        models.mkdir(parents=True, exist_ok=True)
        args = [
            sys.executable,
            "-m",
            "fleet",
            "train",
            "--db",
            self.db_url,
            "--data-dir",
            str(self.data_dir),
            "--out",
            str(models),
            "--version",
            self._version,
            *self.config.train_args,
        ]
        if not self.require_consent:
            args.append("--no-require-consent")
        current = self.registry.current()
        if current is not None:
            args += ["--baseline", current.path]
        log_file = open(models / f"{self._version}.log", "wb")
        self._proc = subprocess.Popen(args, stdout=log_file, stderr=subprocess.STDOUT)
        log_file.close()
        log.info(
            "training %s started (%s; %d episodes in the store)",
            self._version,
            reason,
            self._last_start_count,
        )
        self.on_event(
            "training_started",
            {"version": self._version, "reason": reason, "episodes": self._last_start_count},
        )
        return self._version

    def _finish(self) -> None:
        proc, version = self._proc, self._version
        self._proc = None
        manifest = self.data_dir / "models" / f"{version}.json"
        took = time.time() - self._started_at
        failed = proc.returncode != 0 or not manifest.exists()
        self.runs["failed" if failed else "finished"] += 1
        self.run_seconds += took
        if failed:
            log.error(
                "training %s failed (exit %s); see %s", version, proc.returncode, manifest.with_suffix(".log")
            )
            self.on_event("training_failed", {"version": version, "exit": proc.returncode})
            return
        self.registry.register(manifest)
        verdict = self.registry.judge(version, self.config.margin, fence=self.fence, canary=self.canary)
        self.verdicts.append((version, verdict))
        metrics = json.loads(manifest.read_text()).get("metrics", {})
        outcome = "promoted" if verdict.promoted else "to a canary" if verdict.canary else "not promoted"
        log.info(
            "training %s finished in %.0fs: %s; %s: %s",
            version,
            took,
            {k: round(v, 3) for k, v in metrics.items() if "/" not in k},
            outcome,
            verdict.reason,
        )
        self.on_event("training_finished", {"version": version, "seconds": took, "metrics": metrics})
        self.on_event(
            "model_promoted" if verdict.promoted else "model_canary" if verdict.canary else "model_rejected",
            {"version": version, "reason": verdict.reason},
        )

    def stop(self) -> None:
        if self._proc is not None and self._proc.poll() is None:
            self._proc.terminate()
            self._proc.wait(timeout=30)
        self._proc = None

    def _episode_count(self) -> int:
        with self.sessions() as db:
            return db.scalar(select(func.count()).select_from(EpisodeRow))

    def _episodes_at_last_training(self) -> int:
        models = self.registry.list()
        if not models:
            return 0
        return max(int(m.manifest.get("dataset", {}).get("store_episodes", 0)) for m in models)
