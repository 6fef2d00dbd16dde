"""The coordinator's tables (SQLAlchemy 2.x declarative).

Episodes hold metadata and the sha256 of their images; the image bytes live in the blob store.
Robots hold their latest reported state; battery readings keep the time series.
"""

from __future__ import annotations

from sqlalchemy import JSON, Boolean, Float, Index, Integer, String, false
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column


class Base(DeclarativeBase):
    pass


class Home(Base):
    __tablename__ = "homes"
    home_id: Mapped[str] = mapped_column(String(64), primary_key=True)
    name: Mapped[str] = mapped_column(String(200), default="")
    created_at: Mapped[float] = mapped_column(Float)
    notes: Mapped[str] = mapped_column(String(2000), default="")
    # When the owner allows collection: [[weekday 0-6 or null for every day, start hour, end hour], ...]
    # in the home's time zone; null: always open.
    hours: Mapped[list | None] = mapped_column(JSON, nullable=True)
    timezone: Mapped[str] = mapped_column(String(64), default="UTC")
    # The owner's consent (fleet/store/consent.py): who, when, what for ["collect", "train"], until when.
    consent_by: Mapped[str | None] = mapped_column(String(200), nullable=True)
    consent_at: Mapped[float | None] = mapped_column(Float, nullable=True)
    consent_scope: Mapped[list | None] = mapped_column(JSON, nullable=True)
    consent_expires: Mapped[float | None] = mapped_column(Float, nullable=True)
    consent_withdrawn_at: Mapped[float | None] = mapped_column(Float, nullable=True)
    # Episodes older than this are deleted (None: kept).
    retention_days: Mapped[float | None] = mapped_column(Float, nullable=True)


class RobotRow(Base):
    __tablename__ = "robots"
    robot_id: Mapped[str] = mapped_column(String(64), primary_key=True)
    home_id: Mapped[str | None] = mapped_column(String(64), nullable=True)
    online: Mapped[bool] = mapped_column(Boolean, default=False)
    state: Mapped[str] = mapped_column(String(32), default="offline")
    battery_base: Mapped[float | None] = mapped_column(Float, nullable=True)
    battery_computer: Mapped[float | None] = mapped_column(Float, nullable=True)
    model_version: Mapped[str | None] = mapped_column(String(64), nullable=True)
    session_id: Mapped[str | None] = mapped_column(String(64), nullable=True)
    docked: Mapped[bool] = mapped_column(Boolean, default=False)
    pending_episodes: Mapped[int] = mapped_column(Integer, default=0)
    last_heartbeat: Mapped[float | None] = mapped_column(Float, nullable=True)  # fleet clock
    last_seen: Mapped[float | None] = mapped_column(Float, nullable=True)  # coordinator wall clock
    first_seen: Mapped[float] = mapped_column(Float)
    hardware: Mapped[str] = mapped_column(String(500), default="")
    # active | retired (no sessions; not admitted by the router's access control)
    status: Mapped[str] = mapped_column(String(32), default="active")


class CollectionSession(Base):
    __tablename__ = "sessions"
    session_id: Mapped[str] = mapped_column(String(64), primary_key=True)
    robot_id: Mapped[str] = mapped_column(String(64), index=True)
    home_id: Mapped[str] = mapped_column(String(64), index=True)
    status: Mapped[str] = mapped_column(String(32), default="planned")  # planned|active|ended
    starts_at: Mapped[float] = mapped_column(Float)
    ends_at: Mapped[float] = mapped_column(Float)
    target_grasps: Mapped[int] = mapped_column(Integer)
    end_reason: Mapped[str | None] = mapped_column(String(64), nullable=True)
    created_at: Mapped[float] = mapped_column(Float)


