"""A Zenoh router of our own (`fleet router up`), for machines without `zenohd`.

Agents connect to a router near them (a home or site router); routers connect to a central one
where the coordinator runs. With credentials, a router accepts only mutually authenticated TLS
links and enforces the same access control as the coordinator's embedded router, generated from
the robot registry.
"""

from __future__ import annotations

import logging
import threading

import zenoh
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from fleet.protocol import Keys
from fleet.protocol.session import zenoh_config
from fleet.security.acl import access_control
from fleet.security.credentials import Security
from fleet.store.schema import Robot

log = logging.getLogger("fleet.router")


def registered_robots(sessions: sessionmaker[Session]) -> list[str]:
    """The active robots of the registry (retired ones are not admitted)."""
    with sessions() as db:
        return list(db.scalars(select(Robot.robot_id).where(Robot.status == "active").order_by(Robot.robot_id)))


def router_config(keys: Keys, listen: list[str], connect: list[str], security: Security | None, robot_ids: list[str]) -> zenoh.Config:
    """A router's config: plain, or TLS-only with access control for these robots."""
    if security is None:
        return zenoh_config("router", listen=listen, connect=connect)
    security.check_endpoints(listen + connect)
    acl = access_control(keys, robot_ids, security.viewers())
    log.info("access control: %d robots and %d viewers may connect", len(robot_ids), len(security.viewers()))
    return zenoh_config("router", listen=listen, connect=connect, tls=security.tls, access_control=acl)


def run_router(config: zenoh.Config, stop: threading.Event, description: str) -> None:
    with zenoh.open(config) as session:
        log.info("router %s up: %s", session.zid(), description)
        stop.wait()
    log.info("router stopped")
