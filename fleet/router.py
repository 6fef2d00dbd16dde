"""A Zenoh router of our own (`fleet router up`), for machines without `zenohd`.

Agents connect to a router near them (a home or site router); routers connect to a central one
where the coordinator runs. With credentials, a router accepts only mutually authenticated TLS
links and enforces access control generated from the robot registry.

A home router holds its own bundle (`fleet credentials router HOME`: CN router-HOME, no CA or
signing key): it admits the robots of its home, and the central router admits it for exactly
those robots' traffic. Only the coordinator's machine holds the CA and the signing key.
"""

from __future__ import annotations

import logging
import threading
from pathlib import Path

import zenoh
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from fleet.protocol import Keys
from fleet.protocol.session import TlsFiles, zenoh_config
from fleet.security.acl import access_control
from fleet.security.credentials import Security, common_name_of
from fleet.store.schema import RobotRow

log = logging.getLogger("fleet.router")


def registered_robots(sessions: sessionmaker[Session]) -> list[str]:
    """The active robots of the registry (retired ones are not admitted)."""
    with sessions() as db:
        return list(
            db.scalars(
                select(RobotRow.robot_id).where(RobotRow.status == "active").order_by(RobotRow.robot_id)
            )
        )


def robots_by_home(sessions: sessionmaker[Session]) -> dict[str, list[str]]:
    """The active robots of the registry, per home."""
    out: dict[str, list[str]] = {}
    with sessions() as db:
        for robot_id, home_id in db.execute(
            select(RobotRow.robot_id, RobotRow.home_id)
            .where(RobotRow.status == "active", RobotRow.home_id.is_not(None))
            .order_by(RobotRow.robot_id)
        ):
            out.setdefault(home_id, []).append(robot_id)
    return out


def router_config(
    keys: Keys,
    listen: list[str],
    connect: list[str],
    security: Security | None,
    robot_ids: list[str],
    homes: dict[str, list[str]] | None = None,
) -> zenoh.Config:
    """The central router's config: plain, or TLS-only with access control for these robots,
    the viewers issued, and the routers issued to homes (`homes`: home -> its robots)."""
    if security is None:
        return zenoh_config("router", listen=listen, connect=connect)
    security.check_endpoints(listen + connect)
    routers = {home: (homes or {}).get(home, []) for home in security.routers()}
    acl = access_control(keys, robot_ids, security.viewers(), routers)
    log.info(
        "access control: %d robots, %d viewers and %d home routers may connect",
        len(robot_ids),
        len(security.viewers()),
        len(routers),
    )
    return zenoh_config("router", listen=listen, connect=connect, tls=security.tls, access_control=acl)


def home_router_config(
    keys: Keys, listen: list[str], connect: list[str], bundle: Path, robot_ids: list[str]
) -> zenoh.Config:
    """A home router's config, from its own bundle: TLS-only, admitting these robots (and the
    central router above it, whose certificate is the coordinator's)."""
    Security.check_endpoints(listen + connect)
    tls = TlsFiles.from_bundle(bundle)
    acl = access_control(keys, robot_ids, [])
    log.info("home router %s: %d robots may connect", common_name_of(bundle), len(robot_ids))
    return zenoh_config("router", listen=listen, connect=connect, tls=tls, access_control=acl)


def run_router(config: zenoh.Config, stop: threading.Event, description: str) -> None:
    with zenoh.open(config) as session:
        log.info("router %s up: %s", session.zid(), description)
        stop.wait()
    log.info("router stopped")
