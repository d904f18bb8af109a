"""The key expressions `sgtm/<cell>/<service>/<topic>`, built here and nowhere else, and the
message type each key carries."""

from __future__ import annotations

import re
from typing import Any, Union

from schemas import messages as m

ROOT = "sgtm"
ALL = f"{ROOT}/**"
_CHUNK = re.compile(r"^[A-Za-z0-9_.\-]+$")

# service -> topic -> type. A call is `req` then `rep`; a reply is the result or an ErrorReply.
TOPICS: dict[str, dict[str, Any]] = {
    "sensing": {
        "req": Union[m.FrameRequest, m.Ping],
        "rep": Union[m.CameraFrame, m.Pong, m.ErrorReply],
        "frame": m.CameraFrame,
    },
    "detection": {
        "req": Union[m.DetectRequest, m.Ping],
        "rep": Union[m.DetectResult, m.Pong, m.ErrorReply],
    },
    "tracing": {
        "req": Union[m.TraceRequest, m.Ping],
        "rep": Union[m.TraceResult, m.Pong, m.ErrorReply],
    },
    "cagepinch": {
        "req": Union[m.CagePinchRequest, m.Ping],
        "rep": Union[m.CagePinchResult, m.Pong, m.ErrorReply],
    },
    "motion": {
        "req": Union[m.PrimitiveCommand, m.Ping],
        "rep": Union[m.PrimitiveResult, m.Pong, m.ErrorReply],
        "state": m.SimState,
        "truth": m.GroundTruth,  # evaluation only
    },
    "orchestrator": {
        "req": Union[m.RunRollout, m.Ping],
        "rep": Union[m.RolloutReport, m.Pong, m.ErrorReply],
        "decision": m.PolicyDecision,
        "status": m.RolloutStatus,
    },
}


def _check(chunk: str, what: str) -> str:
    if not _CHUNK.match(chunk or ""):
        raise ValueError(f"{what} {chunk!r} is not a valid key chunk (letters, digits, _ . - only)")
    return chunk


def key(cell: str, service: str, topic: str) -> str:
    return f"{ROOT}/{_check(cell, 'cell')}/{_check(service, 'service')}/{_check(topic, 'topic')}"


def cell_prefix(cell: str) -> str:
    """All keys of one cell, e.g. for a recorder of one rollout."""
    return f"{ROOT}/{_check(cell, 'cell')}/**"


def alive_key(cell: str, service: str) -> str:
    """The liveliness token a service holds while it serves."""
    return key(cell, service, "alive")


def alive_pattern(cell: str) -> str:
    """Every liveliness token of one cell."""
    return f"{ROOT}/{_check(cell, 'cell')}/*/alive"


def parse(k: str) -> tuple[str, str, str] | None:
    """(cell, service, topic) of a key of ours, None for any other key."""
    parts = k.split("/")
    if len(parts) != 4 or parts[0] != ROOT:
        return None
    return parts[1], parts[2], parts[3]


def type_of(k: str) -> Any | None:
    """The declared type (or union) of a key, None when the key's type is not declared."""
    p = parse(k)
    return TOPICS.get(p[1], {}).get(p[2]) if p else None


def with_cell(k: str, cell: str) -> str:
    """The same key in another cell (replaying one cell's recording into another)."""
    p = parse(k)
    if p is None:
        raise ValueError(f"{k!r} is not an sgtm key")
    return key(cell, p[1], p[2])
