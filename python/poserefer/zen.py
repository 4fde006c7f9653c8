"""The pipeline's topics on Zenoh (across hosts), through eclipse-zenoh 1.10.

A session here is configured as the stages' (`ZenohOptions::config` in
`stages/runtime/src/zen.rs`): peer mode, multicast scouting off, only the endpoints it is
given, the low-latency unicast transport as the pipeline ships it, and optionally mutual TLS
with the lab's files (`ca.pem`, `<name>.pem`, `<name>.key`, as `poserefer certs` writes them):
a router's access control then lets the session do what the certificate's name may
(`stages/runtime/src/acl.rs`). A topic is the key `poserefer/<ns>/<topic>` carrying the wire
bytes; publishers block on congestion and are express; a latched topic's publisher answers
queries on its key with its last message, and a new subscriber queries once.
"""

from __future__ import annotations

import json
import logging
import os
import queue
import threading
import time
from dataclasses import dataclass
from typing import List, Optional, Sequence

try:
    import zenoh
except ImportError as e:  # pragma: no cover - depends on the environment
    raise ImportError(
        "poserefer's Zenoh transport needs eclipse-zenoh (1.10): pip install './python[zenoh]'"
    ) from e

from . import pipeline as pl

log = logging.getLogger("poserefer.zenoh")

# Messages a subscriber holds before its Zenoh callback waits (as the Rust subscriber's
# FIFO channel of 256, which holds the link back rather than drop).
SUBSCRIBER_QUEUE = 1024

# The session modes a member of the pipeline may have: a peer (a stage on a host whose
# launcher runs a router) or a client (a source on a host without a launcher, dialling the
# router of the host it is reached through: `[hosts.NAME] via = "..."` in a launch file).
MODES = ("peer", "client")


@dataclass(frozen=True)
class TlsFiles:
    """Mutual-TLS files of one member of the lab: the CA, its certificate and key."""

    ca: str
    cert: str
    key: str
    # Check that the peer's certificate names the host dialled (the lab's certificates name
    # `localhost`, `127.0.0.1` and the hosts' addresses).
    verify_name: bool = True

    @classmethod
    def from_dir(cls, directory: str, name: str, verify_name: bool = True) -> "TlsFiles":
        """`ca.pem`, `<name>.pem` and `<name>.key` in `directory` (`poserefer certs --out`)."""
        files = cls(
            os.path.join(directory, "ca.pem"),
            os.path.join(directory, f"{name}.pem"),
            os.path.join(directory, f"{name}.key"),
            verify_name,
        )
        for p in (files.ca, files.cert, files.key):
            if not os.path.isfile(p):
                raise FileNotFoundError(f"{p}: no such file (make the lab's files with `poserefer certs`)")
        return files


def config(
    connect: Sequence[str] = (),
    listen: Sequence[str] = (),
    tls: Optional[TlsFiles] = None,
    lowlatency: Optional[bool] = None,
    mode: str = "peer",
) -> "zenoh.Config":
    """A session's configuration as the stages have it: a peer, or (`mode="client"`) a
    client of the router it dials, as a stage on a host without a launcher of its own is
    (`--zenoh-client`): Zenoh 1.10 routes between a router's peers and its clients, not from
    one of its peers to another."""
    if mode not in MODES:
        raise ValueError(f"Zenoh mode {mode!r}: use one of {MODES}")
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("listen/endpoints", json.dumps(list(listen)))
    c.insert_json5("connect/endpoints", json.dumps(list(connect)))
    c.insert_json5("connect/retry", "{period_init_ms: 50, period_max_ms: 500, period_increase_factor: 2}")
    c.insert_json5("timestamping/enabled", "false")
    if pl.ZENOH["lowlatency"] if lowlatency is None else lowlatency:
        c.insert_json5("transport/unicast/lowlatency", "true")
        c.insert_json5("transport/unicast/qos/enabled", "false")
    if tls is not None:
        for k, v in (
            ("root_ca_certificate", tls.ca),
            ("listen_certificate", tls.cert),
            ("listen_private_key", tls.key),
            ("connect_certificate", tls.cert),
            ("connect_private_key", tls.key),
        ):
            c.insert_json5(f"transport/link/tls/{k}", json.dumps(str(v)))
        c.insert_json5("transport/link/tls/enable_mtls", "true")
        c.insert_json5("transport/link/tls/verify_name_on_connect", "true" if tls.verify_name else "false")
    return c


