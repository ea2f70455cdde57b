"""Running a split graph securely: a certificate authority, mutual TLS, and access control.

`rvdslam certs init DIR` makes a CA (`ca.pem`, `ca.key`); `rvdslam certs issue DIR NAME` a key
and certificate whose common name is NAME, for a machine of a graph or for an operator who may
use `ctl` and `status`. `rvdslam run --certs DIR --machine M` (or a hosts file naming the
machine's files, `runtime.hosts`) then links with Zenoh's TLS
transport, both sides presenting a certificate signed by the CA (`enable_mtls`): a process
without one, or with one of another CA, never gets a link. Over those links Zenoh's
`access_control` (default deny, subjects by certificate common name) lets each machine publish
only its own nodes' outputs and subscribe only to what its nodes consume; control and status
are answered only for the graph's machines and operators.

Peers dial each other by address, and the identity that matters is the common name the access
control checks, so `verify_name_on_connect` is off: a certificate of the CA for the wrong
machine is refused by the access control, not by the TLS handshake.
"""

from __future__ import annotations

import datetime
import ipaddress
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rvdslam.runtime import keys
from rvdslam.runtime.graph import TELEMETRY, Graph

OPERATOR = "operator"  # common name of the certificate `ctl` and `status` present
DAYS = 825
ALL = f"{keys.ROOT}/**"
CONTROL = [keys.run_info("*"), keys.ctl("*", "*"), keys.status("*")]  # operators
PEERS = [keys.run_info("*"), keys.status("*")]  # machines: who is who, telemetry; no commands
TOKENS = [keys.token("*", "node"), keys.token("*", "done")]


class CertError(RuntimeError):
    """A missing or unusable certificate folder or file (a usage error)."""


def _paths(folder: Path, name: str) -> tuple[Path, Path]:
    return folder / f"{name}.pem", folder / f"{name}.key"


def _write_private(path: Path, data: bytes) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def _save(key: Any, cert: Any, cert_path: Path, key_path: Path) -> Path:
    """The key (0600, never overwritten) and the certificate, as PEM."""
    from cryptography.hazmat.primitives import serialization

    pem = serialization.Encoding.PEM
    _write_private(
        key_path,
        key.private_bytes(pem, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()),
    )
    cert_path.write_bytes(cert.public_bytes(pem))
    return cert_path


def _name(cn: str) -> Any:
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def init_ca(folder: Path) -> Path:
    """A new CA in `folder` (made 0700); refuses to overwrite one."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.hazmat.primitives.asymmetric import ec

    cert_path, key_path = _paths(folder, "ca")
    if cert_path.exists() or key_path.exists():
        raise CertError(f"{folder} already holds a CA ({cert_path.name}); use another folder")
    folder.mkdir(mode=0o700, parents=True, exist_ok=True)
    key = ec.generate_private_key(ec.SECP256R1())
    now = datetime.datetime.now(datetime.UTC)
    cert = (
        x509.CertificateBuilder()
        .subject_name(_name("rvdslam CA"))
        .issuer_name(_name("rvdslam CA"))
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=DAYS))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .sign(key, hashes.SHA256())
    )
    return _save(key, cert, cert_path, key_path)


def issue(folder: Path, name: str, hosts: Sequence[str] = ()) -> Path:
    """A key and certificate for `name` (common name), signed by the CA in `folder`."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID

    ca_cert_path, ca_key_path = _paths(folder, "ca")
    cert_path, key_path = _paths(folder, name)
    if name == "ca" or cert_path.exists():
        raise CertError(f"{cert_path} exists already (or 'ca' is the CA's own name)")
    try:
        ca_cert = x509.load_pem_x509_certificate(ca_cert_path.read_bytes())
        ca_key = serialization.load_pem_private_key(ca_key_path.read_bytes(), None)
    except (OSError, ValueError) as exc:
        raise CertError(
            f"{folder}: no CA there ({exc}); make one with: rvdslam certs init"
        ) from exc
    if not isinstance(ca_key, ec.EllipticCurvePrivateKey):
        raise CertError(f"{ca_key_path}: not the EC key `rvdslam certs init` makes")
    alt: list[Any] = [x509.DNSName("localhost"), x509.DNSName(name)]
    for h in ("127.0.0.1", "::1", *hosts):
        try:
            alt.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            alt.append(x509.DNSName(h))
    key = ec.generate_private_key(ec.SECP256R1())
    now = datetime.datetime.now(datetime.UTC)
    cert = (
        x509.CertificateBuilder()
        .subject_name(_name(name))
        .issuer_name(ca_cert.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=DAYS))
        .add_extension(x509.SubjectAlternativeName(alt), critical=False)
        .add_extension(
            x509.ExtendedKeyUsage(
                [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
            ),
            critical=False,
        )
        .sign(ca_key, hashes.SHA256())
    )
    return _save(key, cert, cert_path, key_path)


