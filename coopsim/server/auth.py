"""Identity and access for the network transport, with Zenoh's own mechanisms (docs/protocol.md §6).

* **The server is pinned by certificate (TLS).** ``coopsim serve`` listens on ``tls/HOST:PORT`` with
  its certificate and private key; every robot connects with the certificate of the CA that signed
  it as its only root (``root_ca_certificate``), so a process squatting the port during a restart
  cannot complete the TLS handshake: the robot never receives its acks or maps.
* **Robots authenticate with a password** (Zenoh ``usrpwd``: user = robot id). The server reads the
  users file (``robot_id:password`` per line, Zenoh's ``dictionary_file`` format) and refuses any
  session without a valid pair.
* **Each robot id is bound to its credential by a message code**: a robot signs every message it
  puts (HMAC-SHA256 keyed by its password and its id, the first ``MAC_BYTES`` bytes, in the Zenoh
  attachment; :func:`sign`), and the server checks it against the password of the robot whose key
  (``<prefix>/up/R``) it was put under before it copies anything further, decodes or queues it
  (:func:`verify`). A put under robot R's key by any other peer is refused with the code
  ``forbidden`` and counted (``ServerStats.errors["forbidden"]``), without a reply (R did not send
  it). The server still refuses a message whose ``robot_id`` differs from its key
  (``robot_mismatch``).
* **An access-control list** (Zenoh ``access_control``, default deny) built from the users file lets
  an authenticated robot put only under ``<prefix>/up/*`` (where the code above decides), subscribe
  only to ``<prefix>/down/R`` and ``<prefix>/map``, query only ``<prefix>/query/map``.

Credentials come from one TOML file named on the command line (``coopsim serve --credentials FILE``,
``coopsim run --server-credentials FILE``), paths relative to it, never from the code::

    users = "users.txt"              # robot_id:password lines (server: all robots; a robot: its own)
    certificate = "server.pem"       # server only: its TLS certificate (chain), PEM
    private_key = "server.key"       # server only: its private key, PEM
    ca_certificate = "ca.pem"        # robots only: the CA that signed certificate (pins the server)
"""

from __future__ import annotations

import hashlib
import hmac
import json
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from coopsim.errors import CoopsimError
from coopsim.server.messages import NAME_RE

log = logging.getLogger(__name__)

#: endpoint protocols that carry TLS (the server's certificate is checked by the robot)
TLS_PROTOCOLS = ("tls", "quic")
_KEYS = ("users", "certificate", "private_key", "ca_certificate")
#: bytes of the message code a robot attaches to each message (truncated HMAC-SHA256)
MAC_BYTES = 16
_MAC_CONTEXT = b"coopsim-message-code-v1/"


def mac_key(robot_id: str, password: str) -> bytes:
    """The key robot ``robot_id`` signs its messages with (derived from its password and its id, so a
    code made for one robot's key never verifies under another's)."""
    return hmac.new(
        password.encode("utf-8"), _MAC_CONTEXT + robot_id.encode("utf-8"), hashlib.sha256
    ).digest()


def sign(key: bytes, data: bytes) -> bytes:
    """The message code of ``data`` (what the robot attaches to its put)."""
    return hmac.digest(key, data, "sha256")[:MAC_BYTES]


def verify(key: bytes, data: bytes, code: bytes | None) -> bool:
    """Does ``code`` sign ``data`` with ``key``? (constant-time comparison)"""
    return code is not None and len(code) == MAC_BYTES and hmac.compare_digest(sign(key, data), code)


class CredentialsError(CoopsimError):
    """A credentials file (or a file it names) that cannot be used; the message names file and field."""


@dataclass(frozen=True)
class Credentials:
    """What a credentials file gives (any field may be absent; each side checks what it needs)."""

    source: Path
    users_file: Path | None = None
    users: dict[str, str] = field(default_factory=dict)
    certificate: Path | None = None
    private_key: Path | None = None
    ca_certificate: Path | None = None


