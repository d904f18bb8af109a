"""`python -m services.router` / `sgtm bus`: a Zenoh session in router mode on the bus endpoint.

No zenohd is needed. It listens on loopback by default (tcp/127.0.0.1:7447); give
`--bus tcp/0.0.0.0:7447` to serve other hosts, and `--tls DIR` (certificates from `sgtm certs`)
for mutual TLS with the access control of services/bus/acl.py (see docs/tls.md).
"""

from __future__ import annotations

import argparse
import logging

from services.bus import add_tls_arg, bus_endpoints, setup_logging, stop_on_signals
from services.bus.session import BusError, open_session
from services.bus.tls import TlsError, tls_dir, tls_endpoints

log = logging.getLogger("sgtm.router")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="sgtm bus", description="Run the Zenoh router of the sgtm bus.")
    p.add_argument("--bus", default=None, help="endpoint(s) to listen on (default: $SGTM_BUS or tcp/127.0.0.1:7447)")
    add_tls_arg(p)
    args = p.parse_args(argv)
    setup_logging("bus")
    stop = stop_on_signals()
    endpoints = bus_endpoints(args.bus)
    tls = tls_dir(args.tls)
    try:
        if tls:
            endpoints = tls_endpoints(endpoints)
        session = open_session("router", endpoints, connect_timeout=0, tls=tls, identity="router")
    except (BusError, TlsError) as e:
        log.error("%s (is another router already listening there?)", e)
        return 2
    how = f" (mutual TLS with {tls}/ca.pem, access control on)" if tls else ""
    log.info("router listening on %s%s", ", ".join(endpoints), how)
    try:
        while not stop.wait(0.5):
            pass
    finally:
        session.close()
    log.info("router stopped")
    return 0

