"""A Zenoh session with typed publish/subscribe, request/reply over publications and liveliness."""

from __future__ import annotations

import itertools
import json
import logging
import os
import secrets
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import msgspec
import zenoh

from schemas import codec, keys
from schemas.messages import AnyMessage, ErrorReply, Message
from services.bus.acl import access_control, identity_of
from services.bus.tls import TlsError, link_config, tls_dir, tls_endpoints

DEFAULT_BUS = "tcp/127.0.0.1:7447"
DEFAULT_CELL = "default"

log = logging.getLogger("sgtm.bus")
zenoh.init_log_from_env_or("error")


class BusError(RuntimeError):
    """Something on the bus went wrong; the message says what and what to do."""


class BusTimeout(BusError):
    pass


class RemoteError(BusError):
    """A service answered a request with an ErrorReply."""

    def __init__(self, service: str, reason: str, kind: str = "failed"):
        self.service, self.reason, self.kind = service, reason, kind
        super().__init__(f"{service} answered with an error ({kind}): {reason}")


class ServiceGone(BusError):
    """The service lost its liveliness while a call to it was waiting."""


class MissingServices(BusError):
    def __init__(self, missing: list[str], cell: str, waited_s: float):
        self.missing = missing
        super().__init__(
            f"no liveliness from {', '.join(missing)} in cell {cell!r} after {waited_s:.1f} s "
            f"(is it running? `sgtm up` starts the services of compose.yaml)"
        )


def bus_endpoints(arg: str | None = None) -> list[str]:
    """The bus endpoint list: `--bus`, else $SGTM_BUS, else tcp/127.0.0.1:7447 (comma-separated)."""
    raw = arg or os.environ.get("SGTM_BUS") or DEFAULT_BUS
    eps = [e.strip() for e in raw.split(",") if e.strip()]
    for e in eps:
        if "/" not in e:
            raise BusError(f"bus endpoint {e!r} is not a Zenoh locator like tcp/127.0.0.1:7447")
    return eps


def default_cell(arg: str | None = None) -> str:
    return arg or os.environ.get("SGTM_CELL") or DEFAULT_CELL


def zenoh_config(mode: str, endpoints: list[str], tls: str | None = None, identity: str = "client") -> zenoh.Config:
    """Loopback-only by default: explicit endpoints, no multicast scouting, no gossip. With `tls`
    (a `sgtm certs` directory): mutual TLS as `identity`, and a router enforces the access
    control of services/bus/acl.py."""
    c = zenoh.Config()
    if tls:
        endpoints = tls_endpoints(endpoints)
        c.insert_json5("transport/link/tls", json.dumps(link_config(tls, identity, mode)))
        if mode == "router":
            c.insert_json5("access_control", json.dumps(access_control()))
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("scouting/multicast/enabled", "false")
    if mode == "router":
        c.insert_json5("listen/endpoints", json.dumps(endpoints))
        c.insert_json5("timestamping/enabled", "true")
    else:
        c.insert_json5("connect/endpoints", json.dumps(endpoints))
        c.insert_json5("listen/endpoints", "[]")
    return c


def open_session(mode: str, endpoints: list[str], connect_timeout: float, tls: str | None = None,
                 identity: str = "client") -> zenoh.Session:
    """Open a session; a client retries until the router answers or `connect_timeout` passes."""
    deadline = time.monotonic() + connect_timeout
    try:
        config = zenoh_config(mode, endpoints, tls, identity)
    except TlsError as e:
        raise BusError(str(e)) from None
    while True:
        try:
            return zenoh.open(config)
        except zenoh.ZError as e:
            if mode == "router" or time.monotonic() >= deadline:
                what = "listen on" if mode == "router" else "reach a Zenoh router at"
                hint = "" if mode == "router" else " (start one with `sgtm bus`, or `sgtm up`)"
                if tls:
                    hint += f" over TLS as {identity!r} (is the router on TLS, and {tls}/ca.pem its CA?)"
                raise BusError(f"could not {what} {', '.join(endpoints)}{hint}: {e}") from None
            time.sleep(0.1)


@dataclass
class _Pending:
    event: threading.Event = field(default_factory=threading.Event)
    payload: bytes = b""
    gone: bool = False  # the service's liveliness token went while this call waited


class _Caller:
    """The reply subscription of one service, shared by every call to it from this session, and
    a subscription to its liveliness token: a call learns of the service's death the moment its
    token goes. (A check of the token by name every few seconds misses a death when the
    supervisor has restarted the service in between: its new token has the same name.)"""

    def __init__(self, bus: "Bus", service: str):
        self.pending: dict[str, _Pending] = {}
        self.lock = threading.Lock()
        self.sub = bus.subscribe_samples(bus.key(service, "rep"), self._on_reply)
        token = bus.session.liveliness().declare_subscriber(keys.alive_key(bus.cell, service), self._on_token)
        bus._keep.append(token)

    def _on_reply(self, sample: zenoh.Sample) -> None:
        payload = sample.payload.to_bytes()
        rid = codec.peek(payload).id
        with self.lock:
            slot = self.pending.get(rid)
        if slot is not None:
            slot.payload = payload
            slot.event.set()

    def _on_token(self, sample: zenoh.Sample) -> None:
        if sample.kind != zenoh.SampleKind.DELETE:
            return
        with self.lock:
            slots = list(self.pending.values())
        for slot in slots:
            slot.gone = True
            slot.event.set()


