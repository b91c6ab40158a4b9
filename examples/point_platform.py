"""Point the platform over REST and watch it track: arm, set a setpoint, print the error.

    .venv/bin/python examples/point_platform.py --pitch 10 --azimuth 30
    .venv/bin/python examples/point_platform.py --url http://127.0.0.1:8000 --token SECRET --roll 2
    make point ARGS="--pitch 10 --azimuth 30"

Standard library only: the project's .venv/bin/python (as for the other examples) or any
Python 3.11. Angles in degrees; roll and pitch are locked (stabilised; with the azimuth
following the base, relative to the base's heading: docs/protocol.md §8.1) and the azimuth
follows the base, unless --follow-all is given. A gateway that is still starting (the first
start compiles its kernels) or has no data yet is waited for, up to --wait seconds.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import urllib.error
import urllib.request
from typing import Any


def call(url: str, method: str, path: str, token: str | None, body: Any = None) -> Any:
    data = None if body is None else json.dumps(body).encode()
    request = urllib.request.Request(url + path, data=data, method=method)
    request.add_header("Content-Type", "application/json")
    if token:
        request.add_header("Authorization", f"Bearer {token}")
    try:
        with urllib.request.urlopen(request, timeout=10) as response:
            return json.loads(response.read())
    except urllib.error.HTTPError as exc:
        raise SystemExit(f"{method} {path}: {exc.code} {exc.read().decode()}") from None
    except (urllib.error.URLError, OSError) as exc:
        reason = getattr(exc, "reason", exc)
        raise SystemExit(f"{method} {path}: no answer from {url} ({reason})") from None


def wait_ready(url: str, timeout_s: float) -> None:
    """Until the gateway answers and has a running estimator on a live link (a first start
    compiles its kernels for a while), saying once what it waits for; then the commands go
    whatever /health says, and report their own errors."""
    deadline = time.monotonic() + timeout_s
    said = ""
    while time.monotonic() < deadline:
        try:
            with urllib.request.urlopen(url + "/health", timeout=5):
                return  # 200: ready
        except urllib.error.HTTPError as exc:
            if exc.code != 503:
                return  # e.g. 401 with a read token: the commands will say it
            try:
                health = json.loads(exc.read())
            except ValueError:
                return
            starting = health.get("estimator_state") in ("starting", "aligning")
            if not starting and health.get("link_up"):
                return  # up, but not ok for another reason: let the commands try
            why = "; ".join(health.get("reasons") or []) or "no data yet"
        except (urllib.error.URLError, OSError) as exc:
            why = f"no answer from {url} ({getattr(exc, 'reason', exc)})"
        if why != said:
            print(f"waiting for the gateway: {why}", file=sys.stderr, flush=True)
            said = why
        time.sleep(1.0)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--url", default="http://127.0.0.1:8000")
    parser.add_argument("--token")
    parser.add_argument("--roll", type=float, default=0.0)
    parser.add_argument("--pitch", type=float, default=0.0)
    parser.add_argument("--azimuth", type=float, default=0.0)
    parser.add_argument("--follow-all", action="store_true", help="all axes relative to the base")
    parser.add_argument("--seconds", type=float, default=5.0, help="how long to watch")
    parser.add_argument("--wait", type=float, default=120.0,
                        help="how long to wait for a gateway that is starting, s")
    args = parser.parse_args(argv)

    frames = ("follow",) * 3 if args.follow_all else ("lock", "lock", "follow")
    wait_ready(args.url, args.wait)
    call(args.url, "POST", "/mode", args.token, {"action": "arm"})
    setpoint = {
        "mode": "angle",
        "roll": {"angle_deg": args.roll, "frame": frames[0]},
        "pitch": {"angle_deg": args.pitch, "frame": frames[1]},
        "azimuth": {"angle_deg": args.azimuth, "frame": frames[2]},
    }
    call(args.url, "PUT", "/setpoint", args.token, setpoint)
    end = time.monotonic() + args.seconds
    while time.monotonic() < end:
        state = call(args.url, "GET", "/state", None)
        error = state.get("tracking_error_deg") or [float("nan")] * 3
        print("tracking error roll {:7.3f}  pitch {:7.3f}  azimuth {:7.3f} deg".format(*error))
        time.sleep(0.5)
    return 0


if __name__ == "__main__":
    sys.exit(main())
