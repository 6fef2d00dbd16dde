"""Zenoh session configuration shared by every process of the fleet.

Multicast scouting is always off: processes find each other through explicit endpoints, so a test
on one port never meets a test on another, and nothing leaks onto a home's network.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zenoh

from fleet.protocol.errors import CredentialsError

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
# The default where credentials make every link TLS.
DEFAULT_TLS_ENDPOINT = "tls/127.0.0.1:7447"


@dataclass(frozen=True)
class TlsFiles:
    """The fleet CA's certificate, and this process's certificate and key (PEM files)."""

    ca: Path
    cert: Path
    key: Path

    @classmethod
    def from_bundle(cls, folder: Path) -> TlsFiles:
        """The TLS files of a bundle issued by `fleet credentials robot|viewer`."""
        folder = Path(folder)
        files = cls(ca=folder / "ca.pem", cert=folder / "cert.pem", key=folder / "key.pem")
        missing = [str(p) for p in (files.ca, files.cert, files.key) if not p.exists()]
        if missing:
            raise CredentialsError(f"credentials bundle {folder} lacks {', '.join(missing)}")
        return files


def zenoh_config(
    mode: str,
    *,
    listen: list[str] = (),
    connect: list[str] = (),
    connect_timeout_ms: int | None = None,
    tls: TlsFiles | None = None,
    access_control: dict[str, Any] | None = None,
) -> zenoh.Config:
    """A Zenoh config: `mode` is "router", "peer" or "client".

    With `tls`, links on tls/ endpoints are mutually authenticated: each side presents a
    certificate of the fleet CA, and its Common Name is the identity `access_control` rules match.
    """
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps(mode))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("transport/shared_memory/enabled", "false")
    if listen:
        config.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if connect:
        config.insert_json5("connect/endpoints", json.dumps(list(connect)))
        config.insert_json5(
            "connect/retry",
            json.dumps({"period_init_ms": 200, "period_max_ms": 2000, "period_increase_factor": 2}),
        )
    if connect_timeout_ms is not None:
        config.insert_json5("connect/timeout_ms", json.dumps(connect_timeout_ms))
    if tls is not None:
        link = {"root_ca_certificate": str(tls.ca), "enable_mtls": True, "verify_name_on_connect": True}
        if listen:
            link |= {"listen_certificate": str(tls.cert), "listen_private_key": str(tls.key)}
        if connect or not listen:
            link |= {"connect_certificate": str(tls.cert), "connect_private_key": str(tls.key)}
        config.insert_json5("transport/link/tls", json.dumps(link))
    if access_control is not None:
        config.insert_json5("access_control", json.dumps(access_control))
    return config
