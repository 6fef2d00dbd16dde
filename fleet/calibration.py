"""Calibrating one robot into the current model (`fleet robots calibrate`; learner/calibrate.py).

The current model plus one robot: its noise parameters fitted on its most recent episodes, every
other weight as it was. The result is registered as a new version (its dataset names the homes
of those episodes too, so forgetting one taints it) and promoted, and the coordinator pushes it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from sqlalchemy.orm import Session, sessionmaker

from fleet.coordinator.errors import RegistryError
from fleet.coordinator.model_registry import ModelRegistry
from fleet.store.export import records
from fleet.versions import new_version
from learner.calibrate import Calibration, calibrate
from learner.evaluate import Evaluator
from learner.inference import EVIDENCE_HI
from learner.weights import load, save

# Fewer grasps than this say too little about a robot's error to fit it.
MIN_EPISODES = 20


@dataclass(frozen=True)
class Calibrated:
    version: str | None  # None: the fit was no better on the held-out newest grasps, not registered
    base_version: str
    report: Calibration
    # Log-loss of the model before and after on the robot's newest grasps, held out of the fit
    # (with `check_share`); None without the check.
    check_logloss: tuple[float, float] | None = None

    @property
    def better(self) -> bool:
        """Whether the fit predicts the robot's newest grasps better (true without a check)."""
        return self.check_logloss is None or self.check_logloss[1] < self.check_logloss[0]


def calibrate_robot(
    sessions: sessionmaker[Session],
    registry: ModelRegistry,
    blob_root: Path,
    models_dir: Path,
    robot_id: str,
    *,
    episodes: int = 200,
    require_consent: bool = True,
    promote: bool = True,
    check_share: float = 0.0,
    require_better: bool = False,
) -> Calibrated:
    """Fit `robot_id` into the promoted model on its last `episodes` episodes; register (and promote) it.

    With `check_share`, the newest share of those episodes is left out of the fit and both models
    are scored on it; the calibrated robot's evidence for correction (learner/evaluate.py,
    `noise_evidence`) is measured there and written into the model's metrics, so that agents
    correct its execution only where it is supported. With `require_better`, a fit that does not
    predict those grasps better than the current model is not registered (a recalibration of a
    robot the model knew must predict what the robot does now better than what it replaces).
    """
    current = registry.current()
    if current is None:
        raise RegistryError("no promoted model to calibrate a robot into")
    recent = list(records(sessions, robots=[robot_id], require_consent=require_consent))[-episodes:]
    if len(recent) < MIN_EPISODES:
        raise RegistryError(
            f"robot {robot_id} has {len(recent)} usable episodes; calibration needs at least {MIN_EPISODES}"
        )
    model, manifest = load(Path(current.path), expected_sha256=current.sha256)
    held = int(len(recent) * check_share)
    fit_on, check_on = (recent[:-held], recent[-held:]) if held else (recent, [])
    calibrated, report = calibrate(model, robot_id, fit_on, blob_root)
    check, evidence = None, {}
    if check_on:
        with Evaluator(blob_root) as judge:  # both judged on crops cut once
            after = judge(calibrated, check_on)
            check = (judge(model, check_on).logloss, after.logloss)
        if require_better and check[1] >= check[0]:  # no better on what the robot does now
            return Calibrated(None, current.version, report, check)
        if robot_id in after.evidence:
            e = after.evidence[robot_id]
            evidence = {f"nmn_evidence/{robot_id}": e.value, f"nmn_evidence_lo/{robot_id}": e.lo}
            evidence[f"{EVIDENCE_HI}{robot_id}"] = e.hi
    version = new_version()
    base = manifest.get("dataset", {})
    dataset = base | {
        "homes": sorted(set(base.get("homes", [])) | {r.home_id for r in recent}),
        "robots": sorted(set(base.get("robots", [])) | {robot_id}),
        "calibrated_robot": robot_id,
        "calibration_episodes": len(recent),
        "calibrated_from": current.version,
    }
    metrics = dict(current.metrics) | {
        "calibration_episodes": float(len(recent)),
        "calibration_loss_before": report.loss_before,
        "calibration_loss_after": report.loss_after,
        "calibration_shift_u_px": report.shift_px[0],
        "calibration_shift_v_px": report.shift_px[1],
    }
    # The robot's earlier evidence no longer describes the calibrated model.
    metrics = {k: v for k, v in metrics.items() if not k.endswith(f"/{robot_id}")} | evidence
    if check is not None:
        metrics |= {"calibration_check_logloss_before": check[0], "calibration_check_logloss_after": check[1]}
    path = save(
        calibrated,
        models_dir,
        version,
        kind=manifest.get("kind", "robust-grasp"),
        metrics=metrics,
        dataset=dataset,
    )
    registry.register(path)
    if promote:
        note = (
            f"{current.version} with {robot_id} calibrated on {len(recent)} episodes "
            f"(mean shift {report.shift_px[0]:+.1f}, {report.shift_px[1]:+.1f} px; "
            f"loss {report.loss_before:.3f} -> {report.loss_after:.3f})"
        )
        registry.promote(version, note=note[:500])
    return Calibrated(version, current.version, report, check)