def _read_users(path: Path, where: str) -> dict[str, str]:
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise CredentialsError(f"{where}: cannot read {path}: {exc}") from None
    users: dict[str, str] = {}
    for n, line in enumerate(text.splitlines(), 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        name, sep, password = line.partition(":")
        if not sep or not NAME_RE.match(name) or not password:
            raise CredentialsError(f"{path}: line {n}: expected robot_id:password (robot id like atrvjr_0)")
        if name in users:
            raise CredentialsError(f"{path}: line {n}: robot {name!r} listed twice")
        users[name] = password
    if not users:
        raise CredentialsError(f"{where}: {path} lists no robot_id:password line")
    return users


def load_credentials(path: str | Path) -> Credentials:
    """Read a credentials file (TOML, see the module doc); CredentialsError names file and field."""
    from coopsim.scenario.limits import TomlLimitError, parse_toml

    p = Path(path)
    try:
        data = parse_toml(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise CredentialsError(f"{p}: cannot read credentials file: {exc}") from None
    except TomlLimitError as exc:
        raise CredentialsError(f"{p}: {exc}") from None
    unknown = sorted(set(data) - set(_KEYS))
    if unknown:
        raise CredentialsError(f"{p}: {unknown[0]}: unknown key (expected {', '.join(_KEYS)})")
    files: dict[str, Path] = {}
    for key in _KEYS:
        v = data.get(key)
        if v is None:
            continue
        if not isinstance(v, str) or not v:
            raise CredentialsError(f"{p}: {key}: expected a file name")
        f = (p.parent / v).resolve()
        if not f.is_file():
            raise CredentialsError(f"{p}: {key}: no such file {f}")
        files[key] = f
    users = _read_users(files["users"], f"{p}: users") if "users" in files else {}
    return Credentials(
        source=p,
        users_file=files.get("users"),
        users=users,
        certificate=files.get("certificate"),
        private_key=files.get("private_key"),
        ca_certificate=files.get("ca_certificate"),
    )


def _need(creds: Credentials, keys: tuple[str, ...], side: str) -> None:
    missing = [k for k in keys if not getattr(creds, "users_file" if k == "users" else k)]
    if missing:
        raise CredentialsError(f"{creds.source}: {missing[0]}: required for the {side}")


def check_tls_endpoints(endpoints: list[str], creds: Credentials) -> None:
    bad = [e for e in endpoints if e.split("/", 1)[0] not in TLS_PROTOCOLS]
    if bad:
        raise CredentialsError(
            f"{creds.source}: with credentials the address must be tls/HOST:PORT (the server's "
            f"certificate is what robots check), got {bad[0]}"
        )


def acl(users: list[str], prefix: str) -> dict[str, Any]:
    """Zenoh ``access_control`` for the server: default deny; an authenticated robot may put under
    ``up/*`` (the server checks each message's code against the robot its key names, see the module
    doc: a put under another robot's key is refused ``forbidden`` and counted, which a put dropped by
    Zenoh could not be), subscribe to down/R and the map, query the map; the server's own
    declarations and replies flow out to every authenticated robot."""
    rules: list[dict[str, Any]] = [
        {
            "id": "server_out",
            "messages": ["put", "declare_subscriber", "declare_queryable", "reply"],
            "flows": ["egress"],
            "permission": "allow",
            "key_exprs": [f"{prefix}/**"],
        },
        {
            "id": "map_query",
            "messages": ["query", "declare_subscriber"],
            "flows": ["ingress"],
            "permission": "allow",
            "key_exprs": [f"{prefix}/query/map", f"{prefix}/map"],
        },
        {
            "id": "up_put",
            "messages": ["put"],
            "flows": ["ingress"],
            "permission": "allow",
            "key_exprs": [f"{prefix}/up/*"],
        },
    ]
    subjects, policies = [], []
    for k, r in enumerate(users):
        rules.append(
            {
                "id": f"robot_{k}",
                "messages": ["declare_subscriber"],
                "flows": ["ingress"],
                "permission": "allow",
                "key_exprs": [f"{prefix}/up/{r}", f"{prefix}/down/{r}"],
            }
        )
        subjects.append({"id": f"user_{k}", "usernames": [r]})
        policies.append(
            {"rules": ["server_out", "map_query", "up_put", f"robot_{k}"], "subjects": [f"user_{k}"]}
        )
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def apply_server(cfg: Any, creds: Credentials, prefix: str) -> None:
    """Add the server's TLS identity, the robots' password dictionary and the ACL to a zenoh.Config."""
    _need(creds, ("users", "certificate", "private_key"), "server")
    cfg.insert_json5("transport/link/tls/listen_certificate", json.dumps(str(creds.certificate)))
    cfg.insert_json5("transport/link/tls/listen_private_key", json.dumps(str(creds.private_key)))
    cfg.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(creds.users_file)))
    cfg.insert_json5("access_control", json.dumps(acl(sorted(creds.users), prefix)))


