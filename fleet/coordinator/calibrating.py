"""Calibrating robots as they arrive and as they drift: the trainer's small job between retrainings.

When a robot the current model does not know has made `after` grasps, its noise parameters are
fitted into the current model (fleet/calibration.py: seconds, everything else frozen) on a
thread of its own, so the control loop keeps renewing its leases; the next round promotes the
result under the trainer lease, and the model push takes it to the robots. A robot whose fit
failed is not tried again until the next promotion.

The newest fifth of the grasps is held out of every fit: the calibrated robot's evidence for
run-time correction is measured there (agents correct only where it is supported). With
`recalibrate_every`, a robot the model knows is fitted again on its latest `after` grasps each
time it has made that many more (a camera that sags, a gripper that wears), and the result is
promoted only if it predicts those held-out grasps better than the current model. The counts
live in memory: a restarted coordinator starts again.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from sqlalchemy import func, select
from sqlalchemy.orm import Session, sessionmaker

from fleet.coordinator.model_registry import Fence, ModelRegistry
from fleet.store.schema import EpisodeRow

if TYPE_CHECKING:  # the learner (and torch, 400 MB) is imported only when a robot is calibrated
    from fleet.calibration import Calibrated

log = logging.getLogger("fleet.calibrating")


class Calibrator:
    def __init__(
        self,
        sessions: sessionmaker[Session],
        registry: ModelRegistry,
        data_dir: Path,
        *,
        after: int = 200,
        recalibrate_every: int = 0,
        every_s: float = 10.0,
        require_consent: bool = True,
        on_event: Callable[[str, dict], None] = lambda kind, data: None,
        fence: Fence | None = None,
    ) -> None:
        self.sessions = sessions
        self.registry = registry
        self.data_dir = Path(data_dir)
        self.after = after
        self.recalibrate_every = recalibrate_every
        self._grasps_at_fit: dict[
            str, int
        ] = {}  # robot -> its episode count when last fitted (or first seen)
        self.every_s = every_s
        self.require_consent = require_consent
        self.on_event = on_event
        self.fence = fence
        self._thread: threading.Thread | None = None
        self._done: Calibrated | None = None
        self._tried: set[tuple[str, str]] = set()  # (base version, robot) fitted or failed
        self._last_check = -float("inf")

    def tick(self) -> None:
        if self._thread is not None:
            if self._thread.is_alive():
                return
            self._thread = None
            if self._done is not None:
                self._promote(self._done)
                self._done = None
            return
        if time.monotonic() - self._last_check < self.every_s:
            return
        self._last_check = time.monotonic()
        current = self.registry.current()
        if current is None:
            return
        known = set(current.manifest.get("config", {}).get("robot_ids", []))
        with self.sessions() as db:
            counts = db.execute(select(EpisodeRow.robot_id, func.count()).group_by(EpisodeRow.robot_id)).all()
        due = sorted(
            r
            for r, n in counts
            if n >= self.after and r not in known and (current.version, r) not in self._tried
        )
        recheck = False
        if not due and self.recalibrate_every:
            for r, n in counts:
                self._grasps_at_fit.setdefault(r, n)
            due = sorted(
                r for r, n in counts if r in known and n - self._grasps_at_fit[r] >= self.recalibrate_every
            )
            recheck = True
        if due:
            self._tried.add((current.version, due[0]))
            self._grasps_at_fit[due[0]] = dict(counts)[due[0]]
            self._thread = threading.Thread(
                target=self._fit, args=(due[0], recheck), name="fleet-calibrate", daemon=True
            )
            self._thread.start()

    def _fit(self, robot_id: str, recheck: bool) -> None:
        from fleet.calibration import calibrate_robot

        try:
            done = calibrate_robot(
                self.sessions,
                self.registry,
                self.data_dir / "blobs",
                self.data_dir / "models",
                robot_id,
                episodes=self.after,
                require_consent=self.require_consent,
                promote=False,
                check_share=0.2,
                require_better=recheck,
            )
        except Exception:  # a failed fit leaves the current model as it is
            log.exception("calibrating %s failed", robot_id)
            return
        if done.version is None:
            before, after = done.check_logloss or (float("nan"), float("nan"))
            log.info(
                "recalibrating %s: no better on its newest grasps (%.4f -> %.4f)", robot_id, before, after
            )
            return
        self._done = done

    def _promote(self, done: Calibrated) -> None:
        current = self.registry.current()
        if current is None or current.version != done.base_version:
            log.info(
                "calibration %s of %s dropped: the current model changed meanwhile",
                done.version,
                done.report.robot_id,
            )
            return
        r = done.report
        note = (
            f"{done.base_version} with {r.robot_id} calibrated on {r.episodes} episodes "
            f"(mean shift {r.shift_px[0]:+.1f}, {r.shift_px[1]:+.1f} px"
        )
        if done.check_logloss is not None:
            note += (
                f"; log-loss on its newest grasps {done.check_logloss[0]:.4f} -> {done.check_logloss[1]:.4f}"
            )
        note += ")"
        self.registry.promote(done.version, note=note, fence=self.fence)
        log.info("promoted %s: %s", done.version, note)
        self.on_event("model_promoted", {"version": done.version, "reason": note})