class EpisodeRow(Base):
    __tablename__ = "episodes"
    episode_id: Mapped[str] = mapped_column(String(36), primary_key=True)
    robot_id: Mapped[str] = mapped_column(String(64))
    home_id: Mapped[str] = mapped_column(String(64))
    session_id: Mapped[str | None] = mapped_column(String(64), nullable=True)
    model_version: Mapped[str | None] = mapped_column(String(64), nullable=True)
    time: Mapped[float] = mapped_column(Float)
    received_at: Mapped[float] = mapped_column(Float)
    image_sha256: Mapped[str] = mapped_column(String(64))
    depth_sha256: Mapped[str | None] = mapped_column(String(64), nullable=True)
    image_width: Mapped[int] = mapped_column(Integer)
    image_height: Mapped[int] = mapped_column(Integer)
    u: Mapped[float] = mapped_column(Float)
    v: Mapped[float] = mapped_column(Float)
    # theta_deg, the batteries and base_pose are null only for episodes imported from a folder
    # export, whose index does not carry them (fleet/store/importer.py).
    theta_deg: Mapped[float | None] = mapped_column(Float, nullable=True)
    angle_bin: Mapped[int] = mapped_column(Integer)
    world_xyz: Mapped[list | None] = mapped_column(JSON, nullable=True)
    # The label training uses: the robot's, or a curator's relabelling (fleet/store/curation.py).
    success: Mapped[bool] = mapped_column(Boolean)
    # What the robot reported, kept once a curator relabels the episode; null while never relabelled.
    original_success: Mapped[bool | None] = mapped_column(Boolean, nullable=True)
    # Flagged by a curator: left out of training, evaluation and exports unless asked for.
    flagged: Mapped[bool] = mapped_column(Boolean, default=False, server_default=false())
    battery_base: Mapped[float | None] = mapped_column(Float, nullable=True)
    battery_computer: Mapped[float | None] = mapped_column(Float, nullable=True)
    base_pose: Mapped[list | None] = mapped_column(JSON, nullable=True)
    # Simulator ground truth, kept apart from the training inputs above.
    ground_truth: Mapped[dict | None] = mapped_column(JSON, nullable=True)

    __table_args__ = (
        Index("ix_episodes_home", "home_id"),
        Index("ix_episodes_robot", "robot_id"),
        # The order exports walk the store in (fleet/store/selection.py ORDER); serves received_at alone too.
        Index("ix_episodes_order", "received_at", "episode_id"),
    )


class BatteryReading(Base):
    __tablename__ = "battery_readings"
    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    robot_id: Mapped[str] = mapped_column(String(64))
    time: Mapped[float] = mapped_column(Float)
    base: Mapped[float] = mapped_column(Float)
    computer: Mapped[float] = mapped_column(Float)
    state: Mapped[str] = mapped_column(String(32))

    __table_args__ = (Index("ix_battery_robot_time", "robot_id", "time"),)


class Model(Base):
    __tablename__ = "models"
    version: Mapped[str] = mapped_column(String(64), primary_key=True)
    created_at: Mapped[float] = mapped_column(Float)
    sha256: Mapped[str] = mapped_column(String(64))
    path: Mapped[str] = mapped_column(String(1000))
    manifest: Mapped[dict] = mapped_column(JSON)
    metrics: Mapped[dict] = mapped_column(JSON, default=dict)
    episodes_used: Mapped[int] = mapped_column(Integer, default=0)
    # candidate (trained, not yet judged) | canary (passed the offline gate; on its canary robots first,
    # fleet/coordinator/canary_rollout.py) | promoted (the current one) | rejected | retired (was promoted)
    status: Mapped[str] = mapped_column(String(32), default="candidate")
    promoted_at: Mapped[float | None] = mapped_column(Float, nullable=True)
    note: Mapped[str] = mapped_column(String(500), default="")
    # ed25519 signature (base64) of version, weights hash and learner manifest; null if unsigned.
    signature: Mapped[str | None] = mapped_column(String(200), nullable=True)
    # Trained on a home that was since forgotten: never promoted again.
    tainted: Mapped[bool] = mapped_column(Boolean, default=False)
    taint_note: Mapped[str] = mapped_column(String(500), default="")
    # The promotion record agents check (fleet/protocol/signing.py): every promotion or rollback
    # takes the next number; an agent never goes to a record older than the one it runs.
    promotion_seq: Mapped[int | None] = mapped_column(Integer, nullable=True)
    # promote | rollback | canary (for the robots of its canary only)
    promotion_kind: Mapped[str | None] = mapped_column(String(16), nullable=True)
    promotion_signature: Mapped[str | None] = mapped_column(String(200), nullable=True)


