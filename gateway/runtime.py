"""How the gateway starts: built and entered on a thread of its own, so REST answers at once.

A cold start (an empty numba cache: first run after an install) spends tens of seconds
importing the estimator and compiling its kernels. :class:`Startup` does all of that on a
starter thread while the REST server is already up; until the gateway is running,
``phase`` says what it waits for (``/health`` answers 503 with it) and the log says the same.
Entered by FastAPI's lifespan (or a test); leaving it stops the gateway, or, while it is still
being built, abandons the build and stops it as soon as it is done.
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
        self.launched_mono = time.monotonic()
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
            gateway.pipeline.add_listener(_FirstAttitude(self.launched_mono))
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
