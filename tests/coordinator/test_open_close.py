"""A coordinator that fails to open releases what it took: its port, its leases, its store.

A failure part way through `open()` (here Zenoh refusing to listen on an endpoint another session
holds) used to leave the engine open and the leases taken, so a second coordinator started on the
same store waited out the lease before it could schedule. Real Zenoh, a real SQLite store.
"""

from __future__ import annotations

import socket
from pathlib import Path

import pytest
import zenoh
from sqlalchemy import select
from support.ports import free_port

from fleet.coordinator.service import Coordinator, CoordinatorConfig, State
from fleet.protocol.session import zenoh_config
from fleet.store.database import open_engine, session_factory, store_url
from fleet.store.schema import Lease


def _config(data: Path, endpoint: str, metrics_port: int) -> CoordinatorConfig:
    # A lease far longer than the test: only a release lets the second coordinator take it at once.
    return CoordinatorConfig(
        data_dir=data, listen=[endpoint], metrics_listen=f"127.0.0.1:{metrics_port}", lease_s=600.0
    )


def test_a_failed_open_releases_the_port_the_leases_and_the_store(tmp_path: Path) -> None:
    data, metrics_port = tmp_path / "coord", free_port()
    taken = f"tcp/127.0.0.1:{free_port()}"
    with zenoh.open(zenoh_config("peer", listen=[taken])):
        failed = Coordinator(_config(data, taken, metrics_port))
        with pytest.raises(zenoh.ZError):
            failed.open()
    assert failed.state is State.CLOSED
    with socket.socket() as probe:  # the /metrics port is free again
        probe.bind(("127.0.0.1", metrics_port))
    engine = open_engine(store_url(data, None))
    try:
        with session_factory(engine)() as db:
            assert {lease.name: lease.holder for lease in db.scalars(select(Lease))} == {}
    finally:
        engine.dispose()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with Coordinator(_config(data, endpoint, metrics_port)) as second:
        assert "control" in second.holds
    assert second.state is State.CLOSED


def test_close_before_open_and_twice_is_harmless(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    unopened = Coordinator(_config(tmp_path / "a", endpoint, free_port()))
    assert unopened.stats() == {"healthy": False, "problems": ["coordinator is unopened"]}
    unopened.close()
    assert unopened.state is State.CLOSED
    with pytest.raises(RuntimeError, match="closed"):
        unopened.open()
    opened = Coordinator(_config(tmp_path / "b", endpoint, free_port())).open()
    opened.close()
    opened.close()
    assert opened.state is State.CLOSED
