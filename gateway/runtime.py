"""How the gateway starts: built and entered on a thread of its own, so REST answers at once.

A cold start (an empty numba cache: first run after an install) spends tens of seconds
importing the estimator and compiling its kernels. :class:`Startup` does all of that on a
starter thread while the REST server is already up; until the gateway is running,
``phase`` says what it waits for (``/health`` answers 503 with it) and the log says the same.
Entered by FastAPI's lifespan (or a test); leaving it stops the gateway, or, while it is still
being built, abandons the build and stops it as soon as it is done.

It is also the composition root (:func:`build_gateway`): the one module that knows every part
of the gateway, builds them and wires them together; the parts know only what they are given.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from gateway.settings import GatewaySettings

if TYPE_CHECKING:
    from gateway.commands import CommandSender
    from gateway.events import BoardEvents
    from gateway.pipeline import Pipeline
    from gateway.recording import Recorder
    from gateway.service import Gateway
    from gateway.transports import Link, Transport
    from protocol.calibration import Calibration

__all__ = [
    "GatewayParts",
    "STARTING_KERNELS",
    "Startup",
    "build_gateway",
    "build_parts",
    "make_source",
    "wire",
]

log = logging.getLogger(__name__)

STARTING_KERNELS = "starting: compiling kernels (first start only)"


class Startup:
    """Builds ``factory(settings)`` and enters it on the starter thread.

    ``gateway`` is None until it runs; ``phase`` is a one-line reason while it is not (None
    once running); ``error`` holds what stopped the build. ``on_ready(gateway)`` runs on the
    starter thread once the gateway is entered; ``on_failed(exc)`` when the build failed
    (``stabplat run`` stops the server then, so a service manager sees the failure).
    """

    def __init__(
        self,
        settings: GatewaySettings,
        factory: Callable[[GatewaySettings], Any],
        *,
        on_ready: Callable[[Any], None] | None = None,
        on_failed: Callable[[BaseException], None] | None = None,
    ) -> None:
        self.settings = settings
        self._factory = factory
        self._on_ready = on_ready
        self._on_failed = on_failed
        self.gateway: Any = None
        self.phase: str | None = STARTING_KERNELS
        self.error: BaseException | None = None
        self.launched_mono = time.monotonic() - (_process_age_s() or 0.0)  # the process's start
        self.ready_s: float | None = None
        self._lock = threading.Lock()
        self._abandoned = False
        self._thread: threading.Thread | None = None
        self._done = threading.Event()

    def __enter__(self) -> Startup:
        log.info(
            "%s: the estimator and its jitted kernels load before data flows; "
            "REST answers meanwhile (/health 503 until then)",
            STARTING_KERNELS,
        )
        self._thread = threading.Thread(target=self._run, name="stabplat-startup", daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        try:
            self._fill_kernel_cache()
            gateway = self._factory(self.settings)
            gateway.pipeline.add_listener(_FirstAttitude(self.launched_mono), blocks_only=True)
            gateway.__enter__()
        except BaseException as exc:  # reported through /health and the log, never raised
            self.error = exc
            self.phase = f"failed to start: {exc}"
            log.error("the gateway failed to start: %s", exc, exc_info=exc)
            self._done.set()
            if self._on_failed is not None:
                self._on_failed(exc)
            return
        with self._lock:
            abandoned = self._abandoned
            if not abandoned:
                self.gateway = gateway
                self.phase = None
                self.ready_s = time.monotonic() - self.launched_mono
        if abandoned:  # the server stopped while we were building
            gateway.__exit__(None, None, None)
        else:
            log.info("gateway running %.1f s after launch; waiting for telemetry", self.ready_s)
            if self._on_ready is not None:
                self._on_ready(gateway)
        self._done.set()

    def _fill_kernel_cache(self) -> None:
        # Cold, the kernels compile in child processes, in parallel and off this interpreter
        # (LLVM holds the GIL while compiling, which would starve REST); warm, this only reads
        # the cache indexes.
        from gateway.kernel_cache import fill_cold_cache
        from gateway.service import make_calibration

        started = time.monotonic()
        try:
            lever = tuple(float(x) for x in make_calibration(self.settings).lever_arm_m)
            cold = fill_cold_cache(
                self.settings, (lever[0], lever[1], lever[2]), meanwhile=_import_the_rest
            )
        except Exception:  # an optimisation: the gateway compiles in-process if this fails
            log.exception("filling the kernel cache in child processes failed")
            cold = []
        log.info(
            "kernel cache %s, estimator imported: %.1f s after launch (%.1f s)",
            f"filled for {', '.join(cold)}" if cold else "ready",
            time.monotonic() - self.launched_mono,
            time.monotonic() - started,
        )

    def wait(self, timeout: float | None = None) -> Any:
        """Block until the build ended; the gateway, or None (failed, or not yet)."""
        self._done.wait(timeout)
        return self.gateway

    def __exit__(self, *exc: object) -> None:
        with self._lock:
            self._abandoned = True
            gateway, self.gateway = self.gateway, None
        if gateway is None:  # still building: no compiling child outlives the server
            from gateway.kernel_cache import stop_children

            stop_children()
        if gateway is not None:
            gateway.__exit__(None, None, None)

    def __repr__(self) -> str:
        return f"Startup(phase={self.phase!r}, ready_s={self.ready_s})"


def _process_age_s() -> float | None:
    """Seconds since this process started (Linux: /proc), so "N s after launch" in the log
    counts the imports before the REST server too; None where that cannot be read."""
    try:
        with open("/proc/self/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()  # the name may hold spaces
        since_boot_s = time.clock_gettime(time.CLOCK_BOOTTIME)
        age = since_boot_s - int(fields[19]) / os.sysconf("SC_CLK_TCK")  # field 22: starttime
    except (OSError, ValueError, IndexError, AttributeError):  # not Linux: no /proc, no clock
        return None
    return age if 0.0 <= age < 86400.0 else None


def _import_the_rest() -> None:
    """Import what the gateway imports only when it is built (the estimator's filters pull in
    filterpy and scipy): while the kernel cache is filled in child processes, or at once."""
    started = time.monotonic()
    try:
        import estimator.api  # noqa: F401
        import simulator  # noqa: F401
    except Exception:  # the build imports them again and reports what fails
        log.debug("importing the estimator early failed", exc_info=True)
    log.debug("estimator and simulator imported in %.1f s", time.monotonic() - started)


class _FirstAttitude:
    """A pipeline listener that logs, once, how long after launch the first estimate came."""

    name = "first-attitude"

    def __init__(self, launched_mono: float) -> None:
        self._launched = launched_mono
        self.seen = False

    def submit(self, batch: Any) -> None:
        if not self.seen and batch.estimate is not None:
            self.seen = True
            log.info("first attitude %.1f s after launch", time.monotonic() - self._launched)


# --- the composition root -------------------------------------------------------------------
# The only place that knows every part: it builds them, hands them to the Gateway (the domain
# object: commands, configuration, views) and wires the consumers to the pipeline, as
# python-can's Notifier is wired outside its listeners. Imports are local: REST imports this
# module at once, and the parts (numpy, numba kernels, zenoh) load on the starter thread.


@dataclass(frozen=True, slots=True)
class GatewayParts:
    """What the Gateway is given: the link to the board, the command sender writing on it, the
    pipeline reading it, the board's event log, the recorder (or None), and what the source
    is (its name, the simulated board or None, whether it is a replayed recording)."""

    source_name: str
    sim_board: Any
    replay: bool
    link: Link
    sender: CommandSender
    calibration: Calibration
    events: BoardEvents
    pipeline: Pipeline
    recorder: Recorder | None


def make_source(settings: GatewaySettings) -> tuple[Callable[[], Transport], str, Any]:
    """The transport factory for the configured source, its name, and the simulated board.

    With no serial port the in-process simulator is the source; the board object is returned
    so tests and ``/state`` can compare with its truth (``None`` for a real port).
    ``replay:FILE[?speed=X]`` plays a recording (``gateway.recording``).
    """
    from gateway.errors import LinkOpenError
    from gateway.recording import is_replay_port, open_replay
    from gateway.transports import SimulatorTransport, open_serial

    port = settings.serial.port
    if is_replay_port(port):
        assert port is not None
        return open_replay(port), port, None
    if port is not None:
        s = settings.serial
        return open_serial(port, s.baud, s.exclusive), port, None
    from simulator import Board, InProcessLink

    sim = settings.simulator
    board = Board(scenario=sim.scenario, seed=sim.seed, rate_hz=sim.rate_hz, batch=sim.batch)
    opened: list[Transport] = []

    def factory() -> Transport:
        # One board for the gateway's life; its link is made once and never fails by itself.
        if opened:
            raise LinkOpenError("the in-process simulator link was closed")
        opened.append(SimulatorTransport(InProcessLink(board, realtime=True), "simulator"))
        return opened[0]

    return factory, f"simulator:{sim.scenario}", board


def build_parts(
    settings: GatewaySettings, source: tuple[Callable[[], Transport], str, Any] | None = None
) -> GatewayParts:
    """The gateway's parts for ``settings``; ``source`` (factory, name, board) overrides the
    configured one (tests give a fake board)."""
    from gateway.commands import CommandSender
    from gateway.events import BoardEvents
    from gateway.pipeline import Pipeline
    from gateway.recording import Recorder, is_replay_port
    from gateway.service import make_calibration, make_estimator_factory
    from gateway.transports import Link
    from protocol import raw

    factory, source_name, sim_board = source or make_source(settings)
    s, c, r = settings.serial, settings.commands, settings.record
    link = Link(
        factory, source_name, min_backoff_s=s.reconnect_min_s, max_backoff_s=s.reconnect_max_s
    )
    replay = is_replay_port(s.port)
    sender = CommandSender(
        link.write,
        ack_timeout_s=c.ack_timeout_s,
        retries=c.retries,
        heartbeat_hz=c.heartbeat_hz,
        link_up=lambda: link.up,
        refuse_reason=(
            "the source is a recording (replay): commands are not sent to any board"
            if replay
            else None
        ),
    )
    calibration = make_calibration(settings)
    pipeline = Pipeline(
        link,
        calibration=calibration,
        estimator_factory=make_estimator_factory(settings, calibration),
        update_samples=settings.estimator.update_samples,
        sample_rate_hz=float(
            settings.simulator.rate_hz if s.port is None else raw.DEFAULT_SAMPLE_RATE_HZ
        ),
        on_ack=sender.on_ack,
    )
    recorder = None
    if r.file is not None:
        recorder = Recorder(
            r.file,
            metadata={
                "source": source_name,
                "device": settings.device_name,
                "baud": s.baud,
                "recorder": "stabplat gateway",
            },
            max_bytes=r.max_bytes,
            keep=r.keep,
            queue_reads=r.queue_reads,
        )
        pipeline.add_raw_listener(recorder)
    return GatewayParts(
        source_name=source_name,
        sim_board=sim_board,
        replay=replay,
        link=link,
        sender=sender,
        calibration=calibration,
        events=BoardEvents(settings.device_name),
        pipeline=pipeline,
        recorder=recorder,
    )


def wire(gateway: Gateway, *, zenoh: bool = True) -> None:
    """Connect the gateway's hooks and consumers to its pipeline; with ``zenoh``, build the
    Zenoh bridge and attach it (a pipeline listener and an event sink, given the gateway's
    views and an adapter over its command port)."""
    pipeline = gateway.pipeline
    pipeline.set_handlers(on_connect=gateway.on_connect, on_status=gateway.on_status)
    pipeline.add_listener(gateway.feedback_listener, blocks_only=True)  # estimates only
    if not zenoh:
        return
    from gateway import security
    from gateway.zenoh_bridge import ZenohBridge

    settings = gateway.settings  # read through the gateway: PATCH /config replaces it
    mode = settings.security.mode
    bridge = ZenohBridge(
        device=gateway.device,
        settings=settings.zenoh,
        publish=lambda: gateway.settings.publish,
        views=gateway,
        commands=gateway,
        session_config=lambda: security.session_config(gateway.settings),
        secured=mode != "open",
        watch=(
            (lambda z: security.watch_subjects(z, gateway.settings, gateway.refusals))
            if mode == "tls"
            else None
        ),
    )
    pipeline.add_listener(bridge)  # a listener, like the others
    gateway.events.add_sink(bridge.on_event)
    gateway.attach_zenoh(bridge)


def build_gateway(
    settings: GatewaySettings,
    *,
    source: tuple[Callable[[], Transport], str, Any] | None = None,
    zenoh: bool = True,
) -> Gateway:
    """The gateway for ``settings``, built and wired (not entered: it is a context manager)."""
    from gateway.service import Gateway

    gateway = Gateway(settings, parts=build_parts(settings, source))
    wire(gateway, zenoh=zenoh)
    return gateway
