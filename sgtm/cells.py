"""Cells on many hosts, sharing one Zenoh router: `sgtm up --join` checks that its cell's name is
free on the bus it joins; `sgtm bench --cells` finds the cells, checks that each runs every
service, and asks whether one is idle before it sends a rollout there (docs/hosts.md).

Every check reads liveliness through the router, so a cell on another host counts as one here.
"""

from __future__ import annotations

import re

from schemas import messages as m
from services.bus import Bus, BusError

_NAME = re.compile(r"^[A-Za-z0-9_.\-]+$")  # a key chunk (schemas/keys.py)


class CellError(ValueError):
    """Bad input about cells; the message is one line that says what to do."""


def no_router(endpoint: str) -> CellError:
    return CellError(f"no Zenoh router answers at {endpoint} (start one on that host: `sgtm bus --bus tcp/0.0.0.0:7447`)")


def probe(endpoint: str, connect_timeout: float = 5.0, tls: str | None = None) -> Bus:
    """A session on the bus at `endpoint` that sends nothing, for looking at its cells (over TLS
    with the certificates of `tls`, else of $SGTM_TLS when set)."""
    try:
        return Bus(endpoint, name="probe", connect_timeout=connect_timeout, tls=tls)
    except BusError:
        raise no_router(endpoint) from None


def check_free(endpoint: str, cell: str, tls: str | None = None) -> None:
    """`sgtm up --join`: the router answers, and no services of `cell` run there yet (two cells of
    one name would answer each other's requests)."""
    with probe(endpoint, tls=tls) as bus:
        there = bus.alive_cells().get(cell)
    if there:
        raise CellError(f"cell {cell!r} already runs on the bus at {endpoint} ({', '.join(sorted(there))}); "
                        f"give this one another --cell")


def resolve(bus: Bus, arg: str, needed: tuple[str, ...]) -> list[str]:
    """The cells `--cells` names ("all": those whose orchestrator holds liveliness), each checked to
    run every service in `needed`; CellError says which is missing where."""
    found = bus.alive_cells()
    where = ",".join(bus.endpoints)
    if arg == "all":
        names = sorted(c for c, services in found.items() if "orchestrator" in services)
        if not names:
            raise CellError(f"no cell on the bus at {where} (no orchestrator holds liveliness; start one with `sgtm up --join`)")
    else:
        names = list(dict.fromkeys(n.strip() for n in arg.split(",") if n.strip()))
        bad = [n for n in names if not _NAME.match(n)]
        if not names or bad:
            raise CellError(f"--cells wants NAME,NAME,... or all (letters, digits, _ . - only); got {arg!r}")
        unknown = [n for n in names if n not in found]
        if unknown:
            there = ", ".join(sorted(found)) or "none"
            raise CellError(f"no cell {', '.join(map(repr, unknown))} on the bus at {where} (cells there: {there})")
    for n in names:
        missing = sorted(set(needed) - found[n])
        if missing:
            raise CellError(f"cell {n!r} runs no {', '.join(missing)} (is its `sgtm up` still starting?)")
    return names


def idle(bus: Bus) -> bool:
    """Whether the cell's orchestrator runs no rollout now (it answers Pings at once, even busy)."""
    return bus.call("orchestrator", m.Ping(id=""), timeout=10).text.startswith("idle")
