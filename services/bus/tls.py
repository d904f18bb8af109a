"""`--tls DIR` / $SGTM_TLS: the Zenoh TLS settings of one session, from the files `sgtm certs` wrote.

Mutual TLS: the router proves itself to every session and every session to the router, each
with its identity's certificate (`DIR/<identity>.pem`), both signed by `DIR/ca.pem`. A bus
endpoint `tcp/HOST:PORT` becomes `tls/HOST:PORT`, so the same `--bus` works with and without.
"""

from __future__ import annotations

import os
from pathlib import Path


class TlsError(RuntimeError):
    pass


def tls_dir(arg: str | None = None) -> str | None:
    """`--tls DIR`, else $SGTM_TLS, else None (plain TCP on loopback)."""
    return arg or os.environ.get("SGTM_TLS") or None


def add_tls_arg(p) -> None:
    p.add_argument("--tls", default=None, metavar="DIR",
                   help="join the bus over mutual TLS with DIR/<identity>.pem, made by `sgtm certs` "
                        "(default: $SGTM_TLS; none: plain TCP)")


def export_tls(arg: str | None) -> str | None:
    """`--tls DIR` for this process and every process it starts (recorder, services, router):
    $SGTM_TLS, made absolute since children may run elsewhere. Returns the directory in force."""
    if arg:
        os.environ["SGTM_TLS"] = str(Path(arg).resolve())
    return tls_dir()


def tls_endpoints(endpoints: list[str]) -> list[str]:
    out = []
    for e in endpoints:
        proto, _, rest = e.partition("/")
        if proto not in ("tcp", "tls"):
            raise TlsError(f"bus endpoint {e!r}: with TLS the bus is tcp/ or tls/HOST:PORT")
        out.append(f"tls/{rest}")
    return out


def files(directory: str, identity: str) -> dict[str, str]:
    """ca.pem, `<identity>.pem` and `.key` in `directory`; TlsError names what is missing."""
    d = Path(directory)
    paths = {"ca": d / "ca.pem", "cert": d / f"{identity}.pem", "key": d / f"{identity}.key"}
    missing = [str(p) for p in paths.values() if not p.is_file()]
    if missing:
        raise TlsError(f"no TLS files for identity {identity!r}: {', '.join(missing)} missing "
                       f"(`sgtm certs --out {directory}` makes them)")
    return {k: str(p.resolve()) for k, p in paths.items()}


def link_config(directory: str, identity: str, mode: str) -> dict:
    """The `transport/link/tls` section for a session of `identity` in `mode`."""
    f = files(directory, identity)
    side = "listen" if mode == "router" else "connect"
    return {
        "root_ca_certificate": f["ca"],
        f"{side}_certificate": f["cert"],
        f"{side}_private_key": f["key"],
        "enable_mtls": True,  # the router asks every session for its certificate (no certificate: no session)
        "verify_name_on_connect": True,  # a session checks the router's name against the endpoint's host
    }
