"""The viewer logs each canary decision with its figures in a log of its own (fleet/models/canary),
read back from a saved .rrd with Rerun's own reader."""

from __future__ import annotations

from pathlib import Path

import rerun as rr
from rerun.chunk import RrdReader

from fleet.protocol import Event, Keys, encode
from fleet.viewer.bridge import FleetBridge


def _texts(path: Path, entity: str) -> list[tuple[str, str]]:
    """(level, text) of every TextLog row logged at `entity`."""
    out = []
    for chunk in RrdReader(path).stream().to_chunks():
        if str(chunk.entity_path) == entity:
            batch = chunk.to_record_batch().to_pydict()
            out += [
                (lv[0], tx[0]) for lv, tx in zip(batch["TextLog:level"], batch["TextLog:text"], strict=True)
            ]
    return out


def test_canary_events_show_as_decisions_with_their_figures(tmp_path: Path) -> None:
    rrd = tmp_path / "canary.rrd"
    rec = rr.RecordingStream("fleet-canary-test")
    rec.save(rrd)
    bridge = FleetBridge(rec, Keys())
    summary = "candidate 90.0% of 30; same robots before 20.0% of 40; vs the same robots before: +70.0 points"
    for i, (kind, data) in enumerate(
        [
            ("canary_started", {"version": "v2", "base": "v1", "robots": ["r0", "r3"]}),
            ("canary_promoted", {"version": "v2", "base": "v1", "summary": summary}),
            ("canary_rolled_back", {"version": "v3", "base": "v2", "summary": "shown worse"}),
        ]
    ):
        # Through the wire format, as the viewer gets them.
        bridge.event_payload(encode(Event(kind=kind, time=float(i), data=data)))
    rec.flush()
    rec.disconnect()
    assert _texts(rrd, "/fleet/models/canary") == [
        ("INFO", "canary v2 against v1: r0, r3"),
        ("INFO", f"promoted v2 against v1: {summary}"),
        ("WARN", "rolled back v3 against v2: shown worse"),
    ]
    assert len(_texts(rrd, "/fleet/events")) == 3, "and in the event log, as every event"
