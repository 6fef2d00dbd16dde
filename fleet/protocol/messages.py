"""Message schemas of the wire protocol, one versioned pydantic model each.

Every message carries `schema` ("fleet.<kind>/<major>"). A receiver accepts only the major
versions it knows, so a change that breaks readers bumps the major. Validation is strict: no type
coercion, no NaN or infinity, no unknown fields, ranges checked, and an episode's image must
decode to the shape it claims.
"""

from __future__ import annotations

import enum
import uuid
from typing import Annotated, Any, ClassVar, Literal

import cv2
import numpy as np
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, field_validator, model_validator

from fleet.protocol.errors import ProtocolError
from fleet.protocol.images import check_png_header
from fleet.protocol.keys import check_id
from fleet.protocol.refusals import Refusal, refusal_of

# Angle bins of the grasp (the paper: 18 bins, 10 degrees apart, -90 to +80).
N_ANGLE_BINS = 18
MAX_IMAGE_SIDE = 1024
# The smallest scene the learner can cut a grasp patch and a scene view from.
MIN_IMAGE_SIDE = 32

Fraction = Annotated[float, Field(ge=0.0, le=1.0)]
# Every id-like field (robot, home, session, model version, command, event kind) follows one
# rule (keys.check_id): ids become key-expression chunks, file names and database keys.
Id = Annotated[str, Field(min_length=1, max_length=64), AfterValidator(lambda v: check_id(v))]
# Counts fit a 32-bit database column, whatever the database.
Count = Annotated[int, Field(ge=0, le=2**31 - 1)]


class Message(BaseModel):
    """Base of all messages: strict, frozen, finite floats, no unknown fields."""

    model_config = ConfigDict(strict=True, frozen=True, extra="forbid", allow_inf_nan=False)
    # Each subclass sets SCHEMA and a `schema_` field (on the wire: "schema") fixed to it.
    SCHEMA: ClassVar[str]


class RobotState(enum.StrEnum):
    IDLE = "idle"
    COLLECTING = "collecting"
    CHARGING = "charging"
    OFFLINE = "offline"


class Battery(BaseModel):
    """Charge of the base battery (drives base and arm) and of the on-board computer, 0..1."""

    model_config = ConfigDict(strict=True, frozen=True, extra="forbid", allow_inf_nan=False)
    base: Fraction
    computer: Fraction

    @property
    def lowest(self) -> float:
        return min(self.base, self.computer)


class Heartbeat(Message):
    SCHEMA: ClassVar[str] = "fleet.heartbeat/1"
    schema_: Literal["fleet.heartbeat/1"] = Field("fleet.heartbeat/1", alias="schema")
    robot_id: Id
    time: float  # the fleet's clock (simulated in the simulator), seconds
    battery: Battery
    state: RobotState = Field(strict=False)  # enums arrive as their string values
    home_id: Id | None = None
    session_id: Id | None = None
    model_version: Id | None = None
    docked: bool = False
    pending_episodes: Count = 0


class Grasp(BaseModel):
    """A planar grasp as commanded: pixel (u, v) in the scene image and angle theta."""

    model_config = ConfigDict(strict=True, frozen=True, extra="forbid", allow_inf_nan=False)
    u: float
    v: float
    theta_deg: Annotated[float, Field(ge=-90.0, lt=90.0)]
    angle_bin: Annotated[int, Field(ge=0, lt=N_ANGLE_BINS)]
    world_xyz: tuple[float, float, float] | None = None


class GroundTruth(BaseModel):
    """What only a simulator knows: where the grasp was really executed. Never a training input."""

    model_config = ConfigDict(strict=True, frozen=True, extra="forbid", allow_inf_nan=False)
    executed_u: float
    executed_v: float
    patch_index: Annotated[int, Field(ge=0, lt=9)]
    executed_world_xyz: tuple[float, float, float] | None = None


