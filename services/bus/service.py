"""The request/reply server loop every service runs, and the common service command line."""

from __future__ import annotations

import argparse
import ctypes
import logging
import os
import queue
import signal
import sys
import threading
import traceback
import zlib
from typing import Any, Callable, Optional

import msgspec
import zenoh

from schemas import codec, keys
from schemas.messages import ErrorReply, Message, Ping, Pong
from services.bus import provenance
from services.bus.replies import ReplyCache
from services.bus.session import Bus, BusError, default_cell
from services.bus.tls import add_tls_arg

log = logging.getLogger("sgtm.service")

Handler = Callable[[Any], Message]
WEIGHT_ARGS = ("weights", "verifier")  # command-line options that name weight files
# Looks at each request as it arrives, before it waits for the worker: a reply to send at once
# (the orchestrator's "busy"), or None to queue the request for the handler.
Admit = Callable[[codec.Header, bytes], Optional[Message]]


class Service:
    """Serves `<service>/req` of one cell: decode, handle, reply on `<service>/rep`.

    Requests are handled one at a time, in arrival order, by one worker thread, so a service
    is deterministic. A payload that does not decode gets an ErrorReply (malformed) when its
    id can be read, else it is dropped with a log line (there is no one to answer); a handler
    that raises gets an ErrorReply (failed). Nothing a payload holds stops the service.
    """

    def __init__(self, bus: Bus, name: str, handler: Handler, request_type: Any = None, admit: Admit | None = None,
                 info: dict[str, str] | None = None):
        self.bus, self.name, self.handler, self.admit = bus, name, handler, admit
        self.info = dict(info or {})  # answered in every Pong (services/bus/provenance.py)
        self.request_type = request_type or keys.type_of(bus.key(name, "req"))
        if self.request_type is None:
            raise ValueError(f"no request type declared for service {name!r} in schemas/keys.py")
        self.served = self.dropped = 0
        self._answered = ReplyCache()  # recent replies by request fingerprint (retries)

    def handle(self, payload: bytes, header: codec.Header | None = None) -> Message | None:
        """The reply to one request payload; None for a malformed one without a readable id."""
        header = header or codec.peek(payload)
        try:
            request = codec.decode(payload, self.request_type)
        except codec.SchemaError as e:
            if not header.id:
                self.dropped += 1
                log.warning("%s: dropped a malformed request of %d bytes with no readable id: %s",
                            self.name, len(payload), str(e)[:300])
                return None
            log.warning("%s: malformed request %r: %s", self.name, header.id[:100], str(e)[:300])
            return ErrorReply(id=header.id, service=self.name, reason=str(e), kind="malformed")
        if isinstance(request, Ping):
            return Pong(id=request.id, service=self.name, text=request.text, info=self.info)
        try:
            reply = self.handler(request)
        except Exception as e:
            log.error("%s: handler failed on %s:\n%s", self.name, request.id, traceback.format_exc())
            return ErrorReply(id=request.id, service=self.name, reason=f"{type(e).__name__}: {e}", kind="failed")
        return msgspec.structs.replace(reply, id=request.id)

    def serve(self, stop: threading.Event) -> None:
        """Serve until `stop` is set. Requests wait in a Zenoh FIFO channel (handed over in
        Rust, cheaper than a Python queue) and are handled by one worker thread. With `admit`,
        a dispatcher thread looks at each request first and answers it at once or queues it,
        so the worker being busy never delays that answer."""
        sub = self.bus.session.declare_subscriber(self.bus.key(self.name, "req"), zenoh.handlers.FifoChannel(1024))
        if self.admit is None:
            threads = [threading.Thread(target=self._work, args=((s.payload.to_bytes() for s in sub),),
                                        name=f"{self.name}-worker", daemon=True)]
        else:
            admitted: queue.Queue = queue.Queue()
            threads = [threading.Thread(target=self._dispatch, args=(sub, admitted), name=f"{self.name}-admit", daemon=True),
                       threading.Thread(target=self._work, args=(iter(admitted.get, None),), name=f"{self.name}-worker",
                                        daemon=True)]
        for t in threads:
            t.start()
        self.bus.announce(self.name)  # alive only once the request subscription is up
        log.info("%s serving in cell %r on %s", self.name, self.bus.cell, ", ".join(self.bus.endpoints))
        while not stop.wait(0.2):
            if not all(t.is_alive() for t in threads):
                raise RuntimeError(f"{self.name}: request worker died")
        sub.undeclare()  # ends the iteration over the channel (and the dispatcher's end ends the worker's)
        for t in threads:
            t.join(timeout=30)

    def _dispatch(self, sub, admitted: queue.Queue) -> None:
        try:
            for sample in sub:
                payload = sample.payload.to_bytes()
                try:
                    reply = self.admit(codec.peek(payload), payload)
                except Exception:  # the worker answers it (malformed, or its handler's reply)
                    log.exception("%s: admission failed on a request of %d bytes", self.name, len(payload))
                    reply = None
                if reply is None:
                    admitted.put(payload)
                else:
                    self.bus.publish(self.name, "rep", reply)
        finally:
            admitted.put(None)

    def _work(self, payloads) -> None:
        for payload in payloads:
            try:
                self._serve_one(payload)
            except Exception:  # one request's trouble (publishing its reply) never ends the worker
                log.exception("%s: serving a request of %d bytes failed", self.name, len(payload))
            release_free_memory()

    def _serve_one(self, payload: bytes) -> None:
        # a retry (the same bytes: id and stamp) of a request already handled gets the same
        # reply again, so a motion is executed at most once; the fingerprint is the client
        # (in the id), the header and a CRC of the bytes (a cryptographic hash of a 2 MB
        # frame cost 2.4 ms a request). A request without an id is never taken for a retry.
        h = codec.peek(payload)
        key = self.bus.key(self.name, "rep")
        seen = (h.type, h.id, h.stamp_ns, len(payload), zlib.crc32(payload))
        out = self._answered.get(seen) if h.id else None
        if out is None:
            reply = self.handle(payload, h)
            if reply is None:
                return
            _, out = self.bus.encode_for(key, reply)
            if h.id:
                self._answered.put(seen, out)
        self.bus.put(key, out)
        self.served += 1


