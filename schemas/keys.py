"""The key expressions `sgtm/<cell>/<service>/<topic>`, built here and nowhere else, and the
message type each key carries."""

from __future__ import annotations

import re
from typing import Any, NamedTuple, Union, get_args

from schemas import messages as m

ROOT = "sgtm"
ALL = f"{ROOT}/**"
_CHUNK = re.compile(r"^[A-Za-z0-9_.\-]+$")

# service -> topic -> type. A call is `req` then `rep`; a reply is the result or an ErrorReply.
TOPICS: dict[str, dict[str, Any]] = {
    "sensing": {
        "req": Union[m.FrameRequest, m.Ping],
        "rep": Union[m.CameraFrame, m.Pong, m.ErrorReply],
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
        "state": m.SimState,  # the simulated world: sim services and evaluation only
        "robot": m.RobotState,  # the robot's joints, grippers and tool poses, every backend
        "truth": m.GroundTruth,  # evaluation only
        "stop": m.EmergencyStop,  # `sgtm stop`: every backend halts
        "stopped": m.MotionHalted,
        "reset_pending": m.ResetPending,  # a real cell's reset waits for an operator (`sgtm run` prompts)
        "reset_confirm": m.ResetConfirmed,
    },
    "orchestrator": {
        "req": Union[m.RunRollout, m.Ping],
        "rep": Union[m.RolloutReport, m.Pong, m.ErrorReply],
        "decision": m.PolicyDecision,
        "status": m.RolloutStatus,
    },
}


class Node(NamedTuple):
    """One process of a cell in the data graph: the topics (`<service>/<topic>`, within the
    cell) it publishes and those it subscribes to."""

    publishes: tuple[str, ...]
    subscribes: tuple[str, ...]


_PERCEPTION = ("sensing", "detection", "tracing", "cagepinch")

# The data graph, declared once: who publishes and who subscribes to each key of a cell. The
# bus refuses a service's publication on a key not listed here for it (services.bus), the docs'
# picture is drawn from it (docs/architecture.md), and a test checks both against each other.
GRAPH: dict[str, Node] = {
    "motion": Node(publishes=("motion/rep", "motion/state", "motion/robot", "motion/truth", "motion/stopped",
                              "motion/reset_pending"),
                   subscribes=("motion/req", "motion/stop", "motion/reset_confirm")),
    "sensing": Node(publishes=("sensing/rep",), subscribes=("sensing/req", "motion/state")),
    # perception services keep the frames sensing replies, to resolve requests' FrameRefs
    **{s: Node(publishes=(f"{s}/rep",), subscribes=(f"{s}/req", "sensing/rep")) for s in ("detection", "tracing", "cagepinch")},
    "orchestrator": Node(
        publishes=("orchestrator/rep", "orchestrator/decision", "orchestrator/status", "motion/req",
                   *(f"{s}/req" for s in _PERCEPTION)),
        subscribes=("orchestrator/req", "motion/rep", "motion/truth", *(f"{s}/rep" for s in _PERCEPTION))),
    "recorder": Node(publishes=(), subscribes=("**",)),
    # `sgtm run` and `sgtm bench`: clients of a cell, not services
    "client": Node(publishes=("orchestrator/req", "motion/reset_confirm"),
                   subscribes=("orchestrator/rep", "orchestrator/status", "motion/reset_pending")),
    # `sgtm stop`: the emergency stop, from anywhere on the bus
    "stop": Node(publishes=("motion/stop",), subscribes=("motion/stopped",)),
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


def alive_everywhere(service: str = "*") -> str:
    """A service's liveliness token in every cell of the bus (all services' with "*"): cells on
    many hosts share one bus, and `sgtm bench --cells all` finds them by their orchestrator's."""
    return f"{ROOT}/*/{service if service == '*' else _check(service, 'service')}/alive"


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


def members(t: Any) -> tuple[type, ...]:
    """The message classes a key's declared type admits (a union's members, or the one class)."""
    return get_args(t) or (t,)


def check_publish(publisher: str, k: str, msg: Any) -> None:
    """Raise SchemaError unless `msg` is of the type key `k` carries and, for a process of the
    data graph, `k` is one it publishes: before anything is sent."""
    from schemas.codec import SchemaError, type_name

    what = type(msg).__name__
    t = type_of(k)
    if t is not None and not isinstance(msg, members(t)):
        raise SchemaError(what, "", f"{k} carries {type_name(t)}", action="publish")
    node = GRAPH.get(publisher)
    p = parse(k)
    if node is not None and p is not None and f"{p[1]}/{p[2]}" not in node.publishes:
        raise SchemaError(what, "", f"{publisher} does not publish on {p[1]}/{p[2]} (schemas/keys.py GRAPH: it "
                          f"publishes {', '.join(node.publishes) or 'nothing'})", action="publish")
