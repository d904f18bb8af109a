"""`sgtm certs --out DIR [--host NAME]... [--identity NAME]...`: the TLS files of a cell
(services/bus/certs.py makes them; cryptography is imported only when the verb runs)."""

from __future__ import annotations

import argparse
import sys


def add_parser(sub) -> None:
    from services.bus.acl import IDENTITIES

    p = sub.add_parser("certs", help="make a CA and one TLS certificate per identity for `--tls DIR`")
    p.add_argument("--out", required=True, help="the directory to write ca.pem and <identity>.pem/.key to")
    p.add_argument("--host", action="append", default=[], metavar="NAME",
                   help="another host name or address the certificates name, beside 127.0.0.1 and localhost; repeatable "
                        "(the router's host, at least, for a cell across hosts)")
    p.add_argument("--identity", action="append", default=None, metavar="NAME",
                   help=f"issue only these (default: every identity: {', '.join(IDENTITIES)}); with an existing "
                        "ca.key in --out, the same CA signs them")


def run(args: argparse.Namespace) -> int:
    from services.bus.acl import IDENTITIES

    idents = args.identity or list(IDENTITIES)
    unknown = [i for i in idents if i not in IDENTITIES]
    if unknown:
        print(f"sgtm certs: unknown identity {', '.join(unknown)} (known: {', '.join(IDENTITIES)})", file=sys.stderr)
        return 2
    from services.bus.certs import make_dir

    make_dir(args.out, idents, args.host)
    print(f"sgtm certs: CA and {len(idents)} certificates in {args.out}: {', '.join(idents)}")
    return 0
