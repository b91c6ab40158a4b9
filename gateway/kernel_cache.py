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

import hashlib
import importlib
import importlib.metadata
import json
import logging
import os
import queue
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # a child never loads the settings (pydantic: 0.2-0.3 s of each child)
    from gateway.settings import GatewaySettings

__all__ = [
    "GROUPS",
    "cold_groups",
    "fill_cold_cache",
    "fill_group",
    "probably_cold",
    "start_early",
    "stop_children",
]

log = logging.getLogger(__name__)

_children: list[subprocess.Popen[bytes]] = []  # running now (stop_children ends them)
_stops: list[threading.Event] = []  # one per fill running now: set, it starts no more children
# id(settings) -> (settings, the start_early thread filling for them, the groups it filled)
_early: dict[int, tuple[GatewaySettings, threading.Thread, list[str]]] = {}

# group -> the module whose jitted functions it compiles (the estimator group compiles only the
# estimator's: gateway._kernels is the gateway group's), the costliest first (they start in this
# order). A module other than these three defines ``warm_up()``, calling each of its kernels as
# the gateway does; the simulator's group is compiled only when the simulator runs.
GROUPS: dict[str, str] = {
    "estimator": "estimator._kernels",
    "simulator": "simulator._kernels",
    "gateway": "gateway._kernels",
}


# kernel modules a group's warm-up compiles besides its own (the estimator's filter step runs
# inside its warm-up): their sources are in the group's stamp, so an edit of one reads as cold
ALSO_COMPILED: dict[str, tuple[str, ...]] = {"estimator": ("estimator._filter_kernels",)}


def _stamp_text(group: str, version: str) -> str:
    """What a filled group's stamp says: each source's size and time, numba's and Python's
    versions (from paths alone: no import)."""
    root = Path(__file__).resolve().parent.parent
    names = (GROUPS[group], *ALSO_COMPILED.get(group, ()))
    stats = [root.joinpath(*n.split(".")).with_suffix(".py").stat() for n in names]
    sources = " ".join(f"{st.st_size} {st.st_mtime_ns}" for st in stats)
    return f"{group} {sources} {version} {sys.version}"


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
    return Path(cache_path) / f"stabplat-{group}.filled", _stamp_text(group, numba.__version__)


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
    wanted = [g for g in GROUPS if g != "simulator" or settings.serial.port is None]
    return [g for g in wanted if not _is_filled(g)]


def probably_cold(settings: GatewaySettings) -> bool:
    """Whether a group this configuration needs looks unfilled, judged without importing
    numba or a kernel module (:func:`cold_groups` imports both): its stamp is missing or
    stale where numba keeps its cache by default (``NUMBA_CACHE_DIR``, else ``__pycache__``
    beside the source). True when unsure; :func:`cold_groups` decides."""
    try:
        for group in GROUPS:
            if group == "simulator" and settings.serial.port is not None:
                continue
            path, text = _expected_stamp(group)
            if path.read_text() != text:
                return True
    except (OSError, ValueError, importlib.metadata.PackageNotFoundError):
        return True
    return False