class ZenohTransport:
    """A Zenoh session in namespace `ns`, announcing `stage` with a liveliness token
    (`poserefer/<ns>/alive/<stage>`) unless `announce` is false."""

    def __init__(
        self,
        namespace: str,
        stage: str,
        *,
        connect: Sequence[str] = (),
        listen: Sequence[str] = (),
        tls: Optional[TlsFiles] = None,
        lowlatency: Optional[bool] = None,
        announce: bool = True,
        connect_timeout: float = 10.0,
        mode: str = "peer",
    ):
        if not connect and not listen:
            raise ValueError("a Zenoh session needs endpoints to connect to or listen on (scouting is off)")
        self.names = pl.Names(namespace)
        self.stage = pl.check_name("stage", stage)
        zenoh.try_init_log_from_env()
        if mode == "client" and not connect:
            raise ValueError("a Zenoh client needs a router to connect to")
        self.mode = mode
        self.session = zenoh.open(config(connect, listen, tls, lowlatency, mode))
        # A put or a query made before a link is up reaches nobody: with endpoints to dial,
        # wait (a while) for the first link. A refused link (another lab's certificate, no
        # TLS on a TLS port) keeps retrying in the background; ports work once it is up.
        if connect and not self.wait_for_peers(1, connect_timeout):
            log.warning("no Zenoh peer connected within %.1f s (endpoints %s)", connect_timeout, list(connect))
        self._token = None
        if announce:
            self._token = self.session.liveliness().declare_token(self.names.zenoh_alive(stage))

    def _linked(self) -> int:
        info = self.session.info
        return len(info.peers_zid()) + len(info.routers_zid())

    def wait_for_peers(self, n: int = 1, timeout: float = 10.0) -> bool:
        """Whether at least `n` peers or routers are connected within `timeout` seconds."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self._linked() >= n:
                return True
            time.sleep(0.01)
        return self._linked() >= n

    def alive_stages(self) -> List[str]:
        """The stages whose liveliness tokens are visible now."""
        prefix = self.names.zenoh_alive_prefix()
        out = set()
        for reply in self.session.liveliness().get(self.names.zenoh_alive_all(), timeout=1.0):
            if reply.ok is not None:
                key = str(reply.ok.key_expr)
                if key.startswith(prefix):
                    out.add(key[len(prefix):])
        return sorted(out)

    def publisher(self, topic: pl.Topic) -> "ZenohPublisher":
        return ZenohPublisher(self, topic)

    def subscriber(self, topic: pl.Topic) -> "ZenohSubscriber":
        return ZenohSubscriber(self, topic)

    def close(self) -> None:
        if self.session is not None:
            if self._token is not None:
                self._token.undeclare()
                self._token = None
            self.session.close()
            self.session = None


class ZenohPublisher:
    """Puts one topic's messages; a latched topic's publisher also answers queries with the
    last one."""

    def __init__(self, t: ZenohTransport, topic: pl.Topic):
        self.topic = topic
        self.key = t.names.zenoh_key(topic.name)
        if pl.ZENOH["lowlatency"] and topic.size > pl.ZENOH["lowlatency_max_message"]:
            raise ValueError(f"{topic.type_name}: {topic.size} bytes do not fit Zenoh's low-latency transport")
        self._publisher = t.session.declare_publisher(
            self.key, congestion_control=zenoh.CongestionControl.BLOCK, express=pl.ZENOH["express"]
        )
        self._last: Optional[bytes] = None
        self._lock = threading.Lock()
        self._queryable = None
        if topic.latched:
            self._queryable = t.session.declare_queryable(self.key, self._answer)

    def _answer(self, query) -> None:
        with self._lock:
            last = self._last
        if last is not None:
            try:
                query.reply(self.key, last)
            except Exception as e:  # pragma: no cover
                log.warning("latched reply on %s: %r", self.key, e)

    def matched(self) -> bool:
        """Whether some subscriber matches this publisher's key now. (`matching_status` is an
        object, always truthy; eclipse-zenoh 1.10's stub types it `bool`: the answer is its
        `.matching`.)"""
        return bool(self._publisher.matching_status.matching)

    def subscribers(self) -> int:
        """1 when some subscriber matches (Zenoh does not count them), else 0."""
        return int(self.matched())

    def send(self, payload: bytes) -> None:
        if len(payload) != self.topic.size:
            raise ValueError(f"{self.topic.name}: {len(payload)} bytes, the message is {self.topic.size}")
        if self._queryable is not None:
            with self._lock:
                self._last = bytes(payload)
        self._publisher.put(payload)

    def close(self) -> None:
        if self._queryable is not None:
            self._queryable.undeclare()
            self._queryable = None
        if self._publisher is not None:
            self._publisher.undeclare()
            self._publisher = None


class ZenohSubscriber:
    """Receives one topic's messages (wire bytes) through a bounded queue; a latched topic's
    last message is asked for once, and comes first."""

    def __init__(self, t: ZenohTransport, topic: pl.Topic):
        self.topic = topic
        self.key = t.names.zenoh_key(topic.name)
        self._queue: "queue.Queue[bytes]" = queue.Queue(SUBSCRIBER_QUEUE)
        self._pending: List[bytes] = []
        self._closed = False
        self._subscriber = t.session.declare_subscriber(self.key, self._on_sample)
        if topic.latched:
            timeout = pl.ZENOH["latched_query_timeout_ms"] / 1000.0
            for reply in t.session.get(self.key, timeout=timeout):
                if reply.ok is not None:
                    self._pending.append(reply.ok.payload.to_bytes())

    def _on_sample(self, sample) -> None:
        b = sample.payload.to_bytes()
        while not self._closed:
            try:
                self._queue.put(b, timeout=0.1)
                return
            except queue.Full:
                continue

    def recv(self, timeout: Optional[float]) -> Optional[bytes]:
        if self._pending:
            return self._pending.pop(0)
        try:
            return self._queue.get(timeout=timeout)
        except queue.Empty:
            return None

    def close(self) -> None:
        self._closed = True
        if self._subscriber is not None:
            self._subscriber.undeclare()
            self._subscriber = None
