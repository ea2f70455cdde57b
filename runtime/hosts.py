"""The hosts file: where each machine of a split run listens, and the TLS files it links with.

    robot: {listen: "tls/192.0.2.10:7447", control: "tls/192.0.2.10:7448",
             ca: certs/ca.pem, cert: certs/robot.pem, key: certs/robot.key}
    base: {listen: "tls/192.0.2.20:7447", control: "tls/192.0.2.20:7448",
             ca: certs/ca.pem, cert: certs/base.pem, key: certs/base.key}

With it `rvdslam run graph.yaml --machine robot --hosts hosts.yaml` is all a machine needs:
the endpoints to listen on and to reach, and the certificates for mutual TLS and the graph's
access control (`runtime.security`; only the running machine's own `cert` and `key` must be on
it). Paths are relative to the file's folder. It is read with the graph files' guarded loader
(`runtime.yamlfile`) and checked like them: unknown keys, malformed endpoints, half-given
certificates are usage errors naming the file, line and machine.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml
from pydantic import ValidationError

from rvdslam.runtime import yamlfile
from rvdslam.runtime.graph_schema import ENDPOINT_RULE, MachineEntry
from rvdslam.runtime.security import TlsFiles

TLS_KEYS = ("ca", "cert", "key")


class HostEntry(MachineEntry):
    """One machine of the hosts file: its endpoints and, for TLS, its files."""

    ca: str | None = None  # the CA certificate (ca.pem of `rvdslam certs init`)
    cert: str | None = None  # the machine's certificate, common name = the machine
    key: str | None = None  # its private key


class HostsError(ValueError):
    """A hosts file that cannot be used (a usage error: exit 2)."""


def load_hosts(path: Path) -> dict[str, HostEntry]:
    """The machines of a hosts file, checked."""
    try:
        if path.stat().st_size > yamlfile.MAX_BYTES:
            raise HostsError(f"hosts file {path}: over {yamlfile.MAX_BYTES:,} bytes")
        raw, lines, _ = yamlfile.load(path.read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError, yamlfile.YamlLimitError) as exc:
        raise HostsError(f"hosts file {path}: {exc}") from exc
    if raw is None:
        return {}
    if not isinstance(raw, dict):
        raise HostsError(f"hosts file {path}: expected a mapping machine -> {{listen: ...}}")
    hosts = {}
    for name, entry in raw.items():
        where = f"{path}:{lines.get((str(name),), '?')}: machine {name!r}"
        try:
            hosts[str(name)] = HostEntry.model_validate(entry or {})
        except ValidationError as exc:
            err = exc.errors()[0]
            field = ".".join(str(p) for p in err["loc"])
            line = lines.get((str(name), *(str(p) for p in err["loc"][:1])))
            where = f"{path}:{line or '?'}: machine {name!r}"
            hint = f"valid keys: {', '.join(HostEntry.model_fields)}; endpoints: {ENDPOINT_RULE}"
            what = "unknown key" if err["type"] == "extra_forbidden" else err["msg"]
            raise HostsError(f"{where}: {field}: {what} ({hint})") from exc
        given = [k for k in TLS_KEYS if getattr(hosts[str(name)], k)]
        if given and len(given) < len(TLS_KEYS):
            raise HostsError(f"{where}: give ca, cert and key together (only {', '.join(given)})")
    return hosts


def tls_files(path: Path, hosts: dict[str, HostEntry], machine: str) -> TlsFiles | None:
    """The TLS files the hosts file names for `machine` (paths relative to it), or None."""
    entry = hosts.get(machine)
    if entry is None or entry.ca is None or entry.cert is None or entry.key is None:
        return None
    base = path.resolve().parent
    return TlsFiles(base / entry.ca, base / entry.cert, base / entry.key, origin=str(path))


def endpoints(hosts: dict[str, HostEntry]) -> dict[str, dict[str, Any]]:
    """Machine -> {listen, control}, as a graph's `machines:` gives them."""
    return {
        name: h.model_dump(exclude_none=True, exclude=set(TLS_KEYS)) for name, h in hosts.items()
    }