class Episode(Message):
    """One grasp attempt: scene image, commanded grasp, success label, robot state."""

    SCHEMA: ClassVar[str] = "fleet.episode/1"
    schema_: Literal["fleet.episode/1"] = Field("fleet.episode/1", alias="schema")
    episode_id: Annotated[str, Field(min_length=36, max_length=36)]
    robot_id: Id
    home_id: Id
    session_id: Id | None = None
    model_version: Id | None = None  # None: the grasp was chosen at random
    time: float
    image_png: bytes
    image_width: Annotated[int, Field(ge=MIN_IMAGE_SIDE, le=MAX_IMAGE_SIDE)]
    image_height: Annotated[int, Field(ge=MIN_IMAGE_SIDE, le=MAX_IMAGE_SIDE)]
    depth_png: bytes | None = None  # 16-bit PNG, millimetres
    grasp: Grasp
    success: bool
    battery: Battery
    base_pose: tuple[float, float, float]  # x, y (m), yaw (rad)
    ground_truth: GroundTruth | None = None

    @field_validator("episode_id")
    @classmethod
    def _uuid(cls, value: str) -> str:
        if str(uuid.UUID(value)) != value:
            raise ValueError("episode_id must be a canonical lowercase UUID")
        return value

    @model_validator(mode="after")
    def _check_image_and_pixels(self) -> Episode:
        w, h = self.image_width, self.image_height
        if not (0 <= self.grasp.u < w and 0 <= self.grasp.v < h):
            raise ProtocolError(
                Refusal.OUT_OF_RANGE,
                f"grasp pixel ({self.grasp.u}, {self.grasp.v}) outside the {w}x{h} image",
            )
        # The header first: a small file may declare a huge image, and decoding it would cost
        # seconds and hundreds of megabytes before its size could be refused.
        check_png_header(self.image_png, w, h, "image")
        if self.depth_png is not None:
            check_png_header(self.depth_png, w, h, "depth")
        rgb = decode_png(self.image_png, cv2.IMREAD_UNCHANGED)
        if rgb.shape != (h, w, 3) or rgb.dtype != np.uint8:
            raise ProtocolError(
                Refusal.BAD_IMAGE, f"image decodes to {rgb.shape} {rgb.dtype}, expected {(h, w, 3)} uint8"
            )
        if self.depth_png is not None:
            depth = decode_png(self.depth_png, cv2.IMREAD_UNCHANGED)
            if depth.shape != (h, w) or depth.dtype != np.uint16:
                raise ProtocolError(
                    Refusal.BAD_IMAGE,
                    f"depth decodes to {depth.shape} {depth.dtype}, expected {(h, w)} uint16",
                )
        return self

    def rgb(self) -> np.ndarray:
        """The scene image as an HxWx3 uint8 RGB array."""
        return cv2.cvtColor(decode_png(self.image_png, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


def decode_png(data: bytes, flags: int) -> np.ndarray:
    image = cv2.imdecode(np.frombuffer(data, np.uint8), flags) if data else None
    if image is None:
        raise ProtocolError(Refusal.BAD_IMAGE, "image does not decode")
    return image


def encode_png(image: np.ndarray) -> bytes:
    """PNG bytes of an HxWx3 RGB uint8 image or an HxW uint16 depth image."""
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok:
        raise ValueError("image does not encode as PNG")
    return buf.tobytes()


class AckStatus(enum.StrEnum):
    STORED = "stored"  # committed now
    DUPLICATE = "duplicate"  # committed earlier: the agent may drop it too
    REJECTED = "rejected"  # will never be stored: the agent drops it and logs the reason


class Ack(Message):
    """The coordinator's reply to an episode query, sent only after the DB transaction commits."""

    SCHEMA: ClassVar[str] = "fleet.ack/1"
    schema_: Literal["fleet.ack/1"] = Field("fleet.ack/1", alias="schema")
    episode_id: str
    status: AckStatus = Field(strict=False)
    reason: str = ""

    @property
    def refusal(self) -> Refusal | None:
        """Why the episode was refused (None: it was not, or for a code this version does not know)."""
        return refusal_of(self.reason) if self.status is AckStatus.REJECTED else None


class CommandKind(enum.StrEnum):
    START_SESSION = "start_session"
    STOP_SESSION = "stop_session"
    CHARGE = "charge"
    MODEL_AVAILABLE = "model_available"


class Command(Message):
    SCHEMA: ClassVar[str] = "fleet.command/1"
    schema_: Literal["fleet.command/1"] = Field("fleet.command/1", alias="schema")
    command_id: Id
    robot_id: Id
    kind: CommandKind = Field(strict=False)
    time: float
    session_id: Id | None = None
    home_id: Id | None = None
    target_grasps: Count | None = None
    ends_at: float | None = None
    model_version: Id | None = None


class ModelManifest(Message):
    """What describes a weight file: its hash, how it was trained and how it scored."""

    SCHEMA: ClassVar[str] = "fleet.model/1"
    schema_: Literal["fleet.model/1"] = Field("fleet.model/1", alias="schema")
    version: Id
    sha256: Annotated[str, Field(pattern=r"^[0-9a-f]{64}$")]
    size_bytes: Annotated[int, Field(ge=0, le=2**40)]
    created_at: float
    backbone: str
    config: dict[str, Any] = Field(default_factory=dict)
    metrics: dict[str, float] = Field(default_factory=dict)
    dataset: dict[str, Any] = Field(default_factory=dict)
    signature: str | None = None
    # The promotion record (fleet/protocol/signing.py): served models are promoted ones, or a canary's
    # model, whose record is for its canary robots alone; an agent refuses a record numbered below
    # the one it runs.
    promotion_seq: Count | None = None
    promotion_kind: Literal["promote", "rollback", "canary"] | None = None
    promotion_signature: str | None = None
    # The robots a canary record is for (kind "canary" only).
    canary_robots: list[Id] | None = None


class ModelFile(Message):
    """The reply to a `models/<version>` query: the manifest and the weight file's bytes."""

    SCHEMA: ClassVar[str] = "fleet.model-file/1"
    schema_: Literal["fleet.model-file/1"] = Field("fleet.model-file/1", alias="schema")
    manifest: ModelManifest
    # The learner's own manifest (JSON text) that sits beside the weight file.
    learner_manifest: str
    weights: bytes


class Event(Message):
    """A fleet-level event for viewers: training started/finished, promotion, session change."""

    SCHEMA: ClassVar[str] = "fleet.event/1"
    schema_: Literal["fleet.event/1"] = Field("fleet.event/1", alias="schema")
    kind: Id
    time: float
    data: dict[str, Any] = Field(default_factory=dict)
