"""Flagged episodes show apart in the viewer: a curator's change, written only to the store, is
published by the coordinator as an event (once, and only what came after it started), and the
viewer logs it on the robot, with a count of its flagged episodes."""

from __future__ import annotations

from pathlib import Path

import rerun as rr
import zenoh
from rerun.chunk import RrdReader
from support.episodes import make_episode
from support.waiting import wait_for

from fleet.admin import roster
from fleet.coordinator.service import Coordinator, CoordinatorConfig
from fleet.protocol import Event, Keys, decode
from fleet.protocol.session import zenoh_config
from fleet.store import curation
from fleet.store.blobs import BlobStore
from fleet.store.database import open_engine, session_factory, sqlite_url
from fleet.store.episodes import EpisodeStore
from fleet.viewer.bridge import FleetBridge


def test_a_flag_reaches_the_viewer_as_a_mark_on_the_robot(tmp_path: Path, endpoint: str) -> None:
    engine = open_engine(sqlite_url(tmp_path / "fleet.db"))
    sessions = session_factory(engine)
    roster.apply(sessions, roster.simulated_fleet({"r1": "home-a"}))
    episodes = [make_episode("r1", home_id="home-a", seed=i) for i in range(3)]
    EpisodeStore(engine, BlobStore(tmp_path / "blobs"), require_consent=True).store_batch(episodes)
    old, flagged, relabelled = (e.episode_id for e in episodes)
    curation.flag(sessions, [old], by="ana", reason="before the coordinator started")

    events: list[Event] = []
    with (
        Coordinator(CoordinatorConfig(data_dir=tmp_path, listen=[endpoint], tick_s=0.1)),
        zenoh.open(zenoh_config("client", connect=[endpoint])) as viewer,
    ):
        sub = viewer.declare_subscriber(
            Keys().all_events, lambda sample: events.append(decode(Event, sample.payload.to_bytes()))
        )
        curation.flag(sessions, [flagged], by="ana", reason="camera covered")
        curation.relabel(sessions, relabelled, success=True, by="ben", reason="held; sensor missed it")

        def curated() -> list[Event]:
            return [e for e in events if e.kind == "episode_curated"]

        wait_for(lambda: len(curated()) == 2, 20, "both changes published")
        sub.undeclare()
    engine.dispose()
    assert [(e.data["episode"], e.data["action"], e.data["robot"]) for e in curated()] == [
        (flagged, "flag", "r1"),
        (relabelled, "relabel", "r1"),
    ]

    rrd = tmp_path / "viewer.rrd"
    rec = rr.RecordingStream("fleet-curation-test")
    rec.save(rrd)
    bridge = FleetBridge(rec, Keys())
    for e in curated():
        bridge.event(e)
    rec.flush()
    rec.disconnect()
    texts = []
    for chunk in RrdReader(rrd).stream().to_chunks():
        if str(chunk.entity_path) == "/robots/r1/curation":
            batch = chunk.to_record_batch().to_pydict()
            texts += [
                (lv[0], tx[0]) for lv, tx in zip(batch["TextLog:level"], batch["TextLog:text"], strict=True)
            ]
    assert texts == [
        ("WARN", f"FLAGGED episode {flagged}: camera covered (ana)"),
        ("INFO", f"relabelled episode {relabelled} as success: held; sensor missed it (ben)"),
    ]