def _libc_trim():
    try:
        return ctypes.CDLL("libc.so.6").malloc_trim
    except (OSError, AttributeError):  # not glibc: nothing to hand back this way
        return None


_TRIM = _libc_trim()


def release_free_memory() -> None:
    """Hand the heap's free memory back to the system after a request (under 1 ms). Without it
    a request's peak (a frame as float arrays, a rollout's pixel maps) stays resident wherever a
    live object sits above it in the heap: bench/soak.py saw the orchestrator step up 47 MB in
    one rollout of 50 and keep it for the 19 rollouts after, though nothing leaked."""
    if _TRIM is not None:
        _TRIM(0)


def add_bus_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--bus", default=None, help="Zenoh endpoint(s), comma-separated (default: $SGTM_BUS or tcp/127.0.0.1:7447)")
    p.add_argument("--cell", default=None, help="robot cell, the key prefix sgtm/<cell>/ (default: $SGTM_CELL or 'default')")
    add_tls_arg(p)


def setup_logging(name: str) -> None:
    level = os.environ.get("SGTM_LOG", "INFO").upper()
    logging.basicConfig(level=level, format=f"%(levelname)s {name}: %(message)s", stream=sys.stderr)


def stop_on_signals() -> threading.Event:
    """An event set by SIGINT or SIGTERM, so a service finishes its request and exits cleanly."""
    stop = threading.Event()

    def on_signal(signum: int, _frame: Any) -> None:
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    return stop


def run_service(
    name: str,
    make_handler: Callable[[argparse.Namespace, Bus], Handler],
    argv: list[str] | None = None,
    description: str = "",
    add_args: Callable[[argparse.ArgumentParser], None] | None = None,
    request_type: Any = None,
    prog: str | None = None,
) -> int:
    """The whole life of a service process: parse args, connect, serve until SIGINT/SIGTERM."""
    p = argparse.ArgumentParser(prog=prog or f"python -m services.{name}", description=description)
    add_bus_args(p)
    if add_args:
        add_args(p)
    args = p.parse_args(argv)
    setup_logging(name)
    stop = stop_on_signals()
    try:
        bus = Bus(args.bus, cell=default_cell(args.cell), name=name, tls=args.tls)
    except BusError as e:
        log.error("%s", e)
        return 2
    try:
        handler = make_handler(args, bus)
        # what it runs, for provenance: the weight files it was given
        info = provenance.process_info({k: getattr(args, k, None) for k in WEIGHT_ARGS})
        # a handler with an `admit` method sees each request as it arrives (see Admit)
        Service(bus, name, handler, request_type, getattr(handler, "admit", None), info).serve(stop)
    finally:
        bus.close()
    return 0