@dataclass(frozen=True)
class TlsFiles:
    """The CA certificate and one machine's (or operator's) certificate and key; `origin`
    says where they were named (a hosts file), None for a folder of `rvdslam certs`."""

    ca: Path
    cert: Path
    key: Path
    origin: str | None = None


def _files(where: Path | TlsFiles, name: str) -> TlsFiles:
    if isinstance(where, TlsFiles):
        return where
    cert, key = _paths(where, name)
    return TlsFiles(where / "ca.pem", cert, key)


def _missing(where: Path | TlsFiles, path: Path, what: str, name: str) -> CertError:
    if isinstance(where, TlsFiles):
        return CertError(f"{path}: {what} is missing (named for {name!r} in {where.origin})")
    folder = where
    how = "init" if path == folder / "ca.pem" else "issue"
    return CertError(
        f"{path}: {what} is missing; make it with: rvdslam certs {how} {folder}"
        + ("" if how == "init" else f" {name}")
    )


def _check_common_name(cert: Path, name: str) -> None:
    """A certificate for another machine would link, then be denied topic by topic by the
    access control: say so at start instead."""
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    try:
        subject = x509.load_pem_x509_certificate(cert.read_bytes()).subject
    except ValueError as exc:
        raise CertError(f"{cert}: not a PEM certificate ({exc})") from exc
    names = [str(a.value) for a in subject.get_attributes_for_oid(NameOID.COMMON_NAME)]
    if name not in names:
        raise CertError(
            f"{cert}: a certificate for {', '.join(names) or 'nobody'}, not for {name!r}; "
            f"give {name!r} its own (rvdslam certs issue DIR {name})"
        )


def tls_config(where: Path | TlsFiles, name: str) -> dict[str, Any]:
    """Zenoh config entries for mutual TLS as `name`: the files of a `rvdslam certs` folder,
    or those a hosts file names."""
    files = _files(where, name)
    for path, what in (
        (files.ca, "the CA certificate"),
        (files.cert, f"{name}'s certificate"),
        (files.key, "its key"),
    ):
        if not path.is_file():
            raise _missing(where, path, what, name)
    _check_common_name(files.cert, name)
    tls = "transport/link/tls/"
    return {
        tls + "root_ca_certificate": str(files.ca.resolve()),
        tls + "listen_private_key": str(files.key.resolve()),
        tls + "listen_certificate": str(files.cert.resolve()),
        tls + "connect_private_key": str(files.key.resolve()),
        tls + "connect_certificate": str(files.cert.resolve()),
        tls + "enable_mtls": True,
        tls + "verify_name_on_connect": False,
    }


def plain_off_loopback(endpoints: list[str]) -> list[str]:
    """The endpoints that listen without TLS on an address other than loopback."""
    exposed = []
    for ep in endpoints:
        proto, _, rest = ep.partition("/")
        host = rest.rsplit(":", 1)[0].strip("[]")
        if proto == "tls":
            continue
        try:
            loop = ipaddress.ip_address(host).is_loopback
        except ValueError:
            loop = host == "localhost"
        if not loop:
            exposed.append(ep)
    return exposed