def apply_client(cfg: Any, creds: Credentials, robot_id: str) -> None:
    """Add a robot's password and the server's pinned CA to a zenoh.Config."""
    _need(creds, ("users", "ca_certificate"), "robots")
    if robot_id not in creds.users:
        raise CredentialsError(f"{creds.source}: users: no password for robot {robot_id!r}")
    cfg.insert_json5("transport/auth/usrpwd/user", json.dumps(robot_id))
    cfg.insert_json5("transport/auth/usrpwd/password", json.dumps(creds.users[robot_id]))
    cfg.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(creds.ca_certificate)))


def write_local_credentials(
    folder: str | Path, robots: dict[str, str], name: str = "server", host: str = "127.0.0.1"
) -> tuple[Path, Path]:
    """Write a throw-away PKI and credentials into ``folder`` for local tests and benchmarks: a CA
    (``<name>_ca.pem``), a server certificate for ``host`` signed by it (``<name>.pem``/``.key``),
    ``users.txt`` from ``robots`` (robot id -> password) and the two credentials files; returns
    (server file, robots file). Needs the ``cryptography`` package (the ``dev`` extra). Real
    deployments make their certificates with their own PKI (docs/protocol.md)."""
    import datetime
    import ipaddress

    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    d = Path(folder)
    d.mkdir(parents=True, exist_ok=True)
    now = datetime.datetime.now(datetime.UTC)

    def save(stem: str, cert: Any, key: Any) -> None:
        (d / f"{stem}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        (d / f"{stem}.key").write_bytes(
            key.private_bytes(
                serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
            )
        )
        (d / f"{stem}.key").chmod(0o600)

    def build(subject: Any, issuer: Any, public: Any) -> Any:
        return (
            x509.CertificateBuilder()
            .subject_name(subject)
            .issuer_name(issuer)
            .public_key(public)
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(days=1))
            .not_valid_after(now + datetime.timedelta(days=30))
        )

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, f"coopsim {name} CA")])
    ca = (
        build(ca_name, ca_name, ca_key.public_key())
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .sign(ca_key, hashes.SHA256())
    )
    save(f"{name}_ca", ca, ca_key)
    key = ec.generate_private_key(ec.SECP256R1())
    try:
        san: Any = x509.IPAddress(ipaddress.ip_address(host))
    except ValueError:
        san = x509.DNSName(host)
    cert = (
        build(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, host)]), ca_name, key.public_key())
        .add_extension(x509.SubjectAlternativeName([san, x509.DNSName("localhost")]), critical=False)
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH]), critical=False)
        .sign(ca_key, hashes.SHA256())
    )
    save(name, cert, key)
    users = d / "users.txt"
    users.write_text("".join(f"{r}:{p}\n" for r, p in robots.items()))
    users.chmod(0o600)
    server = d / f"{name}.toml"
    server.write_text(f'users = "users.txt"\ncertificate = "{name}.pem"\nprivate_key = "{name}.key"\n')
    robots_file = d / f"{name}_robots.toml"
    robots_file.write_text(f'users = "users.txt"\nca_certificate = "{name}_ca.pem"\n')
    return server, robots_file
