"""Start-up benchmark: seconds from launching `stabplat run` to REST answering and to the first
attitude, with an empty numba kernel cache (cold: the first start after an install) and then
with the cache that start left (warm).

The gateway runs on the built-in simulator in its own process, with ``NUMBA_CACHE_DIR`` set to
a fresh temporary directory (so the cache numba keeps next to the sources is not used). This
process polls ``GET /health`` (any answer, 503 included, counts as REST answering) and then
``GET /state`` until ``attitude`` is not null, every 50 ms. Printed (medians over ``--runs``
launches each; the cold runs each get a fresh cache directory):

    startup.cold rest_s=N attitude_s=N
    startup.warm rest_s=N attitude_s=N
    startup.load before=N after=N cores=N

(``startup.load``: the 1-minute load average before and after the runs, beside the core count:
these are wall-clock times, which a busy machine stretches.)

Goal (docs/gateway.md, start-up): REST within 5 s; the first attitude within 20 s cold and 3 s
warm on a 2-core machine.
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _get(url: str) -> tuple[int, bytes] | None:
    try:
        with urllib.request.urlopen(url, timeout=1.0) as resp:
            return int(resp.status), resp.read()
    except urllib.error.HTTPError as exc:
        try:
            return int(exc.code), exc.read()
        except (OSError, TimeoutError):  # answered, but the body came too slowly
            return int(exc.code), b""
    except (OSError, TimeoutError):
        return None


def launch_once(cache_dir: Path, timeout_s: float) -> tuple[float, float]:
    """One launch: (seconds to the first REST answer, seconds to the first attitude)."""
    http_port, zenoh_port = _free_port(), _free_port()
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache_dir)}
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "startup.toml").touch()  # an explicit --config must exist
        cmd = [
            sys.executable, "-m", "gateway.cli", "run", "--device", "startup",
            "--http", f"127.0.0.1:{http_port}", "--zenoh-listen", f"tcp/127.0.0.1:{zenoh_port}",
            "--config", str(Path(tmp) / "startup.toml"), "--log-level", "WARNING",
        ]  # fmt: skip
        launched = time.monotonic()
        proc = subprocess.Popen(cmd, cwd=ROOT, env=env)
        rest_s = attitude_s = float("nan")
        base = f"http://127.0.0.1:{http_port}"
        try:
            while time.monotonic() - launched < timeout_s and proc.poll() is None:
                if rest_s != rest_s:  # nan: not answered yet
                    if _get(f"{base}/health") is not None:
                        rest_s = time.monotonic() - launched
                else:
                    answer = _get(f"{base}/state")
                    if answer is not None and answer[0] == 200 and b'"attitude":{' in answer[1]:
                        attitude_s = time.monotonic() - launched
                        break
                time.sleep(0.05)
        finally:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
    return rest_s, attitude_s


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="stabplat bench startup", description=__doc__)
    parser.add_argument("--runs", type=int, default=1, help="launches per kind (median)")
    parser.add_argument("--timeout", type=float, default=300.0, help="give up after S seconds")
    args = parser.parse_args(argv)
    load_before = os.getloadavg()[0]
    cold: list[tuple[float, float]] = []
    warm: list[tuple[float, float]] = []
    with tempfile.TemporaryDirectory(prefix="stabplat-numba-") as tmp:
        for i in range(args.runs):
            cache = Path(tmp) / f"cache{i}"
            cache.mkdir()
            cold.append(launch_once(cache, args.timeout))
        for _ in range(args.runs):
            warm.append(launch_once(Path(tmp) / "cache0", args.timeout))
    status = 0
    for name, runs in (("cold", cold), ("warm", warm)):
        rest = statistics.median(r for r, _ in runs)
        attitude = statistics.median(a for _, a in runs)
        print(f"startup.{name} rest_s={rest:.2f} attitude_s={attitude:.2f}")
        if attitude != attitude:  # nan: some launch never showed an attitude
            print(f"startup.error no attitude within {args.timeout:g} s ({name})", file=sys.stderr)
            status = 1
    print(
        f"startup.load before={load_before:.2f} after={os.getloadavg()[0]:.2f} "
        f"cores={os.cpu_count()}"
    )
    return status


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
