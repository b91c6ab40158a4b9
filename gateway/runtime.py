"""How the gateway starts: built and entered on a thread of its own, so REST answers at once.

A cold start (an empty numba cache: first run after an install) spends tens of seconds
importing the estimator and compiling its kernels. :class:`Startup` does all of that on a
starter thread while the REST server is already up; until the gateway is running,
``phase`` says what it waits for (``/health`` answers 503 with it) and the log says the same.
Entered by FastAPI's lifespan (or a test); ``stabplat run`` starts it earlier, before it imports
the REST side, so that a warm start's gateway is not queued behind those imports. Leaving it
stops the gateway, or, while it is still being built, abandons the build and stops it as soon
as it is done.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Any

from gateway.settings import GatewaySettings

__all__ = ["Startup", "STARTING_KERNELS"]

log = logging.getLogger(__name__)

STARTING_KERNELS = "starting: compiling kernels (first start only)"
_REST_FIRST_S = 30.0  # a cold start waits at most this long for REST before compiling


class Startup:
    """Builds ``factory(settings)`` and enters it on the starter thread.

    ``gateway`` is None until it runs; ``phase`` is a one-line reason while it is not (None
    once running); ``error`` holds what stopped the build. ``on_ready(gateway)`` runs on the
    starter thread once the gateway is entered; ``on_failed(exc)`` when the build failed
    (``stabplat run`` stops the server then, so a service manager sees the failure). Given
    later with :meth:`notify`, one whose event already happened runs in ``notify``.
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
        self.launched_mono = time.monotonic()
        self.ready_s: float | None = None
        self._lock = threading.Lock()
        self._abandoned = False
        self._thread: threading.Thread | None = None
        self._done = threading.Event()
        self.compiling = False  # child processes are filling a cold kernel cache
        self._served = threading.Event()  # the REST side is up (or nobody waits for it)

    def start(self) -> None:
        """Begin building on the starter thread (once; entering starts it if this did not)."""
        with self._lock:
            if self._thread is not None:
                return
            log.info(
                "%s: the estimator and its jitted kernels load before data flows; "
                "REST answers meanwhile (/health 503 until then)",
                STARTING_KERNELS,
            )
            self._thread = threading.Thread(
                target=self._run, name="stabplat-startup", daemon=True
            )
            self._thread.start()

    def notify(
        self,
        on_ready: Callable[[Any], None] | None = None,
        on_failed: Callable[[BaseException], None] | None = None,
    ) -> None:
        """Set the callbacks of the constructor after the start (the app that wants them is
        made later); one whose event already happened runs at once, here."""
        with self._lock:
            self._on_ready, self._on_failed = on_ready, on_failed
            gateway, error = self.gateway, self.error
        self._served.set()
        if gateway is not None and on_ready is not None:
            on_ready(gateway)
        elif error is not None and on_failed is not None:
            on_failed(error)

    def wait_running(self, timeout: float) -> bool:
        """Wait up to `timeout` s for the gateway to run; give up as soon as the kernel cache
        turns out cold (compiling takes tens of seconds, and starts only once the REST side
        is up: `notify` or entering says so) or the build failed."""
        deadline = time.monotonic() + timeout
        while not self._done.is_set() and not self.compiling:
            if time.monotonic() >= deadline:
                break
            self._done.wait(0.02)
        return self.gateway is not None

    def __enter__(self) -> Startup:
        self._served.set()
        self.start()
        return self

    def _run(self) -> None:
        try:
            self._fill_kernel_cache()
            gateway = self._factory(self.settings)
            gateway.pipeline.add_listener(_FirstAttitude(self.launched_mono))
            gateway.__enter__()
        except BaseException as exc:  # reported through /health and the log, never raised
            with self._lock:
                self.error = exc
                self.phase = f"failed to start: {exc}"
                on_failed = self._on_failed
            log.error("the gateway failed to start: %s", exc, exc_info=exc)
            self._done.set()
            if on_failed is not None:
                on_failed(exc)
            return
        with self._lock:
            abandoned = self._abandoned
            if not abandoned:
                self.gateway = gateway
                self.phase = None
                self.ready_s = time.monotonic() - self.launched_mono
            on_ready = self._on_ready
        if abandoned:  # the server stopped while we were building
            gateway.__exit__(None, None, None)
        else:
            log.info("gateway running %.1f s after launch; waiting for telemetry", self.ready_s)
            if on_ready is not None:
                on_ready(gateway)
        self._done.set()

    def _fill_kernel_cache(self) -> None:
        # Cold, the kernels compile in child processes, in parallel and off this interpreter
        # (LLVM holds the GIL while compiling, which would starve REST); warm, this only reads
        # the cache indexes.
        from gateway.kernel_cache import cold_groups, fill_cold_cache
        from gateway.service import make_calibration

        started = time.monotonic()
        cold = False
        try:
            lever = tuple(float(x) for x in make_calibration(self.settings).lever_arm_m)
            self.compiling = cold = bool(cold_groups(self.settings))
            if cold:  # REST first: the compiling children would take both cores from it
                self._served.wait(_REST_FIRST_S)
            fill_cold_cache(
                self.settings, (lever[0], lever[1], lever[2]), meanwhile=_import_the_rest
            )
        except Exception:  # an optimisation: the gateway compiles in-process if this fails
            log.exception("filling the kernel cache in child processes failed")
        finally:
            self.compiling = False
        log.info(
            "kernel cache %s and the estimator imported %.1f s after launch (%.1f s)",
            "filled" if cold else "ready",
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
