"""Numba's kernel cache, filled by child processes when it is cold (the first start).

Compiling the jitted kernels of the estimator, the simulator and the gateway takes most of a
cold start, and LLVM holds the GIL while it compiles, so in-process it also starves the REST
server. :func:`fill_cold_cache` finds the kernel modules whose cache is empty or stale and
compiles each group in a child process of its own (in parallel, one per core), exactly as the
gateway will call them; the gateway then loads every kernel from the cache in well under a
second. With a warm cache it only reads the cache indexes (milliseconds per kernel).

    python -m gateway.kernel_cache estimator|simulator|gateway SETTINGS_JSON   # one child
"""

from __future__ import annotations

import importlib
import json
import logging
import os
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from gateway.settings import GatewaySettings

__all__ = ["GROUPS", "cold_groups", "fill_cold_cache", "fill_group", "stop_children"]

log = logging.getLogger(__name__)

_children: list[subprocess.Popen[bytes]] = []  # running now (stop_children ends them)

# group -> the module whose jitted functions it compiles (the estimator group compiles only the
# estimator's: gateway._kernels is the gateway group's)
GROUPS: dict[str, str] = {
    "estimator": "estimator._kernels",
    "estimator_filter": "estimator._filter_kernels",  # estimator3: the estimator warm-up fills it
    "simulator": "simulator._kernels",
    "gateway": "gateway._kernels",
}


def _dispatchers(module_name: str) -> list[Any]:
    from numba.core.registry import CPUDispatcher

    module = importlib.import_module(module_name)
    return [v for v in vars(module).values() if isinstance(v, CPUDispatcher)]


def _stamp(group: str) -> tuple[Path, str] | None:
    """Where the group's "cache filled" stamp lives (the directory numba caches its kernels
    in, wherever numba placed it) and what it must say: the source's size and time and the
    numba and Python versions, so an edited source or an upgrade reads as cold, as numba's
    own index does. None when numba does not cache these kernels."""
    import numba

    dispatchers = _dispatchers(GROUPS[group])
    cache = getattr(dispatchers[0], "_cache", None) if dispatchers else None
    cache_path = getattr(cache, "_cache_path", None)
    if cache_path is None:
        return None
    module = importlib.import_module(GROUPS[group])
    source = Path(str(module.__file__)).stat()
    text = f"{group} {source.st_size} {source.st_mtime_ns} {numba.__version__} {sys.version}"
    return Path(cache_path) / f"stabplat-{group}.filled", text


def _is_filled(group: str) -> bool:
    stamp = _stamp(group)
    if stamp is None:
        return True
    path, text = stamp
    try:
        return path.read_text() == text
    except OSError:
        return False


def _mark_filled(group: str) -> None:
    stamp = _stamp(group)
    if stamp is not None:
        path, text = stamp
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(text)
        except OSError:  # a read-only cache: every start compiles, as without this module
            log.debug("cannot write %s", path)


def cold_groups(settings: GatewaySettings) -> list[str]:
    """The kernel groups this configuration needs that no child has compiled into this cache
    yet (or whose source or numba changed since)."""
    wanted = ["estimator", "gateway"]
    if settings.serial.port is None:
        wanted.insert(1, "simulator")
    return [g for g in wanted if not _is_filled(g)]


def _job(settings: GatewaySettings, lever_arm_m: tuple[float, float, float]) -> dict[str, Any]:
    """What a child needs to call the kernels as the gateway will (plain JSON)."""
    sim = settings.simulator
    return {
        "method": settings.estimator.method,
        "latitude_deg": settings.estimator.latitude_deg,
        "lever_arm_m": list(lever_arm_m),
        "rate_hz": float(sim.rate_hz if settings.serial.port is None else 5000),
        "scenario": sim.scenario,
        "seed": sim.seed,
        "batch": sim.batch,
    }


def fill_group(group: str, job: dict[str, Any]) -> None:
    """Compile one group's kernels as the gateway calls them (writes numba's cache)."""
    if group == "gateway":
        from gateway import _kernels

        _kernels.warm_up()
    elif group == "estimator":
        from estimator import make_estimator
        from gateway.pipeline import warm_up_estimator

        lever = tuple(float(x) for x in job["lever_arm_m"])

        def factory(rate_hz: float) -> Any:
            return make_estimator(
                job["method"], rate_hz=rate_hz, lever_arm_m=lever,
                latitude_deg=job["latitude_deg"],
            )  # fmt: skip

        warm_up_estimator(factory, job["rate_hz"])
    elif group == "simulator":
        from simulator import Board

        board = Board(
            scenario=job["scenario"], seed=job["seed"], rate_hz=int(job["rate_hz"]),
            batch=job["batch"],
        )  # fmt: skip
        board.step(job["batch"] * 10)
    else:
        raise ValueError(f"unknown kernel group {group!r}; choose from {sorted(GROUPS)}")


def fill_cold_cache(
    settings: GatewaySettings,
    lever_arm_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
    timeout_s: float = 600.0,
    meanwhile: Callable[[], object] | None = None,
) -> list[str]:
    """Compile the cold groups in child processes, at most one per core at a time; returns
    the groups filled. A child that fails is logged; the gateway then compiles in-process.

    ``meanwhile()`` runs here once the first children are started (the gateway imports what
    it needs then, instead of after them), or at once when nothing is cold."""
    cold = cold_groups(settings)
    if not cold:
        if meanwhile is not None:
            meanwhile()
        return []
    started = time.monotonic()
    log.info("kernel cache cold for %s: compiling in child processes", ", ".join(cold))
    payload = json.dumps(_job(settings, lever_arm_m))
    parallel = max(1, min(len(cold), os.cpu_count() or 1))
    waiting = list(cold)
    running: list[tuple[str, subprocess.Popen[bytes]]] = []
    while waiting or running:
        while waiting and len(running) < parallel:
            group = waiting.pop(0)
            child = subprocess.Popen(
                [sys.executable, "-m", "gateway.kernel_cache", group, payload],
                stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.PIPE,
            )
            running.append((group, child))
            _children.append(child)
        if meanwhile is not None:
            meanwhile()
            meanwhile = None
        group, child = running.pop(0)
        try:
            _, err = child.communicate(timeout=max(1.0, timeout_s - (time.monotonic() - started)))
        except subprocess.TimeoutExpired:
            child.kill()
            child.communicate()
            log.warning("compiling the %s kernels took too long; continuing in-process", group)
            continue
        finally:
            if child in _children:
                _children.remove(child)
        if child.returncode != 0:
            tail = err.decode(errors="replace").strip().splitlines()[-1:] or ["?"]
            log.warning("compiling the %s kernels failed (%s); continuing", group, tail[0])
    log.info("kernels compiled in %.1f s", time.monotonic() - started)
    return cold


def stop_children() -> None:
    """End the compiling children (the gateway is stopping before it finished starting)."""
    for child in list(_children):
        child.kill()


def _main(argv: list[str]) -> int:
    group, payload = argv
    fill_group(group, json.loads(payload))
    _mark_filled(group)
    return 0


if __name__ == "__main__":
    sys.exit(_main(sys.argv[1:]))
