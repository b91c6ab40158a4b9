"""Print the attitude of every stabplat gateway on the Zenoh network (``stabplat/*/attitude``).

Run it with the project's environment (it needs eclipse-zenoh, which ``make run`` or
``make test`` installs into .venv), from the repository's top directory:

    .venv/bin/python examples/subscribe_attitude.py             # the gateway on this machine
    .venv/bin/python examples/subscribe_attitude.py --connect tcp/router:7447
    .venv/bin/python examples/subscribe_attitude.py --json --count 50   # JSON lines, then exit
    make subscribe ARGS="--count 50"                             # the same, creating .venv
    .venv/bin/python examples/subscribe_attitude.py --connect tls/router:7447 \
        --ca ca.pem --cert reader.pem --private-key reader.key  # a secured router (mutual TLS)
    .venv/bin/python examples/subscribe_attitude.py --user reader --password-file pw.txt

A client-mode session: it connects to a gateway (which listens on tcp/127.0.0.1:7447 by
default) or to a router, waits for it as long as needed, and uses a channel rather than a
Python callback, so it exits cleanly. Only eclipse-zenoh is needed (any Python environment
with ``pip install eclipse-zenoh`` will do).
"""

from __future__ import annotations

import argparse
import json
import sys
import time

try:
    import zenoh
except ImportError:  # a Python without the project's packages, e.g. the system's `python`
    sys.exit(
        f"{sys.argv[0]}: eclipse-zenoh is not installed in this Python ({sys.executable}).\n"
        "Run it with the project's environment: .venv/bin/python examples/subscribe_attitude.py"
        "\n(`make run` or `make test` creates .venv; `make subscribe` does both)"
    )


def open_client(
    connect: list[str],
    *,
    tls: dict[str, object] | None = None,
    usrpwd: dict[str, str] | None = None,
) -> zenoh.Session:
    config = zenoh.Config()
    config.insert_json5("mode", '"client"')
    config.insert_json5("connect/endpoints", json.dumps(connect))
    config.insert_json5("connect/timeout_ms", "-1")  # wait for the router: start order is free
    config.insert_json5("scouting/multicast/enabled", "false")
    if tls:  # mutual TLS: the certificate's common name is the subject access control checks
        config.insert_json5("transport/link/tls", json.dumps(tls))
    if usrpwd:
        config.insert_json5("transport/auth/usrpwd", json.dumps(usrpwd))
    return zenoh.open(config)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument(
        "--connect", action="append", help="endpoint (repeatable; default tcp/127.0.0.1:7447)"
    )
    parser.add_argument("--key", default="stabplat/*/attitude", help="key expression")
    parser.add_argument("--count", type=int, default=0, help="stop after N samples (0: never)")
    parser.add_argument(
        "--timeout", type=float, default=0.0, help="stop after S seconds (0: never)"
    )
    parser.add_argument("--json", action="store_true", help="print each payload as one JSON line")
    parser.add_argument("--ca", help="CA certificate (PEM) for tls/ endpoints")
    parser.add_argument("--cert", help="this client's certificate (PEM), for mutual TLS")
    parser.add_argument("--private-key", help="this client's private key (PEM)")
    parser.add_argument("--user", help="Zenoh user name (token mode)")
    parser.add_argument("--password-file", help="file holding the Zenoh password")
    args = parser.parse_args(argv)
    tls: dict[str, object] | None = None
    if args.ca:
        tls = {"root_ca_certificate": args.ca}
        if args.cert and args.private_key:
            tls.update(
                connect_certificate=args.cert,
                connect_private_key=args.private_key,
                enable_mtls=True,
            )
    usrpwd = None
    if args.user:
        with open(args.password_file or "/dev/stdin", encoding="utf-8") as fh:
            usrpwd = {"user": args.user, "password": fh.read().strip()}

    received = 0
    started = time.monotonic()
    with (
        open_client(args.connect or ["tcp/127.0.0.1:7447"], tls=tls, usrpwd=usrpwd) as session,
        session.declare_subscriber(args.key) as subscriber,
    ):
        print(f"subscribed to {args.key}", file=sys.stderr, flush=True)
        while not args.count or received < args.count:
            if args.timeout and time.monotonic() - started > args.timeout:
                break
            sample = subscriber.try_recv()
            if sample is None:
                time.sleep(0.005)
                continue
            received += 1
            payload = sample.payload.to_bytes()
            if args.json:
                msg = json.loads(payload)
                msg["_received"] = time.time()
                print(json.dumps(msg), flush=True)
                continue
            a = json.loads(payload)
            roll, pitch, azimuth = a["euler_deg"]
            sr, sp, sa = a["sigma_deg"]
            print(
                f"{a['device']:>10}  roll {roll:8.3f}±{sr:.3f}°  pitch {pitch:8.3f}±{sp:.3f}°  "
                f"azimuth {azimuth:8.3f}±{sa:.3f}°  [{a['estimator_state']}]",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except KeyboardInterrupt:
        sys.exit(130)