class Bus:
    """One Zenoh session of one process, scoped to one cell."""

    def __init__(
        self,
        endpoints: list[str] | str | None = None,
        cell: str | None = None,
        name: str = "client",
        mode: str = "client",
        connect_timeout: float | None = None,
        tls: str | None = None,
    ):
        self.endpoints = endpoints if isinstance(endpoints, list) else bus_endpoints(endpoints)
        self.tls = tls_dir(tls)  # `--tls DIR`, else $SGTM_TLS: its certificate is DIR/<identity>.pem
        self.identity = identity_of(name)
        if self.tls:
            try:
                self.endpoints = tls_endpoints(self.endpoints)
            except TlsError as e:
                raise BusError(str(e)) from None
        self.cell = default_cell(cell)
        keys.key(self.cell, "x", "x")  # validate the cell name early
        self.name = name
        if connect_timeout is None:  # how long a client waits for the router to come up
            connect_timeout = float(os.environ.get("SGTM_CONNECT_TIMEOUT", "10"))
        self.session = open_session(mode, self.endpoints, connect_timeout, self.tls, self.identity)
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._callers: dict[str, _Caller] = {}
        self._lock = threading.Lock()
        self._ids = itertools.count(1)
        # a nonce per session: ids of two processes (two `sgtm run`s) never collide, so a reply
        # or a cached retry reaches only the client that asked
        self.client = f"{name}:{secrets.token_hex(4)}"
        self._keep: list[Any] = []  # subscribers and tokens live as long as the bus

    # --- keys and ids -------------------------------------------------------------------------

    def key(self, service: str, topic: str) -> str:
        return keys.key(self.cell, service, topic)

    def next_id(self) -> str:
        """A request id unique across processes: `<name>:<nonce>:<n>`, the session's nonce and a
        counter. Tools that compare two rollouts match requests to replies within a recording
        and never read the nonce."""
        return f"{self.client}:{next(self._ids)}"

    # --- publish / subscribe ------------------------------------------------------------------

    def put(self, key: str, payload: bytes) -> None:
        """Publish raw bytes. Congestion control BLOCK: a slow link slows us, it never drops."""
        with self._lock:
            pub = self._publishers.get(key)
            if pub is None:
                pub = self.session.declare_publisher(
                    key,
                    congestion_control=zenoh.CongestionControl.BLOCK,
                    reliability=zenoh.Reliability.RELIABLE,
                )
                self._publishers[key] = pub
        pub.put(payload)

    def publish(self, service: str, topic: str, msg: Message) -> Message:
        """Stamp `msg` with the send time (unless set) and publish it on this cell's key."""
        return self.publish_key(self.key(service, topic), msg)

    def publish_key(self, key: str, msg: Message) -> Message:
        """Publish `msg` on `key`; SchemaError, before anything is sent, when the key does not
        carry its type or this process does not publish there (schemas/keys.py GRAPH)."""
        msg, payload = self.encode_for(key, msg)
        self.put(key, payload)
        return msg

    def encode_for(self, key: str, msg: Message) -> tuple[Message, bytes]:
        """`msg` stamped (unless set) and its payload for `key`, checked as `publish_key` does
        (a service keeps its replies' bytes for retries)."""
        keys.check_publish(self.name, key, msg)
        if not msg.stamp_ns:
            msg = msgspec.structs.replace(msg, stamp_ns=codec.now_ns())
        return msg, codec.encode(msg)

    def subscribe(self, key_expr: str, callback: Callable[[str, bytes], None]) -> Any:
        """Raw subscription; `callback(key, payload)` runs on a Zenoh thread: keep it short."""

        def on_sample(sample: zenoh.Sample) -> None:
            try:
                callback(str(sample.key_expr), sample.payload.to_bytes())
            except Exception:  # a failing callback must not kill Zenoh's thread
                log.exception("subscriber callback on %s failed", key_expr)

        sub = self.session.declare_subscriber(key_expr, on_sample)
        self._keep.append(sub)
        return sub

    def subscribe_samples(self, key_expr: str, callback: Callable[[zenoh.Sample], None]) -> Any:
        """Subscription that hands over the whole Zenoh sample (timestamps: the recorder)."""
        sub = self.session.declare_subscriber(key_expr, callback)
        self._keep.append(sub)
        return sub

    def subscribe_typed(self, service: str, topic: str, callback: Callable[[Any], None], t: Any = None) -> Any:
        """Subscription that decodes each payload to the key's type; bad payloads are logged."""
        key = self.key(service, topic)
        t = t or keys.type_of(key) or AnyMessage

        def on_payload(k: str, payload: bytes) -> None:
            try:
                msg = codec.decode(payload, t)
            except codec.SchemaError as e:
                log.warning("dropped a payload on %s: %s", k, e)
                return
            callback(msg)

        return self.subscribe(key, on_payload)

    # --- request / reply ----------------------------------------------------------------------

    def call(self, service: str, request: Message, timeout: float = 10.0, reply_type: Any = None,
             watch_s: float | None = None) -> Any:
        """Send `request` on `<service>/req`, wait for the reply with its id on `<service>/rep`.

        Returns the decoded result; raises RemoteError for an error reply and BusTimeout when no
        reply comes within `timeout` seconds. With `watch_s`, the service's liveliness is checked
        every `watch_s` seconds while waiting, and ServiceGone raised as soon as it is gone (a
        long call to a dead service fails in seconds, not at its timeout).
        """
        with self._lock:
            caller = self._callers.get(service)
            if caller is None:
                caller = self._callers[service] = _Caller(self, service)
        rid = getattr(request, "id", "") or self.next_id()
        request = msgspec.structs.replace(request, id=rid, stamp_ns=request.stamp_ns or codec.now_ns())
        keys.check_publish(self.name, self.key(service, "req"), request)
        slot = _Pending()
        with caller.lock:
            caller.pending[rid] = slot
        try:
            self.put(self.key(service, "req"), codec.encode(request))
            if not self._wait_reply(slot, service, timeout, watch_s):
                raise BusTimeout(
                    f"no reply from {service} to {type(request).__name__} {request.id} within "
                    f"{timeout:g} s on {self.key(service, 'rep')} (is {service} running in cell "
                    f"{self.cell!r}? `sgtm up` starts it)"
                )
        finally:
            with caller.lock:
                caller.pending.pop(request.id, None)
        t = reply_type or keys.type_of(self.key(service, "rep")) or AnyMessage
        reply = codec.decode(slot.payload, t)
        if isinstance(reply, ErrorReply):
            raise RemoteError(service, reply.reason, reply.kind)
        return reply

    def _wait_reply(self, slot: _Pending, service: str, timeout: float, watch_s: float | None) -> bool:
        gone = ServiceGone(f"{service} in cell {self.cell!r} lost its liveliness while a call to it waited "
                           f"(did it crash? see its log)")
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return bool(slot.payload)
            if slot.event.wait(min(watch_s, left) if watch_s else left):
                if slot.payload:
                    return True
                if watch_s:  # woken by the token's going
                    raise gone
                slot.event.clear()  # without a watch, a call waits out its timeout
                if slot.payload:
                    return True
            elif watch_s and service not in self.alive(timeout=min(1.0, watch_s)) and not slot.event.is_set():
                raise gone  # gone before the call was sent: no token went while it waited

    # --- liveliness ---------------------------------------------------------------------------

    def announce(self, service: str) -> Any:
        """Hold the service's liveliness token for as long as this bus lives."""
        token = self.session.liveliness().declare_token(keys.alive_key(self.cell, service))
        self._keep.append(token)
        return token

    def alive(self, timeout: float = 1.0) -> set[str]:
        """The services of this cell that hold a liveliness token now."""
        found = set()
        for reply in self.session.liveliness().get(keys.alive_pattern(self.cell), timeout=timeout):
            if reply.ok is not None:
                parsed = keys.parse(str(reply.ok.key_expr))
                if parsed:
                    found.add(parsed[1])
        return found

    def alive_cells(self, timeout: float = 1.0) -> dict[str, set[str]]:
        """Every cell of the bus that some service holds liveliness in, with those services (cells
        on many hosts share one router; this session's own cell is not special here)."""
        found: dict[str, set[str]] = {}
        for reply in self.session.liveliness().get(keys.alive_everywhere(), timeout=timeout):
            if reply.ok is not None:
                parsed = keys.parse(str(reply.ok.key_expr))
                if parsed:
                    found.setdefault(parsed[0], set()).add(parsed[1])
        return found

    def wait_for(self, services: list[str], timeout: float = 30.0) -> None:
        """Block until every service is alive; MissingServices names those still missing."""
        start = time.monotonic()
        while True:
            missing = sorted(set(services) - self.alive(timeout=min(1.0, max(timeout, 0.1))))
            if not missing:
                return
            if time.monotonic() - start >= timeout:
                raise MissingServices(missing, self.cell, time.monotonic() - start)
            time.sleep(0.1)

    # --- lifetime -----------------------------------------------------------------------------

    def close(self) -> None:
        for obj in reversed(self._keep):
            try:
                obj.undeclare()
            except Exception:
                pass
        self._keep.clear()
        for pub in self._publishers.values():
            try:
                pub.undeclare()
            except Exception:
                pass
        self._publishers.clear()
        self.session.close()

    def __enter__(self) -> "Bus":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
