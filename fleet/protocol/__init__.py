"""The wire protocol between agents, the coordinator and viewers (docs/wire.md).

This is the one part of `fleet` that agents import. It knows Zenoh key expressions and message
schemas, and nothing of storage or training.
"""

from fleet.protocol.codec import Decoder, RejectCounter, decode, encode
from fleet.protocol.errors import ProtocolError
from fleet.protocol.keys import DEFAULT_FLEET_ID, Keys
from fleet.protocol.messages import (
    Ack,
    AckStatus,
    Battery,
    Command,
    CommandKind,
    Episode,
    Event,
    Grasp,
    GroundTruth,
    Heartbeat,
    ModelFile,
    ModelManifest,
    RobotState,
)
from fleet.protocol.refusals import Refusal

__all__ = [
    "Ack",
    "AckStatus",
    "Battery",
    "Command",
    "CommandKind",
    "DEFAULT_FLEET_ID",
    "Decoder",
    "Episode",
    "Event",
    "Grasp",
    "GroundTruth",
    "Heartbeat",
    "Keys",
    "ModelFile",
    "ModelManifest",
    "ProtocolError",
    "Refusal",
    "RejectCounter",
    "RobotState",
    "decode",
    "encode",
]