# --- access control -----------------------------------------------------------------------
def _data_keys(graph: Graph, producers: set[str], consumers: set[str]) -> list[str]:
    """Data keys of outputs of `producers` consumed by a node of `consumers`."""
    found = set()
    for n in graph.nodes.values():
        if n.name not in consumers:
            continue
        for i in n.inputs.values():
            if i.source_node != TELEMETRY and i.source_node in producers:
                found.add(keys.data("*", i.source_node, i.source_port))
    return sorted(found)


def _rule(rid: str, flows: list[str], messages: list[str], key_exprs: list[str]) -> dict:
    return {
        "id": rid,
        "permission": "allow",
        "flows": flows,
        "messages": messages,
        "key_exprs": key_exprs,
    }


def _peer_rules(graph: Graph, me: str, peer: str) -> list[dict[str, Any]]:
    """What machine `me` lets machine `peer` do over their link, and sends it."""
    mine = {n.name for n in graph.nodes.values() if n.machine == me}
    theirs = {n.name for n in graph.nodes.values() if n.machine == peer}
    inbound, outbound = _data_keys(graph, theirs, mine), _data_keys(graph, mine, theirs)
    rules = [
        _rule(
            f"{peer}-control",
            ["ingress", "egress"],
            ["put", "declare_subscriber", "query", "declare_queryable", "reply"],
            PEERS,
        ),
        _rule(
            f"{peer}-tokens",
            ["ingress", "egress"],
            ["liveliness_token", "declare_liveliness_subscriber", "liveliness_query", "reply"],
            TOKENS,
        ),
    ]
    if inbound:  # their outputs that my nodes consume: they put, I subscribe
        rules += [
            _rule(f"{peer}-puts", ["ingress"], ["put"], inbound),
            _rule(f"{peer}-feeds-me", ["egress"], ["declare_subscriber"], inbound),
        ]
    if outbound:  # my outputs that their nodes consume: they subscribe, I put
        rules += [
            _rule(f"{peer}-subscribes", ["ingress"], ["declare_subscriber"], outbound),
            _rule(f"{peer}-fed", ["egress"], ["put"], outbound),
        ]
    return rules


def access_control(graph: Graph, me: str, operators: tuple[str, ...] = (OPERATOR,)) -> dict:
    """The `access_control` section machine `me` applies (default deny)."""
    # its own other processes (`process:` groups): anything, but publish only its own outputs,
    # so even its own certificate cannot feed it another machine's topics
    own = sorted(keys.data("*", n.name, "*") for n in graph.nodes.values() if n.machine == me)
    subjects = [{"id": me, "cert_common_names": [me]}]
    rules = [
        # `**` never matches an `@` chunk (Zenoh treats them verbatim): name those keys too
        _rule(
            "self",
            ["ingress", "egress"],
            [m for m in _ALL_MESSAGES if m != "put"],
            [ALL, *CONTROL, *TOKENS],
        ),
        _rule("self-puts", ["ingress", "egress"], ["put"], [*own, keys.status("*")]),
    ]
    policies = [{"rules": ["self", "self-puts"], "subjects": [me]}]
    for peer in graph.machine_names():
        if peer == me:
            continue
        subjects.append({"id": peer, "cert_common_names": [peer]})
        peer_rules = _peer_rules(graph, me, peer)
        rules += peer_rules
        policies.append({"rules": [r["id"] for r in peer_rules], "subjects": [peer]})
    if operators:
        subjects.append({"id": "operators", "cert_common_names": list(operators)})
        rules.append(
            _rule(
                "operators-control",
                ["ingress", "egress"],
                ["put", "declare_subscriber", "query", "declare_queryable", "reply"],
                CONTROL,
            )
        )
        policies.append({"rules": ["operators-control"], "subjects": ["operators"]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


_ALL_MESSAGES = [
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "declare_queryable",
    "reply",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
]


def session_security(
    folder: Path | TlsFiles, name: str, graph: Graph | None = None
) -> dict[str, Any]:
    """Zenoh config for a process of machine `name` (with the graph's access control) or for
    an operator's tool (graph None: TLS only; the machines decide what it may do)."""
    conf = tls_config(folder, name)
    if graph is not None:
        conf["access_control"] = access_control(graph, name)
    return conf
