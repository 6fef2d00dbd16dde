"""Leases on the database's clock, with fencing tokens: never two holders acting at once."""

from __future__ import annotations

import time

import pytest
from support.waiting import wait_for

from fleet.store.database import open_engine, session_factory
from fleet.store.errors import LeaseLost
from fleet.store.leases import LeaseKeeper
from fleet.store.schema import Home


def test_a_holder_that_outlived_its_lease_writes_nothing(store_url: str) -> None:
    engine = open_engine(store_url)
    sessions = session_factory(engine)
    a, b = (
        LeaseKeeper(sessions, "control", "host-a", ttl_s=0.3),
        LeaseKeeper(sessions, "control", "host-b", ttl_s=0.3),
    )
    assert a.acquire() and not b.acquire()
    with sessions.begin() as db:  # a write under the lease, while it is held
        db.add(Home(home_id="by-a", name="a", created_at=0.0))
        a.fence(db)
    # a's round outlasts the TTL (a pause, a long query): b takes the lease once it runs out.
    wait_for(b.acquire, 5, "b to take the lease after a's TTL")
    assert b.token == a.token + 1
    with pytest.raises(LeaseLost), sessions.begin() as db:
        db.add(Home(home_id="late-by-a", name="a", created_at=0.0))
        a.fence(db)
    with sessions() as db:
        assert db.get(Home, "by-a") is not None and db.get(Home, "late-by-a") is None
    assert not a.acquire(), "b holds it now, renewing"
    engine.dispose()


def test_a_host_whose_clock_runs_ahead_does_not_take_a_live_lease(
    store_url: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    engine = open_engine(store_url)
    sessions = session_factory(engine)
    a, b = (
        LeaseKeeper(sessions, "trainer", "host-a", ttl_s=30.0),
        LeaseKeeper(sessions, "trainer", "host-b", ttl_s=30.0),
    )
    assert a.acquire()
    real = time.time
    monkeypatch.setattr(time, "time", lambda: real() + 3600.0)  # b's host is an hour ahead
    assert not b.acquire() and a.acquire()
    engine.dispose()
