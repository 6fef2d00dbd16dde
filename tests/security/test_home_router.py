"""A home router with its own certificate: it carries its home's robots and nothing else.

The CA's key and the model-signing key stay on the coordinator's machine. The home router's
bundle (CN router-home-1) admits the home's robot r1 locally and is admitted by the central
router for r1's traffic only: a compromised home router cannot act for another home's robot,
command robots, serve deliveries or read the fleet's status.
"""

from __future__ import annotations

from pathlib import Path

import zenoh
from support.episodes import make_episode, make_heartbeat
from support.ports import free_port
from support.waiting import wait_for

from agent.link import AgentLink
from fleet.coordinator.service import Coordinator, CoordinatorConfig
from fleet.protocol import Ack, AckStatus, Command, CommandKind, Keys, decode, encode
from fleet.protocol.session import TlsFiles, zenoh_config
from fleet.router import home_router_config
from fleet.security.credentials import FleetCA
from fleet.store.database import open_engine, session_factory, sqlite_url
from fleet.store.schema import RobotRow

KEYS = Keys()


def test_a_home_router_carries_its_homes_robots_and_nothing_else(tmp_path: Path) -> None:
    ca = FleetCA(tmp_path / "coord" / "credentials")
    ca.init(["127.0.0.1"])
    engine = open_engine(sqlite_url(tmp_path / "coord" / "fleet.db"))
    with session_factory(engine).begin() as db:
        db.add_all(
            [
                RobotRow(robot_id="r1", home_id="home-1", first_seen=0.0),
                RobotRow(robot_id="r2", home_id="home-2", first_seen=0.0),
            ]
        )
    engine.dispose()
    ca.issue("robot", "r1")
    bundle = ca.issue("router", "home-1", hosts=["127.0.0.1"])
    assert sorted(p.name for p in bundle.iterdir()) == ["ca.pem", "cert.pem", "key.pem", "model-signing.pub"]
    central, home = f"tls/127.0.0.1:{free_port()}", f"tls/127.0.0.1:{free_port()}"
    config = CoordinatorConfig(
        require_consent=False, data_dir=tmp_path / "coord", listen=[central], credentials=ca.root, tick_s=0.2
    )
    with (
        Coordinator(config) as coordinator,
        zenoh.open(home_router_config(KEYS, [home], [central], bundle, ["r1"])),
    ):
        # r1, through its home's router, delivers as usual.
        commands: list[Command] = []
        link = AgentLink(
            "r1", KEYS, [home], on_command=commands.append, tls=TlsFiles.from_bundle(ca.bundle("robot", "r1"))
        )
        link.start()
        try:
            assert link.wait_connected(10)
            [ack] = wait_for(
                lambda: [
                    a
                    for a in link.deliver([encode(make_episode("r1", home_id="home-1", seed=1))], timeout_s=3)
                    if not isinstance(a, str)
                ],
                20,
                "r1's delivery through the home router",
                interval=0.5,
            )
            assert ack.status is AckStatus.STORED
            # ... and hears its commands.
            charge = Command(command_id="c1", robot_id="r1", kind=CommandKind.CHARGE, time=0.0)
            wait_for(
                lambda: (coordinator.send(charge), commands)[1],
                10,
                "r1's command through the home router",
                interval=0.3,
            )
        finally:
            link.close()
        # The home router's own credentials, used directly against the central router, as an
        # attacker who took the home router would.
        heard: list[str] = []
        spy = coordinator.zenoh.declare_subscriber(
            KEYS.all_robots("commands"), lambda s: heard.append(str(s.key_expr))
        )
        stolen = zenoh.open(
            zenoh_config(
                "client", connect=[central], tls=TlsFiles.from_bundle(bundle), connect_timeout_ms=3000
            )
        )
        try:
            assert (
                list(
                    stolen.get(
                        KEYS.episodes("r2"),
                        payload=encode(make_episode("r2", home_id="home-2", seed=2)),
                        timeout=2.0,
                    )
                )
                == []
            )
            stolen.put(
                KEYS.commands("r2"),
                encode(Command(command_id="x", robot_id="r2", kind=CommandKind.CHARGE, time=0.0)),
            )
            assert list(stolen.get(KEYS.coordinator_status, timeout=2.0)) == []
            # What it may do: r1's traffic (the last one asked, so the router dealt with the rest).
            stolen.put(KEYS.heartbeat("r1"), encode(make_heartbeat("r1", home_id="home-1")))
            [reply] = list(
                stolen.get(
                    KEYS.episodes("r1"),
                    payload=encode(make_episode("r1", home_id="home-1", seed=3)),
                    timeout=5.0,
                )
            )
            assert decode(Ack, reply.ok.payload.to_bytes()).status is AckStatus.STORED
            assert KEYS.commands("r2") not in heard
        finally:
            stolen.close()
            spy.undeclare()
        with coordinator.db() as db:
            assert db.get(RobotRow, "r2").last_seen is None