def _expected_stamp(group: str) -> tuple[Path, str]:
    """:func:`_stamp` as numba's default cache locators place it, from paths alone."""
    source = Path(__file__).resolve().parent.parent.joinpath(*GROUPS[group].split("."))
    source = source.with_suffix(".py")
    text = _stamp_text(group, importlib.metadata.version("numba"))
    user_dir = os.environ.get("NUMBA_CACHE_DIR", "")
    if user_dir:  # numba's UserProvidedCacheLocator
        digest = hashlib.sha1(str(source.parent).encode()).hexdigest()
        cache = Path(user_dir) / f"{source.parent.name}_{digest}"
    else:  # numba's InTreeCacheLocator
        cache = source.parent / "__pycache__"
    return cache / f"stabplat-{group}.filled", text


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
    elif group in GROUPS:  # any other kernel module: its own warm_up() calls every kernel
        warm_up = getattr(importlib.import_module(GROUPS[group]), "warm_up", None)
        if not callable(warm_up):
            raise ValueError(f"kernel module {GROUPS[group]} has no warm_up() to compile it")
        warm_up()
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

    The groups start in :data:`GROUPS` order (the costliest first) and the next one starts as
    soon as *any* running child ends, so no core idles while another group waits.
    ``meanwhile()`` runs here once the first children are started (the gateway imports what
    it needs then, instead of after them), or at once when nothing is cold; then
    :func:`_prepare_numba` (on this thread, the gateway's starter, and not on
    :func:`start_early`'s: there it held the GIL while the REST server was imported, and a cold
    start's REST answered 1.5-3 s later)."""
    early = _early.get(id(settings))
    if early is not None and early[0] is settings:  # start_early began this fill: wait for it
        if meanwhile is not None:
            meanwhile()
        if early[1].is_alive():
            _prepare_numba()
        early[1].join(timeout_s)
        return list(early[2])

    def then_prepare() -> None:
        if meanwhile is not None:
            meanwhile()
        _prepare_numba()

    return _fill(settings, json.dumps(_job(settings, lever_arm_m)), timeout_s, then_prepare)


def _fill(
    settings: GatewaySettings,
    payload: str,
    timeout_s: float,
    meanwhile: Callable[[], object] | None,
) -> list[str]:
    cold = cold_groups(settings)
    if not cold:
        if meanwhile is not None:
            meanwhile()
        return []
    started = time.monotonic()
    log.info("kernel cache cold for %s: compiling in child processes", ", ".join(cold))
    parallel = max(1, min(len(cold), os.cpu_count() or 1))
    stopped = threading.Event()
    _stops.append(stopped)
    try:
        _run_children(cold, payload, parallel, started, timeout_s, stopped, meanwhile)
    finally:
        _stops.remove(stopped)
    log.info("kernels compiled in %.1f s", time.monotonic() - started)
    return cold


def _run_children(
    cold: list[str],
    payload: str,
    parallel: int,
    started: float,
    timeout_s: float,
    stopped: threading.Event,
    meanwhile: Callable[[], object] | None,
) -> None:
    """Run one child per cold group, ``parallel`` at a time, until all ended or ``stopped``."""
    waiting = list(cold)
    running = 0
    ended: queue.Queue[tuple[str, subprocess.Popen[bytes], bytes | None]] = queue.Queue()
    while (waiting and not stopped.is_set()) or running:
        while waiting and running < parallel and not stopped.is_set():
            group = waiting.pop(0)
            child = subprocess.Popen(
                _child_command(group, payload),
                stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.PIPE,
            )
            _children.append(child)
            threading.Thread(
                target=_collect, args=(group, child, ended), name=f"stabplat-kernels-{group}",
                daemon=True,
            ).start()  # fmt: skip
            running += 1
        if meanwhile is not None:
            meanwhile()
            meanwhile = None
        left_s = timeout_s - (time.monotonic() - started)
        try:
            group, child, err = ended.get(timeout=max(1.0, left_s))
        except queue.Empty:
            log.warning("compiling kernels took over %.0f s; continuing in-process", timeout_s)
            stop_children()
            break
        running -= 1
        if child in _children:
            _children.remove(child)
        if child.returncode != 0:
            text = (err or b"").decode(errors="replace").strip().splitlines()[-1:] or ["?"]
            log.warning("compiling the %s kernels failed (%s); continuing", group, text[0])


def _prepare_numba() -> None:
    """Set up numba's typing and target contexts in this process now, as the gateway's first
    kernel (loaded from the cache) would after the children: 0.4-0.5 s of imports and
    registries (scipy's BLAS among them) off the end of a cold start, done while they
    compile."""
    try:
        from numba.core.compiler_lock import global_compiler_lock
        from numba.core.registry import cpu_target

        with global_compiler_lock:  # as numba's own dispatch does
            cpu_target.typing_context.refresh()
            cpu_target.target_context.refresh()
    except Exception:  # only an optimisation: the first kernel does it then
        log.debug("setting up numba early failed", exc_info=True)


def start_early(
    settings: GatewaySettings, lever_arm_m: Callable[[], tuple[float, float, float]]
) -> None:
    """Begin :func:`fill_cold_cache` for ``settings`` now, on a thread of its own (which also
    calls ``lever_arm_m()``); a later ``fill_cold_cache`` of the same settings object waits
    for this one instead of starting another.

    ``stabplat run`` calls it before it imports the REST server: on a cold start the first
    children then compile on the core those imports leave idle (about 2 s of a start)."""
    if id(settings) in _early or not probably_cold(settings):
        return  # warm: the starter thread's check is all there is to do
    filled: list[str] = []

    def fill() -> None:
        try:
            payload = json.dumps(_job(settings, lever_arm_m()))
            filled.extend(_fill(settings, payload, 600.0, None))
        except Exception:  # the gateway then compiles what is missing in-process
            log.exception("filling the kernel cache in child processes failed")

    thread = threading.Thread(target=fill, name="stabplat-kernel-cache", daemon=True)
    _early[id(settings)] = (settings, thread, filled)
    thread.start()


def _child_command(group: str, payload: str) -> list[str]:
    """The command line of the child that compiles ``group`` (see the module's docstring)."""
    return [sys.executable, "-m", "gateway.kernel_cache", group, payload]


def _collect(
    group: str,
    child: subprocess.Popen[bytes],
    ended: queue.Queue[tuple[str, subprocess.Popen[bytes], bytes | None]],
) -> None:
    """Wait for one child (reading its stderr, so it never blocks on a full pipe) and report
    it to :func:`fill_cold_cache`."""
    try:
        _, err = child.communicate()
    except (OSError, ValueError):  # killed by stop_children while we read
        err = None
    ended.put((group, child, err))


def stop_children() -> None:
    """End the compiling children (the gateway is stopping before it finished starting)."""
    for stop in list(_stops):
        stop.set()
    for child in list(_children):
        child.kill()


def _main(argv: list[str]) -> int:
    group, payload = argv
    fill_group(group, json.loads(payload))
    _mark_filled(group)
    return 0


if __name__ == "__main__":
    sys.exit(_main(sys.argv[1:]))
