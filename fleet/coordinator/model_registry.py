"""The model registry: every trained model with its metrics; one of them promoted at a time.

A candidate is promoted only if it does better than a constant on its held-out episodes (AUC
clear of 0.5, log-loss below the base-rate predictor's), ranks them better than the untrained
network its training started from, and beats the current model on the same
episodes by `margin`: its held-out log-loss must be lower by at least that much. (Log-loss rather
than accuracy: with success rates of 20-40%, models that differ in how well they rank grasps often
tie on accuracy at the majority class; log-loss still tells them apart.) `promote` and `rollback`
are also what an operator runs (`fleet models promote|rollback`); the coordinator notices the
change and pushes the weights. With a canary (`--canary SHARE`), a model that passes goes to a share
of the robots first and is promoted only once it has proved itself live there (canary_rollout.py).
A model trained on a home that was since forgotten is tainted: it is never promoted again, and
while it is the current one, any model trained without that home that shows learning (the same
`learning_gate` as every candidate's) replaces it (until one does, it stays current and `fleet
status` warns of it; `fleet models rollback` takes an earlier one at once); so does any such
model while the current one is in a weight format older than this Fleet loads (after an upgrade).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from sqlalchemy import func, select
from sqlalchemy.orm import Session, sessionmaker

from fleet.coordinator.errors import RegistryError
from fleet.protocol.signing import ModelSigner
from fleet.store.database import lock_for_writing
from fleet.store.schema import ForgetRecord, Model

GATE_METRIC = "heldout_logloss"  # lower is better
# A lease's check, run inside the transaction of a write made under it (fleet/store/leases.py).
Fence = Callable[[Session], None]


def learning_gate(metrics: dict[str, float]) -> str | None:
    """Why a model with these held-out metrics shows no learning; None if it does.

    It must predict held-out grasps better than the base-rate predictor (log-loss below the
    constant's at the held-out success rate), rank them better than chance (AUC above 0.5, its
    95% interval clear of it), and rank them better than the network its training started from
    (the paired AUC difference's interval above zero). The last, because a random network ranks
    grasps well wherever the outcome shows plainly in the image: there, one trained on shuffled
    labels learnt the base rate alone and passed the first two (docs/learning.md, section 23).
    """
    auc, auc_lo, ll, base = (
        metrics.get(k) for k in ("heldout_auc", "heldout_auc_lo", "heldout_logloss", "heldout_base_logloss")
    )
    if auc is None or auc_lo is None or ll is None or base is None:
        return "no held-out AUC and base-rate log-loss to judge it by"
    if not ll < base:
        return f"held-out log-loss {ll:.3f} is not below the base-rate predictor's {base:.3f}"
    if not auc_lo > 0.5:
        return f"held-out AUC {auc:.3f} (95% interval from {auc_lo:.3f}) is not clear of chance (0.5)"
    gain, gain_lo = metrics.get("heldout_auc_vs_untrained"), metrics.get("heldout_auc_vs_untrained_lo")
    if gain is None or gain_lo is None:
        return "no held-out comparison with the untrained network its training started from"
    if not gain_lo > 0:
        return (
            f"held-out AUC {auc:.3f} is not clear of the untrained network's "
            f"{metrics.get('untrained_heldout_auc', float('nan')):.3f} "
            f"(difference {gain:+.3f}, 95% interval from {gain_lo:+.3f})"
        )
    return None


def describe(metrics: dict[str, float]) -> str:
    """The held-out figures a note gives: log-loss beside the base rate's, AUC with its interval."""
    return (
        f"held-out log-loss {metrics['heldout_logloss']:.3f} "
        f"vs base rate {metrics['heldout_base_logloss']:.3f}, "
        f"AUC {metrics['heldout_auc']:.3f} [{metrics['heldout_auc_lo']:.3f}, "
        f"{metrics.get('heldout_auc_hi', float('nan')):.3f}] "
        f"({metrics.get('heldout_auc_vs_untrained', float('nan')):+.3f} over the untrained network) "
        f"on {int(metrics.get('heldout_n', 0))}"
    )


@dataclass(frozen=True)
class Verdict:
    promoted: bool
    reason: str
    # Passed the gate, and goes to a canary first (fleet/coordinator/canary_rollout.py).
    canary: bool = False
    # A replacement the fleet needs at once (the current model is tainted or no longer loads): no canary.
    urgent: bool = False


def next_promotion_seq(db: Session) -> int:
    """The next number of the fleet's promotion records (promotions, rollbacks, canary records); call
    it first in the transaction that takes it: the numbers are taken one at a time."""
    lock_for_writing(db, exclusive=True)
    return (db.scalar(select(func.max(Model.promotion_seq))) or 0) + 1


class ModelRegistry:
    def __init__(self, sessions: sessionmaker[Session], signer: ModelSigner | None = None) -> None:
        self.sessions = sessions
        # Signs each model as it is registered, so what agents load is what the trainer wrote.
        self.signer = signer

    def register(self, manifest_path: Path) -> Model:
        """Record a trained model (from the learner's manifest) as a candidate, signed if we can."""
        text = Path(manifest_path).read_text()
        manifest = json.loads(text)
        signature = self.signer.sign(manifest["version"], manifest["sha256"], text) if self.signer else None
        with self.sessions.begin() as db:
            # A training that started before a home was forgotten registers after it: the taint
            # is decided by the homes the model was trained on, here as at the forget.
            trained_on = manifest.get("dataset", {}).get("homes") or []
            forgotten = (
                sorted(
                    set(
                        db.scalars(
                            select(ForgetRecord.home_id).where(
                                ForgetRecord.reason == "forget", ForgetRecord.home_id.in_(trained_on)
                            )
                        )
                    )
                )
                if trained_on
                else []
            )
            row = Model(
                version=manifest["version"],
                created_at=manifest["created_at"],
                sha256=manifest["sha256"],
                path=str(Path(manifest_path).resolve()),
                manifest=manifest,
                metrics=manifest.get("metrics", {}),
                episodes_used=int(manifest.get("dataset", {}).get("episodes", 0)),
                status="candidate",
                signature=signature,
                tainted=bool(forgotten),
                taint_note=f"trained on home {', '.join(forgotten)}, forgotten before it was registered"
                if forgotten
                else "",
            )
            db.merge(row)
        return row

    def current(self) -> Model | None:
        with self.sessions() as db:
            return db.scalars(select(Model).where(Model.status == "promoted")).first()

    def get(self, version: str) -> Model:
        with self.sessions() as db:
            row = db.get(Model, version)
        if row is None:
            raise RegistryError(f"no model {version!r}")
        return row

    def list(self) -> list[Model]:
        with self.sessions() as db:
            return list(db.scalars(select(Model).order_by(Model.created_at)))

    def judge(
        self, version: str, margin: float, fence: Fence | None = None, *, canary: bool = False
    ) -> Verdict:
        """Promote the candidate if it shows learning and beats the current model; reject it otherwise.

        Every candidate, the first one and any replacement included, must first beat the
        base-rate predictor and its own untrained network on its held-out episodes
        (`learning_gate`). Then it replaces a tainted or outdated current model outright;
        otherwise its log-loss must be below the current model's on the same episodes by
        `margin`. With `canary`, a model that passes and would replace a current one in good
        standing goes to a canary first (status "canary"). `fence` (the trainer lease's) runs in
        the transaction that records the verdict: a trainer that lost its lease records nothing.
        """
        candidate = self.get(version)
        current = self.current()
        verdict = self._verdict(candidate, current, margin)
        if verdict.promoted and canary and current is not None and not verdict.urgent:
            self._set_status(version, "canary", f"passed the offline gate: {verdict.reason}", fence)
            return Verdict(False, verdict.reason, canary=True)
        if verdict.promoted:
            self.promote(version, note=verdict.reason, fence=fence)
        else:
            self._set_status(version, "rejected", verdict.reason, fence)
        return verdict

    @staticmethod
    def _verdict(candidate: Model, current: Model | None, margin: float) -> Verdict:
        m = candidate.metrics
        if candidate.tainted:
            return Verdict(False, candidate.taint_note)
        refusal = learning_gate(m)
        if refusal is not None:
            return Verdict(False, refusal)
        figures = describe(m)
        if current is None:
            return Verdict(True, f"first model; {figures}")
        if current.tainted:  # a forgotten home's data must leave service, whatever it scored
            return Verdict(True, f"replaces {current.version} ({current.taint_note}); {figures}", urgent=True)
        if m.get("baseline_outdated"):
            return Verdict(
                True,
                (
                    f"replaces {current.version} "
                    f"(its weights are in a format this Fleet no longer loads); {figures}"
                ),
                urgent=True,
            )
        mine, theirs = m.get(GATE_METRIC), m.get(f"baseline_{GATE_METRIC}")
        if mine is None or theirs is None:
            return Verdict(False, "no held-out comparison with the current model")
        if mine < theirs - margin:
            return Verdict(True, f"{figures}; {current.version}: {theirs:.3f}")
        return Verdict(
            False,
            f"{GATE_METRIC} {mine:.3f} is not below {theirs:.3f} of {current.version} by {margin}; {figures}",
        )

    def promote(
        self, version: str, note: str = "by command", *, kind: str = "promote", fence: Fence | None = None
    ) -> None:
        """Make `version` current, under the next promotion number (signed where we hold the key;
        otherwise the coordinator signs the record when it first serves it)."""
        with self.sessions.begin() as db:
            seq = next_promotion_seq(db)
            row = db.get(Model, version)
            if row is None:
                raise RegistryError(f"no model {version!r}")
            if row.tainted:
                raise RegistryError(
                    f"model {version} is tainted ({row.taint_note}): it is never promoted again"
                )
            for old in db.scalars(select(Model).where(Model.status == "promoted")):
                old.status = "retired"
            row.status = "promoted"
            row.promoted_at = time.time()
            row.note = note
            row.promotion_seq = seq
            row.promotion_kind = kind
            row.promotion_signature = (
                self.signer.sign_promotion(version, row.sha256, row.promotion_seq, kind)
                if self.signer
                else None
            )
            if fence is not None:
                fence(db)

    def sign_promotion(self, row: Model) -> Model:
        """The promoted row with its promotion record signed (by this process's key), stored."""
        if self.signer is None or row.promotion_signature or row.promotion_seq is None:
            return row
        signature = self.signer.sign_promotion(
            row.version, row.sha256, row.promotion_seq, row.promotion_kind or "promote"
        )
        with self.sessions.begin() as db:
            stored = db.get(Model, row.version)
            if stored is not None and stored.promotion_seq == row.promotion_seq:
                stored.promotion_signature = signature
        row.promotion_signature = signature
        return row

    def rollback(self, version: str | None = None) -> str:
        """Promote `version`, or the model promoted before the current one; returns the version."""
        if version is None:
            earlier = [
                m
                for m in self.list()
                if m.status == "retired" and m.promoted_at is not None and not m.tainted
            ]
            if not earlier:
                raise RegistryError("no earlier promoted model to roll back to")
            version = max(earlier, key=lambda m: m.promoted_at).version
        self.promote(version, note="rollback", kind="rollback")
        return version

    def _set_status(self, version: str, status: str, note: str, fence: Fence | None = None) -> None:
        with self.sessions.begin() as db:
            row = db.get(Model, version)
            row.status = status
            row.note = note[:500]
            if fence is not None:
                fence(db)
