"""Who may command, publish and read: one notion of authority for REST and Zenoh.

A *subject* is a name: a Zenoh user name (``security.mode = "token"``), a certificate's common
name (``"tls"``), or the subject a REST bearer token stands for (``http.token`` is the first
operator, ``security.read_token`` the first reader). Roles are lists of subjects in the settings:
operators may command (``stabplat/<device>/cmd/**``), readers may subscribe and query, the
gateway alone may publish under ``stabplat/<device>/``.

Zenoh enforces this itself: this module only writes the configuration (user/password
dictionary, TLS with client certificates, access-control rules keyed on the subject) and refuses
settings that contradict themselves (:func:`check`). It never opens a socket; the gateway's one
Zenoh session is opened by the bridge with :func:`session_config`. docs/security.md has the threat
model and what is not protected.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import secrets
import tempfile
import threading
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gateway.errors import ConfigError
from gateway.settings import GatewaySettings, SecuritySettings

__all__ = [
    "SecurityConfigError",
    "Refusals",
    "RestCredential",
    "access_control",
    "check",
    "rest_credentials",
    "router_config",
    "session_config",
    "uvicorn_tls",
    "watch_subjects",
    "users_dictionary",
    "make_lab_certificates",
]

log = logging.getLogger(__name__)

# Message kinds of Zenoh 1.x access control.
_READ = ["declare_subscriber", "query", "declare_liveliness_subscriber", "liveliness_query"]
_DELIVER = ["put", "delete", "reply", "liveliness_token"]
_ALL = sorted({*_READ, *_DELIVER, "declare_queryable"})


class SecurityConfigError(ConfigError):
    """The security settings contradict themselves or the Zenoh configuration (no start)."""


def _loopback(endpoint: str) -> bool:
    host = endpoint.partition("/")[2].rsplit(":", 1)[0].strip("[]")
    return host in ("127.0.0.1", "localhost", "::1")


def check(settings: GatewaySettings) -> list[str]:
    """The warnings to log loudly; raises :class:`SecurityConfigError` on a contradiction."""
    sec, z = settings.security, settings.zenoh
    warnings: list[str] = []
    endpoints = [*z.listen, *z.connect]
    if sec.mode == "open":
        if settings.http.token is not None or sec.read_token is not None:
            warnings.append(
                "REST requires a token but Zenoh is open (security.mode = open): any client that "
                "reaches the Zenoh endpoints can command the platform and publish under "
                f"stabplat/{settings.device_name}/; set security.mode = token or tls"
            )
        exposed = [e for e in z.listen if not _loopback(e)]
        if exposed:
            warnings.append(
                f"Zenoh listens beyond loopback ({', '.join(exposed)}) with no authentication"
            )
        return warnings
    if z.config_file is not None:
        _check_given_config(z.config_file, sec)
    if sec.mode == "token":
        if sec.users_file is None and settings.http.token is None:
            raise SecurityConfigError(
                "security.mode = token needs an operator credential: set http.token (--token) "
                "or security.users_file"
            )
        if sec.users_file is not None and not sec.users_file.is_file():
            raise SecurityConfigError(f"security.users_file {sec.users_file} is not a file")
        if z.connect and sec.gateway_password is None:
            raise SecurityConfigError(
                "the gateway connects to a router in token mode: set security.gateway_password"
            )
        if any(e.startswith("tls/") for e in z.listen) and (
            sec.cert_file is None or sec.key_file is None
        ):
            raise SecurityConfigError(
                "a tls/ listen endpoint needs security.cert_file and security.key_file"
            )
        if any(e.startswith("tls/") for e in z.connect) and sec.ca_file is None:
            raise SecurityConfigError("a tls/ connect endpoint needs security.ca_file")
        plain = [e for e in endpoints if e.startswith("tcp/") and not _loopback(e)]
        if plain:
            warnings.append(
                "token mode over tcp/ authenticates but does not encrypt: "
                f"{', '.join(plain)} carry commands and telemetry in clear (use tls/)"
            )
    else:  # tls
        for name in ("ca_file", "cert_file", "key_file"):
            path = getattr(sec, name)
            if path is None:
                raise SecurityConfigError(f"security.mode = tls needs security.{name}")
            if not Path(path).is_file():
                raise SecurityConfigError(f"security.{name} {path} is not a file")
        not_tls = [e for e in endpoints if not e.startswith("tls/")]
        if not_tls:
            raise SecurityConfigError(
                "security.mode = tls accepts only tls/ endpoints; not: " + ", ".join(not_tls)
            )
        cn = certificate_common_name(Path(sec.cert_file))  # type: ignore[arg-type]
        if cn is not None and cn != sec.gateway_subject:
            raise SecurityConfigError(
                f"the gateway's certificate names {cn!r}, but security.gateway_subject is "
                f"{sec.gateway_subject!r}: the router would not let it publish"
            )
    if settings.http.token is None:
        warnings.append("no http.token: REST refuses every change (401) in a secured mode")
    return warnings


def _check_given_config(path: Path, sec: SecuritySettings) -> None:
    """A given Zenoh config either leaves access control to us or enables it deny-by-default."""
    import zenoh

    try:
        acl = json.loads(zenoh.Config.from_file(str(path)).get_json("access_control"))
    except Exception as exc:  # zenoh raises its own ZError on a bad file
        raise SecurityConfigError(f"cannot read the Zenoh config {path}: {exc}") from exc
    if acl.get("enabled") and acl.get("default_permission") != "deny":
        raise SecurityConfigError(
            f"{path} enables access control with default_permission "
            f"{acl.get('default_permission')!r}: a secured mode needs deny"
        )


def certificate_common_name(path: Path) -> str | None:
    """The subject common name of a PEM certificate (``None`` without ``cryptography``)."""
    try:
        from cryptography import x509
        from cryptography.x509.oid import NameOID
    except ImportError:
        return None
    cert = x509.load_pem_x509_certificate(path.read_bytes())
    names = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    return str(names[0].value) if names else None


def access_control(settings: GatewaySettings) -> dict[str, Any]:
    """Zenoh ``access_control`` (deny by default) for ``stabplat/<device>/``.

    The same rules serve the gateway as a router (clients connect to it) and a separate router
    the gateway connects to; the gateway's own session, if it connects to a router, lets that
    router (``security.routers``) do what the gateway does. An operator may put on ``cmd/**``
    but never on ``cmd/result`` (an explicit deny wins over an allow).
    """
    sec = settings.security
    prefix = f"stabplat/{settings.device_name}"
    field = "cert_common_names" if sec.mode == "tls" else "usernames"
    readers = list(dict.fromkeys([*sec.readers, *sec.operators]))
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": [
            {
                "id": "command",
                "permission": "allow",
                "flows": ["ingress"],
                "messages": ["put"],
                "key_exprs": [f"{prefix}/cmd/**"],
            },
            {
                "id": "no-fake-results",
                "permission": "deny",
                "flows": ["ingress"],
                "messages": ["put", "delete"],
                "key_exprs": [f"{prefix}/cmd/result"],
            },
            {
                "id": "read",
                "permission": "allow",
                "messages": _READ,
                "key_exprs": ["stabplat/**"],
            },
            {
                "id": "deliver",
                "permission": "allow",
                "flows": ["egress"],
                "messages": _DELIVER,
                "key_exprs": ["stabplat/**"],
            },
            {
                "id": "gateway",
                "permission": "allow",
                "messages": _ALL,
                "key_exprs": [f"{prefix}/**"],
            },
        ],
        "subjects": [
            {"id": "operators", field: list(sec.operators)},
            {"id": "readers", field: readers},
            {"id": "gateway", field: list(dict.fromkeys([sec.gateway_subject, *sec.routers]))},
        ],
        "policies": [
            {"rules": ["command", "no-fake-results"], "subjects": ["operators"]},
            {"rules": ["read", "deliver"], "subjects": ["readers"]},
            {"rules": ["gateway"], "subjects": ["gateway"]},
        ],
    }


def users_dictionary(settings: GatewaySettings) -> str:
    """The Zenoh ``user:password`` lines made from the tokens (token mode, no users_file)."""
    sec = settings.security
    lines = []
    if settings.http.token is not None:
        lines.append(f"{sec.operators[0]}:{settings.http.token.get_secret_value()}")
    if sec.read_token is not None and sec.readers:
        lines.append(f"{sec.readers[0]}:{sec.read_token.get_secret_value()}")
    if sec.gateway_password is not None:
        lines.append(f"{sec.gateway_subject}:{sec.gateway_password.get_secret_value()}")
    return "\n".join(lines) + "\n"


def _tls_section(sec: SecuritySettings, *, listen: bool, connect: bool) -> dict[str, Any]:
    out: dict[str, Any] = {"root_ca_certificate": str(sec.ca_file), "enable_mtls": True}
    if listen:
        out.update(listen_certificate=str(sec.cert_file), listen_private_key=str(sec.key_file))
    if connect:
        out.update(connect_certificate=str(sec.cert_file), connect_private_key=str(sec.key_file))
    return out


@contextlib.contextmanager
def _private_file(text: str) -> Iterator[Path]:
    """A file only this user can read, removed afterwards (Zenoh reads it when it opens)."""
    fd, name = tempfile.mkstemp(prefix="stabplat-users-", suffix=".txt")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        yield Path(name)
    finally:
        with contextlib.suppress(OSError):
            os.unlink(name)


@contextlib.contextmanager
def session_config(settings: GatewaySettings) -> Iterator[Any]:
    """The gateway's Zenoh config with authentication and access control, while it opens.

    Use as ``with session_config(s) as config: session = zenoh.open(config)``: in token mode
    without a users_file the dictionary is a private temporary file, gone once the block ends.
    A given config file's own ``access_control`` is kept (checked in :func:`check`); without one
    ours is inserted.
    """
    from gateway.zenoh_bridge import zenoh_config

    config = zenoh_config(settings.zenoh)
    sec = settings.security
    if sec.mode == "open":
        yield config
        return
    if not json.loads(config.get_json("access_control")).get("enabled"):
        config.insert_json5("access_control", json.dumps(access_control(settings)))
    z = settings.zenoh
    if sec.mode == "tls":
        config.insert_json5(
            "transport/link/tls",
            json.dumps(_tls_section(sec, listen=bool(z.listen), connect=bool(z.connect))),
        )
        config.insert_json5("transport/link/protocols", json.dumps(["tls"]))
        yield config
        return
    if any(e.startswith("tls/") for e in [*z.listen, *z.connect]):
        # User/password over server-authenticated TLS: encrypted, clients need no certificate.
        tls: dict[str, Any] = {}
        if sec.ca_file is not None:
            tls["root_ca_certificate"] = str(sec.ca_file)
        if sec.cert_file is not None and sec.key_file is not None:
            tls.update(listen_certificate=str(sec.cert_file), listen_private_key=str(sec.key_file))
        config.insert_json5("transport/link/tls", json.dumps(tls))
    usrpwd: dict[str, Any] = {}
    if sec.gateway_password is not None:
        usrpwd.update(user=sec.gateway_subject, password=sec.gateway_password.get_secret_value())
    if sec.users_file is not None:
        usrpwd["dictionary_file"] = str(sec.users_file)
        config.insert_json5("transport/auth/usrpwd", json.dumps(usrpwd))
        yield config
        return
    with _private_file(users_dictionary(settings)) as path:
        usrpwd["dictionary_file"] = str(path)
        config.insert_json5("transport/auth/usrpwd", json.dumps(usrpwd))
        yield config


def role_of(settings: GatewaySettings, subject: str) -> str | None:
    """``operator``, ``reader``, ``gateway`` or ``None`` (a subject with no role)."""
    sec = settings.security
    if subject in sec.operators:
        return "operator"
    if subject in sec.readers:
        return "reader"
    if subject == sec.gateway_subject or subject in sec.routers:
        return "gateway"
    return None


def watch_subjects(session: Any, settings: GatewaySettings, refusals: Refusals) -> Any:
    """Log each Zenoh subject once as it connects; one with no role counts as refused.

    Zenoh names a link's subject only with TLS (the certificate's common name); such a session
    may do nothing under our rules, so it is refused (counted, logged once) as it connects.
    Returns the listener, to undeclare before the session closes.
    """
    import zenoh

    seen: set[str] = set()

    def on_link(event: Any) -> None:
        subject = event.link.auth_identifier
        if event.kind != zenoh.SampleKind.PUT or subject is None:
            return
        role = role_of(settings, subject)
        if role is None:
            refusals.refuse("zenoh", subject, "session", "a subject with no role")
        elif subject not in seen:
            seen.add(subject)
            log.info("zenoh subject %s connected as %s", subject, role)

    return session.info.declare_link_events_listener(on_link, history=True)


def router_config(
    settings: GatewaySettings,
    *,
    listen: list[str],
    users_file: str | None = None,
    ca_file: str | None = None,
    cert_file: str | None = None,
    key_file: str | None = None,
) -> dict[str, Any]:
    """A zenohd configuration (JSON) enforcing the same rules, for a router of its own.

    Paths are as the router sees them (e.g. compose secrets under ``/run/secrets``).
    """
    sec = settings.security
    config: dict[str, Any] = {
        "mode": "router",
        "listen": {"endpoints": listen},
        "scouting": {"multicast": {"enabled": False}},
        "access_control": access_control(settings),
    }
    if sec.mode == "tls":
        config["transport"] = {
            "link": {
                "protocols": ["tls"],
                "tls": {
                    "root_ca_certificate": ca_file,
                    "listen_certificate": cert_file,
                    "listen_private_key": key_file,
                    "enable_mtls": True,
                },
            }
        }
        if users_file is not None:
            config["transport"]["auth"] = {"usrpwd": {"dictionary_file": users_file}}
    elif sec.mode == "token":
        config["transport"] = {"auth": {"usrpwd": {"dictionary_file": users_file}}}
    return config


# --- REST ---------------------------------------------------------------------------------------


def uvicorn_tls(settings: GatewaySettings) -> dict[str, Any]:
    """uvicorn's certificate options: HTTPS when the gateway has a certificate and key."""
    sec = settings.security
    if sec.cert_file is None or sec.key_file is None:
        return {}
    return {"ssl_certfile": str(sec.cert_file), "ssl_keyfile": str(sec.key_file)}


@dataclass(frozen=True, slots=True)
class RestCredential:
    """A bearer token and the subject and role it stands for."""

    token: bytes
    subject: str
    role: str  # "operator" or "reader"


def rest_credentials(settings: GatewaySettings) -> list[RestCredential]:
    sec = settings.security
    out = []
    if settings.http.token is not None:
        out.append(
            RestCredential(
                settings.http.token.get_secret_value().encode(), sec.operators[0], "operator"
            )
        )
    if sec.read_token is not None:
        subject = sec.readers[0] if sec.readers else "reader"
        out.append(RestCredential(sec.read_token.get_secret_value().encode(), subject, "reader"))
    return out


def match_token(credentials: list[RestCredential], given: str) -> RestCredential | None:
    """The credential whose token is ``given`` (every one compared, in constant time)."""
    found = None
    for cred in credentials:
        if secrets.compare_digest(given.encode(), cred.token):
            found = found or cred
    return found


class Refusals:
    """Commands refused for want of authority: counted per channel, logged once per subject."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.counts: dict[str, int] = {}
        self._logged: set[tuple[str, str]] = set()

    def refuse(self, channel: str, subject: str, command: str, reason: str) -> None:
        with self._lock:
            self.counts[channel] = self.counts.get(channel, 0) + 1
            first = (channel, subject) not in self._logged
            self._logged.add((channel, subject))
        if first:  # a client retrying in a loop must not flood the log
            log.warning(
                "refused %s from %s over %s: %s (further refusals of this subject: counted only)",
                command,
                subject,
                channel,
                reason,
            )

    def counters(self) -> dict[str, int]:
        with self._lock:
            return {f"refused_{k}": v for k, v in self.counts.items()}


def make_lab_certificates(
    directory: Path, subjects: Mapping[str, list[str]] | None = None, *, days: int = 365
) -> list[Path]:
    """A lab CA and one certificate per subject in ``directory`` (``ca.pem``, ``NAME.pem/.key``).

    ``subjects`` maps each common name to its host names (``localhost`` and 127.0.0.1 are
    always added, so the same certificate serves HTTPS and Zenoh TLS on this machine).
    Needs the ``cryptography`` package (``pip install 'stabplat[security]'``).
    """
    import datetime
    import ipaddress

    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    subjects = subjects or {"gateway": [], "operator": [], "reader": []}
    directory.mkdir(parents=True, exist_ok=True)
    now = datetime.datetime.now(datetime.UTC)
    start, end = now - datetime.timedelta(minutes=5), now + datetime.timedelta(days=days)

    def name(cn: str) -> x509.Name:
        return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])

    def write(stem: str, key: ec.EllipticCurvePrivateKey, cert: x509.Certificate) -> list[Path]:
        key_path, cert_path = directory / f"{stem}.key", directory / f"{stem}.pem"
        key_path.write_bytes(
            key.private_bytes(
                serialization.Encoding.PEM,
                serialization.PrivateFormat.PKCS8,
                serialization.NoEncryption(),
            )
        )
        key_path.chmod(0o600)
        cert_path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        return [cert_path, key_path]

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = name("stabplat lab CA")
    ca = (
        x509.CertificateBuilder()
        .subject_name(ca_name)
        .issuer_name(ca_name)
        .public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(start)
        .not_valid_after(end)
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                key_cert_sign=True,
                crl_sign=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .sign(ca_key, hashes.SHA256())
    )
    written = write("ca", ca_key, ca)
    for cn, hosts in subjects.items():
        key = ec.generate_private_key(ec.SECP256R1())
        alt: list[x509.GeneralName] = [x509.DNSName(h) for h in dict.fromkeys([*hosts, cn])]
        alt += [x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]
        cert = (
            x509.CertificateBuilder()
            .subject_name(name(cn))
            .issuer_name(ca_name)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(start)
            .not_valid_after(end)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.SubjectAlternativeName(alt), critical=False)
            .add_extension(
                x509.ExtendedKeyUsage(
                    [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
                ),
                critical=False,
            )
            .sign(ca_key, hashes.SHA256())
        )
        written += write(cn, key, cert)
    return written
