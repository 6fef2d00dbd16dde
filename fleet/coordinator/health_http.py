"""The coordinator's HTTP listener: `/metrics` for Prometheus, `/healthz` and `/readyz` for supervisors.

    fleet coordinator up --metrics-listen 127.0.0.1:9464      # the default; '' or off: none
    curl -s 127.0.0.1:9464/readyz                             # 200 ready, 503 not, with the problems
    fleet coordinator ready --url http://127.0.0.1:9464       # the same as an exit code (compose)

`/healthz` answers 200 while the coordinator is open (alive: restarting it would not help
otherwise); `/readyz` answers 200 only while `Coordinator.problems()` is empty (worker threads
alive and making progress, store writable, router open, leases renewed), 503 with the problems
otherwise, as JSON. One small ThreadingHTTPServer on a daemon thread; a slow scrape never holds
up a probe. It binds loopback by default: the figures name homes and robots.
"""

from __future__ import annotations

import json
import logging
import socket
import threading
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Callable
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

from prometheus_client import CONTENT_TYPE_LATEST, CollectorRegistry, generate_latest

log = logging.getLogger("fleet.coordinator.http")

DEFAULT_LISTEN = "127.0.0.1:9464"  # 9464: the port OpenTelemetry's Prometheus exporter uses


def parse_listen(text: str) -> tuple[str, int]:
    """'HOST:PORT' (or '[::1]:PORT') as (host, port); ValueError if it is not one."""
    parts = urllib.parse.urlsplit(f"//{text}")
    try:
        port = parts.port
    except ValueError as exc:
        raise ValueError(f"not HOST:PORT: {text!r} ({exc})") from None
    if not parts.hostname or port is None:
        raise ValueError(f"not HOST:PORT: {text!r}")
    return parts.hostname, port


class _Server(ThreadingHTTPServer):
    daemon_threads = True
    registry: CollectorRegistry
    alive: Callable[[], bool]
    readiness: Callable[[], dict]


class _V6Server(_Server):
    address_family = socket.AF_INET6


class _Handler(BaseHTTPRequestHandler):
    server: _Server

    def do_GET(self) -> None:  # noqa: N802 (http.server's name)
        path = urllib.parse.urlsplit(self.path).path
        if path == "/metrics":
            self._send(200, CONTENT_TYPE_LATEST, generate_latest(self.server.registry))
        elif path == "/healthz":
            alive = self.server.alive()
            self._send(200 if alive else 503, "application/json", json.dumps({"alive": alive}).encode())
        elif path == "/readyz":
            verdict = self.server.readiness()
            self._send(200 if verdict["ready"] else 503, "application/json", json.dumps(verdict).encode())
        else:
            self._send(404, "text/plain", b"/metrics, /healthz or /readyz\n")

    def _send(self, status: int, content_type: str, body: bytes) -> None:
        self.send_response(status)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)

    def log_message(self, format: str, *args: object) -> None:  # noqa: A002 (http.server's name)
        log.debug("%s " + format, self.address_string(), *args)


class HealthServer:
    """Binds at construction (so a taken port fails before anything starts); serves from `start()`."""

    def __init__(
        self,
        listen: str,
        registry: CollectorRegistry,
        *,
        alive: Callable[[], bool],
        readiness: Callable[[], dict],
    ) -> None:
        host, port = parse_listen(listen)
        self._server = (_V6Server if ":" in host else _Server)((host, port), _Handler)
        self._server.registry = registry
        self._server.alive = alive
        self._server.readiness = readiness
        self._thread = threading.Thread(
            target=self._server.serve_forever, kwargs={"poll_interval": 0.2}, name="fleet-http", daemon=True
        )
        self._closed = False

    @property
    def url(self) -> str:
        host, port = self._server.server_address[:2]
        return f"http://{f'[{host}]' if ':' in host else host}:{port}"

    def start(self) -> None:
        self._thread.start()
        log.info("metrics on %s/metrics, probes on /healthz and /readyz", self.url)

    def close(self) -> None:
        """Stop serving and free the port; a second call does nothing."""
        if self._closed:
            return
        self._closed = True
        if self._thread.is_alive():
            self._server.shutdown()
        self._server.server_close()


def probe(url: str, timeout_s: float = 5.0) -> tuple[bool, list[str]]:
    """(ready, problems) from a coordinator's /readyz at `url` (http://HOST:PORT)."""
    try:
        with urllib.request.urlopen(f"{url.rstrip('/')}/readyz", timeout=timeout_s) as reply:
            status, body = reply.status, reply.read()
    except urllib.error.HTTPError as exc:  # 503 (not ready) carries the verdict too
        status, body = exc.code, exc.read()
    except OSError as exc:
        return False, [f"no answer from {url}: {exc}"]
    try:
        verdict = json.loads(body)
    except ValueError:
        return False, [f"/readyz answered {status} without a verdict"]
    return status == 200 and bool(verdict.get("ready")), list(verdict.get("problems", []))