class Rejection(Base):
    """Counts of refused messages, by reason, so that `fleet status` can show them after a restart."""

    __tablename__ = "rejections"
    reason: Mapped[str] = mapped_column(String(64), primary_key=True)
    count: Mapped[int] = mapped_column(Integer, default=0)


class Lease(Base):
    """A role only one coordinator process may hold at a time (the scheduler, the trainer).

    The holder renews it every few seconds; when it dies the lease expires and another
    process takes it over (fleet/store/leases.py).
    """

    __tablename__ = "leases"
    name: Mapped[str] = mapped_column(String(64), primary_key=True)
    holder: Mapped[str] = mapped_column(String(200))
    expires_at: Mapped[float] = mapped_column(Float)  # the database's clock
    acquired_at: Mapped[float] = mapped_column(Float)
    # Fencing token: one more at every take-over, so a holder's writes can prove it still holds it.
    token: Mapped[int] = mapped_column(Integer, default=0, server_default="0")


class ForgetRecord(Base):
    """That a home's data was deleted (forgotten on request, or past its retention): who, when, how much."""

    __tablename__ = "forget_records"
    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    home_id: Mapped[str] = mapped_column(String(64), index=True)
    reason: Mapped[str] = mapped_column(String(32))  # forget | retention
    requested_by: Mapped[str] = mapped_column(String(200))
    at: Mapped[float] = mapped_column(Float)
    episodes_deleted: Mapped[int] = mapped_column(Integer)
    blobs_deleted: Mapped[int] = mapped_column(Integer)
    bytes_deleted: Mapped[int] = mapped_column(Integer)
    models_tainted: Mapped[list] = mapped_column(JSON, default=list)
    note: Mapped[str] = mapped_column(String(500), default="")


class CurationEvent(Base):
    """One curator's change to one episode (flag, unflag, relabel): who, when, why, and the labels."""

    __tablename__ = "curation_events"
    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    episode_id: Mapped[str] = mapped_column(String(36), index=True)
    action: Mapped[str] = mapped_column(String(16))  # flag | unflag | relabel
    by: Mapped[str] = mapped_column(String(200))
    at: Mapped[float] = mapped_column(Float)  # wall clock
    reason: Mapped[str] = mapped_column(String(500))
    # For a relabel: the label before and after.
    success_before: Mapped[bool | None] = mapped_column(Boolean, nullable=True)
    success_after: Mapped[bool | None] = mapped_column(Boolean, nullable=True)


class Canary(Base):
    """A gate-passing model on a share of the robots first: which robots, against which model, how it
    stands and what was decided (fleet/coordinator/canary_rollout.py). A restarted coordinator goes on
    from this row; one canary per model."""

    __tablename__ = "canaries"
    version: Mapped[str] = mapped_column(String(64), primary_key=True)
    # The current model when it started: what the canaries go back to, and what it is compared with.
    base_version: Mapped[str] = mapped_column(String(64))
    robots: Mapped[list] = mapped_column(JSON)
    status: Mapped[str] = mapped_column(String(16))  # running | promoted | rolled_back
    started_at: Mapped[float] = mapped_column(Float)  # wall clock, as episodes' received_at
    decided_at: Mapped[float | None] = mapped_column(Float, nullable=True)
    # The rule it runs under, fixed at its start so that a restart with other flags keeps its error rate.
    min_grasps: Mapped[int] = mapped_column(Integer)
    max_grasps: Mapped[int] = mapped_column(Integer)
    alpha: Mapped[float] = mapped_column(Float)
    # Looks taken so far (each tests at alpha / looks in all): a restart does not take one again.
    looks: Mapped[int] = mapped_column(Integer, default=0, server_default="0")
    # The latest figures (fleet/coordinator/canary.py: figures_json) and the decision's reason.
    figures: Mapped[dict | None] = mapped_column(JSON, nullable=True)
    reason: Mapped[str] = mapped_column(String(500), default="")
