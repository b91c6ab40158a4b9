"""Point the platform over REST and watch it track: arm, set a setpoint, print the error.

    .venv/bin/python examples/point_platform.py --pitch 10 --azimuth 30
    .venv/bin/python examples/point_platform.py --url http://127.0.0.1:8000 --token SECRET --roll 2
    make point ARGS="--pitch 10 --azimuth 30"

Standard library only: the project's .venv/bin/python (as for the other examples) or any
Python 3.11. Angles in degrees; roll and pitch are held level in the reference frame
(lock), azimuth follows the base, unless --follow-all is given.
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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--url", default="http://127.0.0.1:8000")
    parser.add_argument("--token")
    parser.add_argument("--roll", type=float, default=0.0)
    parser.add_argument("--pitch", type=float, default=0.0)
    parser.add_argument("--azimuth", type=float, default=0.0)
    parser.add_argument("--follow-all", action="store_true", help="all axes relative to the base")
    parser.add_argument("--seconds", type=float, default=5.0, help="how long to watch")
    args = parser.parse_args(argv)

    frames = ("follow",) * 3 if args.follow_all else ("lock", "lock", "follow")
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
