"""Calibrating new robots as they arrive: the trainer's small job between retrainings.

When a robot the current model does not know has made `after` grasps, its noise parameters are
fitted into the current model (fleet/calibration.py: seconds, everything else frozen) on a
thread of its own, so the control loop keeps renewing its leases; the next round promotes the
result under the trainer lease, and the model push takes it to the robots. A robot whose fit
failed is not tried again until the next promotion.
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

from fleet.coordinator.registry import Fence, ModelRegistry
from fleet.store.schema import Episode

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
        every_s: float = 30.0,
        require_consent: bool = True,
        on_event: Callable[[str, dict], None] = lambda kind, data: None,
        fence: Fence | None = None,
    ) -> None:
        self.sessions = sessions
        self.registry = registry
        self.data_dir = Path(data_dir)
        self.after = after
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
            counts = db.execute(select(Episode.robot_id, func.count()).group_by(Episode.robot_id)).all()
        due = sorted(
            r
            for r, n in counts
            if n >= self.after and r not in known and (current.version, r) not in self._tried
        )
        if due:
            self._tried.add((current.version, due[0]))
            self._thread = threading.Thread(
                target=self._fit, args=(due[0],), name="fleet-calibrate", daemon=True
            )
            self._thread.start()

    def _fit(self, robot_id: str) -> None:
        from fleet.calibration import calibrate_robot

        try:
            self._done = calibrate_robot(
                self.sessions,
                self.registry,
                self.data_dir / "blobs",
                self.data_dir / "models",
                robot_id,
                episodes=self.after,
                require_consent=self.require_consent,
                promote=False,
            )
        except Exception:  # a failed fit leaves the current model as it is
            log.exception("calibrating %s failed", robot_id)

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
            f"(mean shift {r.shift_px[0]:+.1f}, {r.shift_px[1]:+.1f} px)"
        )
        self.registry.promote(done.version, note=note, fence=self.fence)
        log.info("promoted %s: %s", done.version, note)
        self.on_event("model_promoted", {"version": done.version, "reason": note})
