"""`rvdslam certs`: the certificate authority and certificates for running across machines.

    rvdslam certs init DIR                  a new CA in DIR (ca.pem, ca.key; DIR made 0700)
    rvdslam certs issue DIR NAME [--host H] a key and certificate with common name NAME
                                            (a machine of the graph, or `operator` for ctl)

Copy DIR/ca.pem and a machine's NAME.pem and NAME.key to that machine only; ca.key stays with
whoever issues certificates.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add_command(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "certs",
        help="make a CA and the certificates for mutual TLS between machines",
        description=__doc__.split("\n\n")[1] if __doc__ else None,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    verbs = p.add_subparsers(dest="verb", required=True, metavar="VERB")
    v = verbs.add_parser("init", help="make a new certificate authority in DIR")
    v.add_argument("dir", type=Path)
    v = verbs.add_parser("issue", help="issue a key and certificate for NAME, signed by the CA")
    v.add_argument("dir", type=Path)
    v.add_argument("name", help="a machine of the graph, or `operator` (may use ctl and status)")
    v.add_argument(
        "--host",
        action="append",
        default=[],
        help="address or host name the machine is reached at (repeatable)",
    )


def cmd_certs(args: argparse.Namespace) -> int:
    from rvdslam.runtime import keys, security

    try:
        if args.verb == "init":
            path = security.init_ca(args.dir)
        else:
            keys.check_name("certificate name", args.name)
            path = security.issue(args.dir, args.name, args.host)
    except (security.CertError, keys.NameRefused) as exc:
        print(f"rvdslam certs: error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {path} (and its key, mode 0600)")
    return 0
