"""The agent's link to the fleet over Zenoh: presence, heartbeats, episode delivery, commands.

The session is opened in the background and retried until a router answers, so a robot keeps
collecting into its outbox while the coordinator is away; once opened, Zenoh reconnects by itself.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable

import zenoh

from fleet.protocol import Ack, Command, Decoder, Heartbeat, Keys, ProtocolError, decode, encode
from fleet.protocol.session import TlsFiles, zenoh_config

log = logging.getLogger("fleet.agent.link")


class AgentLink:
    def __init__(
        self,
        robot_id: str,
        keys: Keys,
        connect: list[str],
        on_command: Callable[[Command], None],
        *,
        tls: TlsFiles | None = None,
    ) -> None:
        self.robot_id = robot_id
        self.tls = tls
        self.keys = keys
        self.connect = connect
        self.on_command = on_command
        self.decoder = Decoder()
        self._session: zenoh.Session | None = None
        self._entities: list = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._opener = threading.Thread(
            target=self._open_until_connected, name="fleet-agent-link", daemon=True
        )

    def start(self) -> None:
        self._opener.start()

    @property
    def connected(self) -> bool:
        return self._session is not None

    @property
    def linked(self) -> bool:
        """A router (or peer) is reachable now; `connected` only says the session was opened, after
        which Zenoh reconnects by itself."""
        session = self._session
        return session is not None and bool(session.info.routers_zid() or session.info.peers_zid())

    def wait_connected(self, timeout: float) -> bool:
        self._opener.join(timeout)
        return self.connected

    def _open_until_connected(self) -> None:
        conf_args = {"connect": self.connect, "connect_timeout_ms": 1000, "tls": self.tls}
        while not self._stop.is_set():
            try:
                session = zenoh.open(zenoh_config("client", **conf_args))
            except zenoh.ZError:
                log.info("no router at %s yet; collecting into the outbox meanwhile", ",".join(self.connect))
                self._stop.wait(0.5)
                continue
            with self._lock:
                if self._stop.is_set():
                    session.close()
                    return
                self._entities = [
                    session.liveliness().declare_token(self.keys.alive(self.robot_id)),
                    session.declare_subscriber(self.keys.commands(self.robot_id), self._command_sample),
                ]
                self._session = session
            log.info("connected to %s", ",".join(self.connect))
            return

    def _command_sample(self, sample: zenoh.Sample) -> None:
        try:
            command = self.decoder.decode(Command, sample.payload.to_bytes(), key_robot_id=self.robot_id)
        except ProtocolError:
            return
        self.on_command(command)

    def heartbeat(self, hb: Heartbeat) -> None:
        session = self._session
        if session is not None:
            session.put(self.keys.heartbeat(self.robot_id), encode(hb))

    def deliver(self, payloads: list[bytes], timeout_s: float) -> list[Ack | str]:
        """Send episodes with all their queries in flight at once, and wait for each ack.

        One answer per payload, in order: an Ack, or a string that says why there is none (retry
        later). Keeping several queries in flight hides the coordinator's commit latency: its
        writer stores whatever has arrived in one transaction, so a backlog drains in big batches.
        """
        session = self._session
        if session is None:
            return ["not connected"] * len(payloads)
        key = self.keys.episodes(self.robot_id)
        try:
            pending = [session.get(key, payload=p, timeout=timeout_s) for p in payloads]
        except zenoh.ZError as exc:
            return [f"zenoh: {exc}"] * len(payloads)
        return [_first_answer(replies) for replies in pending]

    def get(self, key: str, timeout_s: float) -> list[zenoh.Reply]:
        session = self._session
        return [] if session is None else list(session.get(key, timeout=timeout_s))

    def close(self) -> None:
        self._stop.set()
        self._opener.join(timeout=5)
        with self._lock:
            for entity in self._entities:
                entity.undeclare()
            if self._session is not None:
                self._session.close()
                self._session = None


def _first_answer(replies: zenoh.Handler) -> Ack | str:
    """The ack in a query's first reply, or why there is none."""
    try:
        for reply in replies:
            if reply.ok is None:
                return reply.err.payload.to_string()
            try:
                return decode(Ack, reply.ok.payload.to_bytes())
            except ProtocolError as exc:
                return f"bad ack: {exc}"
    except zenoh.ZError as exc:
        return f"zenoh: {exc}"
    return "no coordinator answered"
