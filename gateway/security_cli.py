"""``stabplat certs`` (a lab CA and certificates) and ``stabplat zenoh-router-config``.

Both only write files or print; neither opens a socket. docs/security.md says how to use them.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

__all__ = ["register"]


def register(subparsers: Any) -> None:
    certs = subparsers.add_parser(
        "certs",
        help="make a lab CA and certificates for TLS (gateway, operator, reader)",
        description=(
            "Write ca.pem/ca.key and NAME.pem/NAME.key for each --name (default: gateway, "
            "operator, reader) into DIR. The common name is the subject Zenoh's access control "
            "matches. For a lab only: keep ca.key offline, or delete it."
        ),
    )
    certs.add_argument("directory", metavar="DIR", type=Path)
    certs.add_argument(
        "--name",
        action="append",
        metavar="CN[=HOST,...]",
        help="a subject and the host names its certificate is valid for (repeatable)",
    )
    certs.add_argument("--days", type=int, default=365, help="validity (default 365)")
    certs.set_defaults(func=_certs)

    router = subparsers.add_parser(
        "zenoh-router-config",
        help="print a zenohd config (JSON5) enforcing the gateway's access control",
        description=(
            "Print the configuration of a Zenoh router of its own (zenohd -c FILE) that enforces "
            "what `stabplat run` enforces: operators command, the gateway publishes, readers "
            "read. Uses the same settings sources as `stabplat run` (TOML, STABPLAT_*)."
        ),
    )
    router.add_argument("--config", metavar="FILE", help="TOML settings file")
    router.add_argument("--device", help="device name in the Zenoh keys")
    router.add_argument("--security", choices=["token", "tls"], help="security.mode")
    router.add_argument(
        "--listen", action="append", metavar="ENDPOINT", help="router endpoint (repeatable)"
    )
    router.add_argument("--users-file", help="user:password dictionary, as the router sees it")
    router.add_argument("--ca", help="CA certificate path, as the router sees it")
    router.add_argument("--cert", help="router certificate path, as the router sees it")
    router.add_argument("--key", help="router private key path, as the router sees it")
    router.set_defaults(func=_router_config)


def _certs(args: argparse.Namespace) -> int:
    try:
        from gateway.security import make_lab_certificates
    except ImportError as exc:  # pragma: no cover - cryptography is in the security extra
        print(f"stabplat certs: {exc}; pip install 'stabplat[security]'", file=sys.stderr)
        return 2
    subjects: dict[str, list[str]] = {}
    for item in args.name or ["gateway", "operator", "reader"]:
        cn, _, hosts = item.partition("=")
        subjects[cn] = [h for h in hosts.split(",") if h]
    try:
        written = make_lab_certificates(args.directory, subjects, days=args.days)
    except ImportError:
        print("stabplat certs: needs cryptography: pip install 'stabplat[security]'")
        return 2
    for path in written:
        print(path)
    return 0


def _router_config(args: argparse.Namespace) -> int:
    from pydantic import ValidationError

    from gateway.security import router_config
    from gateway.settings import load_settings

    cli: dict[str, Any] = {}
    if args.config:
        cli["config_file"] = args.config
    if args.device:
        cli["device"] = args.device
    if args.security:
        cli["security"] = {"mode": args.security}
    try:
        settings = load_settings(cli)
    except (ValidationError, ValueError) as exc:
        print(f"stabplat zenoh-router-config: invalid settings:\n{exc}", file=sys.stderr)
        return 2
    if settings.security.mode == "open":
        print("stabplat zenoh-router-config: security.mode is open", file=sys.stderr)
        return 2
    tls = settings.security.mode == "tls"
    missing = (
        [f for f, v in (("--ca", args.ca), ("--cert", args.cert), ("--key", args.key)) if not v]
        if tls
        else ([] if args.users_file else ["--users-file"])
    )
    if missing:  # a router without them would admit everyone
        print(
            f"stabplat zenoh-router-config: {settings.security.mode} mode needs "
            + ", ".join(missing),
            file=sys.stderr,
        )
        return 2
    config = router_config(
        settings,
        listen=args.listen or ["tls/[::]:7447" if tls else "tcp/[::]:7447"],
        users_file=args.users_file,
        ca_file=args.ca,
        cert_file=args.cert,
        key_file=args.key,
    )
    print(json.dumps(config, indent=2))
    return 0
