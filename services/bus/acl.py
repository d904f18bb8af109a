"""Who may publish what on a TLS bus: one table, and the router's Zenoh access control made from it.

A session's identity is its certificate's common name (services/bus/certs.py). The router
(the only peer every session talks to) admits a `put` from a session only on the keys its
identity publishes, in any cell; anything else is denied by default. Subscriptions, queries,
replies and liveliness queries are open to every identity the CA signed (the stack needs
them, and the recorder subscribes to everything); a liveliness token only on one's own
`<identity>/alive`, so no one can pose as a running service.
"""

from __future__ import annotations

from schemas import keys

# identity -> the topics (`<service>/<topic>`, within a cell) it may publish. The services,
# the recorder and the clients take theirs from the data graph (schemas/keys.py GRAPH), so the
# bus's own check and the router's agree; the client is `sgtm run`/`bench` and `sgtm stop`.
_COMMANDS = {"motion/req", "motion/stop", "orchestrator/req"}  # what moves the robot (replay/commands.py COMMANDS)
IDENTITIES: dict[str, tuple[str, ...]] = {
    **{s: keys.GRAPH[s].publishes for s in ("orchestrator", "motion", "sensing", "detection", "tracing", "cagepinch")},
    "recorder": (),
    "client": (*keys.GRAPH["client"].publishes, *keys.GRAPH["stop"].publishes),
    # `sgtm replay play`: what a recording holds, except what moves the robot (not even with --force)
    "replay": tuple(f"{s}/{t}" for s, ts in keys.TOPICS.items() for t in ts if f"{s}/{t}" not in _COMMANDS),
    "router": (),
}
# identities that hold a liveliness token of their own name (services.bus Service.announce)
ANNOUNCES = ("orchestrator", "motion", "sensing", "detection", "tracing", "cagepinch", "recorder")

# every message but put/delete: declarations and queries, which carry no commands
_OPEN = ["declare_subscriber", "query", "reply", "declare_queryable", "liveliness_query", "declare_liveliness_subscriber"]


def identity_of(bus_name: str) -> str:
    """The certificate a process of this bus name uses: its own where the table has one, else
    the client's (`sgtm stop`, the launcher's liveliness probe, tools)."""
    return bus_name if bus_name in IDENTITIES else "client"


def may_publish(identity: str, topic: str) -> bool:
    return topic in IDENTITIES.get(identity, ())


def access_control() -> dict:
    """The router's `access_control` config: default deny, one put rule per identity."""
    everyone = [i for i in IDENTITIES if i != "router"]
    rules = [
        {"id": "open", "messages": _OPEN, "flows": ["ingress", "egress"], "permission": "allow", "key_exprs": [keys.ALL]},
        # the router delivers every admitted put, and every token, to whoever subscribed
        {"id": "deliver", "messages": ["put", "liveliness_token"], "flows": ["egress"], "permission": "allow",
         "key_exprs": [keys.ALL]},
    ]
    subjects = [{"id": "everyone", "cert_common_names": everyone}]
    policies = [{"id": "everyone", "rules": ["open", "deliver"], "subjects": ["everyone"]}]
    for ident in everyone:
        mine = [f"{keys.ROOT}/*/{t}" for t in IDENTITIES[ident]]
        if ident in ANNOUNCES:
            mine_tokens = [f"{keys.ROOT}/*/{ident}/alive"]
            rules.append({"id": f"{ident}-alive", "messages": ["liveliness_token"], "flows": ["ingress"],
                          "permission": "allow", "key_exprs": mine_tokens})
        if mine:
            rules.append({"id": f"{ident}-put", "messages": ["put"], "flows": ["ingress"], "permission": "allow",
                          "key_exprs": mine})
        own = [r["id"] for r in rules if r["id"].startswith(f"{ident}-")]
        if own:
            subjects.append({"id": ident, "cert_common_names": [ident]})
            policies.append({"id": ident, "rules": own, "subjects": [ident]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}
