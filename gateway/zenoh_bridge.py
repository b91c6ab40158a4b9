"""The gateway's one Zenoh session: publishers, the setpoint subscriber, queryables, liveliness.

Keys under ``stabplat/<device>/`` (docs/zenoh.md): ``attitude``, ``imu``, ``drift``, ``servo``,
``health``, ``stats``, ``events`` are published; ``cmd/setpoint`` and ``cmd/mode`` are
subscribed (the REST bodies of PUT /setpoint and POST /mode, JSON), and every command received
there is answered on ``cmd/result``;
``config`` and ``state`` are queryables; ``alive`` is a liveliness token.

Congestion control is chosen per key on purpose: telemetry (attitude, imu, drift, servo,
health, stats) uses DROP, since a stale sample is worth nothing and a slow subscriber must
never stall the pipeline; command results use BLOCK, since losing one would leave a client
waiting, and so do board events (rare, and each one matters). Remote publishers of
``cmd/setpoint`` should use BLOCK for the same reason.

Threads: ``imu`` is put on the pipeline's reader thread as each read is decoded (vectorised
encoding, DROP congestion control: a put never waits for a subscriber), so a sample reaches
the network without a thread hand-off. Everything that builds a JSON model (attitude, drift,
servo) is put there too, right after the estimate, when due (paced on board time: attitude_hz
per second of data): building a model costs less than waking another thread for it, and on a
loaded machine the woken thread can preempt the reader while it holds the interpreter lock.
The publishing thread puts only board events; health and stats have a timer thread.

The bridge knows no service: it is given what it needs (docs/architecture.md). It is a pipeline
listener (``submit(batch)``) and an event sink (``on_event``), wired by whoever builds it; what
it publishes comes from a :class:`TelemetryViews` (the models of gateway.views, built once per
batch), and what arrives on ``cmd/setpoint`` and ``cmd/mode`` goes through a
:class:`CommandAdapter` (no Zenoh in it: payload bytes in, results out) to a
:class:`CommandPort` (validate, send, a future for the board's ack). Zenoh callbacks run on
Zenoh's threads; they call those thread-safe methods and never touch asyncio. The session is
a context manager and is always closed (an open session with a Python callback hangs the
interpreter at exit). The composition root (``gateway.runtime``) builds and wires it.
"""

from __future__ import annotations

import contextlib
import json
import logging
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from contextlib import AbstractContextManager, nullcontext
from typing import Any, Protocol

import numpy as np
import zenoh
from numpy.typing import NDArray
from pydantic import ValidationError

from gateway import models as m
from gateway.audit import audit
from gateway.commands import CommandOutcome
from gateway.errors import GatewayError
from gateway.imu_codec import IMU_ENCODING, encode_imu
from gateway.pipeline import Batch, QueuedListener
from gateway.settings import PublishSettings, ZenohSettings

__all__ = [
    "CommandAdapter",
    "CommandPort",
    "JSON_ENCODING",
    "KEYS",
    "TelemetryViews",
    "ZenohBridge",
    "zenoh_config",
]

log = logging.getLogger(__name__)

JSON_ENCODING = "application/json"
CLIENT_ATTEMPT_MS = 1000  # one attempt to reach the router in client mode (then retried)
# key -> (encoding, congestion control)
KEYS: dict[str, tuple[str, zenoh.CongestionControl]] = {
    "attitude": (JSON_ENCODING, zenoh.CongestionControl.DROP),
    "imu": (IMU_ENCODING, zenoh.CongestionControl.DROP),
    "drift": (JSON_ENCODING, zenoh.CongestionControl.DROP),
    "servo": (JSON_ENCODING, zenoh.CongestionControl.DROP),
    "health": (JSON_ENCODING, zenoh.CongestionControl.DROP),
    "stats": (JSON_ENCODING, zenoh.CongestionControl.DROP),
    "cmd/result": (JSON_ENCODING, zenoh.CongestionControl.BLOCK),
    "events": (JSON_ENCODING, zenoh.CongestionControl.BLOCK),
}
# Telemetry built and put only while a subscriber matches (Zenoh's matching status): with
# nobody listening, the reader thread neither builds the model nor puts it. Events and command
# results always go out (rare, and each one matters).
MATCHED_KEYS = ("attitude", "imu", "drift", "servo", "health", "stats")


def zenoh_config(settings: ZenohSettings) -> zenoh.Config:
    """A Zenoh config: the JSON5 file as base (if any), then mode, endpoints and scouting.

    With a config file, mode and endpoints from our settings override it only where they were
    given explicitly (so the file's own endpoints survive unless a flag says otherwise).
    """
    explicit = settings.model_fields_set
    if settings.config_file is not None:
        config = zenoh.Config.from_file(str(settings.config_file))
    else:
        config = zenoh.Config()
        explicit = explicit | {"mode", "listen", "connect", "multicast_scouting"}
    if "mode" in explicit:
        config.insert_json5("mode", json.dumps(settings.mode))
    if "listen" in explicit:
        config.insert_json5("listen/endpoints", json.dumps(settings.listen))
    if "connect" in explicit:
        config.insert_json5("connect/endpoints", json.dumps(settings.connect))
        if settings.connect:
            # Wait for the router forever, so start-up order does not matter.
            config.insert_json5("connect/timeout_ms", "-1")
    if "multicast_scouting" in explicit:
        config.insert_json5("scouting/multicast/enabled", json.dumps(settings.multicast_scouting))
    unscouted = settings.mode != "client" and not settings.multicast_scouting
    if settings.config_file is None and unscouted:
        # zenoh.open waits scouting/delay (500 ms) for multicast-scouted peers; with multicast
        # off none can come, and that half second was a fifth of a warm start
        config.insert_json5("scouting/delay", "0")
    return config


class _Every:
    """True at most ``hz`` times a second of the clock it is given (board time: the rate is
    of the data, so a read that brings several blocks at once publishes each block's turn)."""

    def __init__(self, hz: float) -> None:
        self.hz = hz
        self._next = 0.0

    def due(self, now: float) -> bool:
        period = 1.0 / self.hz
        if now < self._next - 2.0 * period:  # the clock went back (the board rebooted)
            self._next = now
        if now < self._next - 0.2 * period:  # slack: blocks arrive with jitter
            return False
        self._next += period
        if self._next <= now:  # first call, or a gap in the data: no burst to catch up
            self._next = now + period
        return True

    def due_rows(self, t: NDArray[np.float64]) -> list[int]:
        """The rows of a block (times ``t`` (M,), increasing) that are due: one per period of
        ``t``, the newest row before the next one is due, so a 10 ms block gives its last row
        and a block that holds 100 ms of samples (a late read) gives ten, not one."""
        n = len(t)
        if n == 0:
            return []
        period = 1.0 / self.hz
        first, newest = float(t[0]), float(t[-1])
        if newest < self._next - 2.0 * period:  # the clock went back
            self._next = first
        slack = 0.2 * period
        if newest < self._next - slack:  # nothing due
            return []
        # The usual block (no longer than a period, due from its first row): its last row,
        # what the search below finds, without the two searches (100 blocks a second).
        following = self._next + period
        if following <= first:
            following = first + period
        if first >= self._next - slack and newest < following - slack:
            self._next = following
            return [n - 1]
        return self._searched(t)

    def _searched(self, t: NDArray[np.float64]) -> list[int]:
        """The due rows of ``t`` found by search, one period at a time (what the shortcut of
        :meth:`due_rows` must agree with)."""
        period = 1.0 / self.hz
        slack = 0.2 * period
        rows: list[int] = []
        i = int(np.searchsorted(t, self._next - slack))
        while i < len(t):
            now = float(t[i])
            self._next += period
            if self._next <= now:
                self._next = now + period
            # of the rows up to the next due one, the newest (a whole block: its last row)
            last = int(np.searchsorted(t, self._next - slack)) - 1
            rows.append(last)
            i = last + 1
        return rows


# Servo follows the estimated blocks; this long without one, fresh samples carry it instead.
ESTIMATES_STALE_S = 0.1


class TelemetryViews(Protocol):
    """What the bridge publishes and answers queries with (the Gateway's views)."""

    def attitude(self, batch: Batch | None = None, row: int = -1) -> m.Attitude | None: ...
    def drift(self, batch: Batch | None = None) -> m.Drift | None: ...
    def servo(self, batch: Batch | None = None) -> m.Servo | None: ...
    def health(self) -> m.Health: ...
    def stats(self) -> m.Stats: ...
    def state_json(self) -> bytes: ...
    def config_view(self) -> dict[str, Any]: ...


class CommandPort(Protocol):
    """Where inbound commands go: validated (domain errors raised at once), sent, and a future
    that resolves on the board's ack."""

    def submit_setpoint(
        self, request: m.SetpointRequest
    ) -> tuple[Future[CommandOutcome], m.Commanded]: ...

    def submit_mode(self, request: m.ModeRequest) -> Future[CommandOutcome]: ...


class CommandAdapter:
    """Inbound commands onto a :class:`CommandPort`: the JSON bodies of ``PUT /setpoint`` and
    ``POST /mode`` in, each outcome (invalid, refused, the board's ack or its failure) out
    through ``answer`` as a :class:`CommandResult`. It knows no Zenoh (the bridge feeds it
    payload bytes from its subscribers) and never raises into its caller."""

    def __init__(self, port: CommandPort, answer: Callable[[m.CommandResult], None]) -> None:
        self.port = port
        self.answer = answer
        self.received = 0
        self.invalid = 0

    def setpoint(self, payload: bytes) -> None:
        self.received += 1
        try:
            request = m.SetpointRequest.model_validate_json(payload)
            future, _ = self.port.submit_setpoint(request)
        except (ValidationError, GatewayError, ValueError) as exc:
            self._refused("setpoint", exc)
            return
        future.add_done_callback(lambda f: self._answered("setpoint", f))

    def mode(self, payload: bytes) -> None:
        self.received += 1
        try:
            request = m.ModeRequest.model_validate_json(payload)
            future = self.port.submit_mode(request)
        except (ValidationError, GatewayError, ValueError) as exc:
            self._refused("mode", exc)
            return
        action = request.action.value
        future.add_done_callback(lambda f: self._answered(action, f))

    def _refused(self, command: str, exc: Exception) -> None:
        self.invalid += 1
        self.answer(m.CommandResult(ok=False, command=command, attempts=0, detail=str(exc)))

    def _answered(self, command: str, future: Future[CommandOutcome]) -> None:
        exc = future.exception()
        if exc is None:
            result = m.CommandResult(ok=True, command=command, attempts=future.result().attempts)
        else:
            result = m.CommandResult(ok=False, command=command, attempts=0, detail=str(exc))
        self.answer(result)


class ZenohBridge:
    """Opens the session, declares everything, publishes batches from its own listener."""

    def __init__(
        self,
        *,
        device: str,
        settings: ZenohSettings,
        publish: Callable[[], PublishSettings],
        views: TelemetryViews,
        commands: CommandPort,
        session_config: Callable[[], AbstractContextManager[zenoh.Config]] | None = None,
        secured: bool = False,
        watch: Callable[[zenoh.Session], Any] | None = None,
    ) -> None:
        self.device = device
        self._settings = settings
        # The session's config while it opens (gateway.security adds authentication and access
        # control, and may hold a temporary file until the session is open).
        self._session_config = session_config or (lambda: nullcontext(zenoh_config(settings)))
        self._secured = secured  # commands reaching us passed Zenoh's access control
        self._watch = watch
        self._publish = publish  # read on each use: PATCH /config changes it live
        self.views = views
        self.inbound = CommandAdapter(commands, self._publish_result)
        self.prefix = f"stabplat/{self.device}"
        self._session: zenoh.Session | None = None
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._declared: list[Any] = []
        self.name = "zenoh"  # the pipeline listener protocol: submit() below
        self.listener: QueuedListener[tuple[str, Any]] = QueuedListener(
            "zenoh", self._publish_job, maxsize=publish().queue_size
        )
        self.published: dict[str, int] = dict.fromkeys(KEYS, 0)
        self.put_errors: dict[str, int] = dict.fromkeys(KEYS, 0)
        # Per key of MATCHED_KEYS: whether a subscriber matches (set by Zenoh's matching
        # listener; False until the session is open), and how many messages that were due
        # went unbuilt for want of one.
        self.matched: dict[str, bool] = dict.fromkeys(MATCHED_KEYS, False)
        self.unmatched: dict[str, int] = dict.fromkeys(MATCHED_KEYS, 0)
        self.queries = 0
        pub = publish()
        self._attitude_every = _Every(pub.attitude_hz)
        self._servo_every = _Every(pub.servo_hz)
        self._drift_every = _Every(pub.drift_hz)
        self._estimated_mono = -1e9  # when the newest estimated block came (reader thread)
        self.view_errors = 0
        self._stop = threading.Event()
        self._periodic: threading.Thread | None = None
        # Client mode opens the session on this thread; until then, what health reports.
        self._opener: threading.Thread | None = None
        self._opening = threading.Lock()
        self.waiting_for: str | None = None

    # --- lifecycle --------------------------------------------------------------------------

    def __enter__(self) -> ZenohBridge:
        settings = self._settings
        if settings.mode == "client":
            # A client's zenoh.open waits for a router (for ever with connect/timeout_ms -1),
            # holding up REST and the signal handlers: open it on a thread instead, one
            # bounded attempt at a time, and say in /health what it waits for.
            self.waiting_for = "waiting for the Zenoh router at " + (
                ", ".join(settings.connect) or "(the config file's endpoints)"
            )
            self._opener = threading.Thread(
                target=self._open_when_reachable, name="stabplat-zenoh-open", daemon=True
            )
            self._opener.start()
            return self
        with self._session_config() as config:
            self._session = zenoh.open(config)
        self._start()
        return self

    def _open_when_reachable(self) -> None:
        delay_s, said = 0.5, False
        while not self._stop.is_set():
            try:
                with self._session_config() as config:
                    config.insert_json5("connect/timeout_ms", str(CLIENT_ATTEMPT_MS))
                    session = zenoh.open(config)
            except Exception as exc:  # zenoh.ZError: no router answered within the attempt
                if not said:
                    log.warning("%s (%s); retrying", self.waiting_for, _first_line(exc))
                    said = True
                self._stop.wait(delay_s)
                delay_s = min(delay_s * 2.0, 5.0)
                continue
            with self._opening:
                if self._stop.is_set():  # stopped while the attempt was under way
                    session.close()
                    return
                self._session = session
                try:
                    self._start()
                except Exception:  # _start closed the session
                    self._session = None
                    log.exception("declaring the Zenoh keys failed")
                    return
                self.waiting_for = None
            return

    def _start(self) -> None:
        settings = self._settings
        assert self._session is not None
        try:
            self._declare()
        except Exception:
            self._session.close()
            raise
        self.listener.start()
        self._periodic = threading.Thread(
            target=self._run_periodic, name="stabplat-zenoh-health", daemon=True
        )
        self._periodic.start()
        where = (
            settings.listen
            if "listen" in settings.model_fields_set or not settings.config_file
            else []
        )
        log.info(
            "zenoh %s session: listening on %s, connecting to %s, keys %s/**",
            settings.mode,
            ", ".join(where) or "(config file)",
            ", ".join(settings.connect) or "-",
            self.prefix,
        )

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        if self._opener is not None:  # an attempt under way closes its own session
            self._opener.join(timeout=0.2)
        with self._opening:  # the opener either finished or will close its own session
            self._close()

    def _close(self) -> None:
        if self._periodic is not None:
            self._periodic.join(timeout=2.0)
        self.listener.stop()
        if self._session is not None:
            for entity in reversed(self._declared):
                with contextlib.suppress(Exception):  # already gone with the session
                    entity.undeclare()
            self._session.close()
            self._session = None

    def _declare(self) -> None:
        session = self._session
        assert session is not None
        for key, (encoding, congestion) in KEYS.items():
            publisher = session.declare_publisher(
                f"{self.prefix}/{key}",
                encoding=zenoh.Encoding(encoding),
                congestion_control=congestion,
                priority=zenoh.Priority.INTERACTIVE_HIGH
                if key == "cmd/result"
                else zenoh.Priority.DATA,
                express=key in ("imu", "attitude", "cmd/result"),
            )
            self._publishers[key] = publisher
            self._declared.append(publisher)
            if key in self.matched:
                self._declared.append(publisher.declare_matching_listener(self._on_matching(key)))
                # after the listener: a subscriber that came in between is seen by one of them
                status: Any = publisher.matching_status  # a MatchingStatus (the stub: bool)
                self.matched[key] = bool(status.matching)
        inbound = self.inbound
        for key, handle in (("cmd/setpoint", inbound.setpoint), ("cmd/mode", inbound.mode)):
            self._declared.append(
                session.declare_subscriber(f"{self.prefix}/{key}", _payload_to(handle))
            )
        self._declared.append(session.declare_queryable(f"{self.prefix}/config", self._on_config))
        self._declared.append(session.declare_queryable(f"{self.prefix}/state", self._on_state))
        self._declared.append(session.liveliness().declare_token(f"{self.prefix}/alive"))
        if self._watch is not None:  # tls mode: who connects (gateway.security)
            self._declared.append(self._watch(session))

    def _on_matching(self, key: str) -> Callable[[zenoh.MatchingStatus], None]:
        """The matching listener's callback for ``key`` (on a Zenoh thread)."""

        def callback(status: zenoh.MatchingStatus) -> None:
            self.matched[key] = bool(status.matching)

        return callback

    # --- publishing ---------------------------------------------------------------------------

    def _put(self, key: str, payload: bytes | str) -> None:
        try:
            self._publishers[key].put(payload)
            self.published[key] += 1
        except Exception:  # session closing, or a Zenoh error: count, never raise into the pipeline
            self.put_errors[key] += 1

    def _put_model(self, key: str, model: m.BaseModel | None) -> None:
        if model is not None:
            self._put(key, model.model_dump_json())

    def submit(self, batch: Batch) -> None:
        """The pipeline's listener hook, on the reader thread: never blocks.

        A batch of fresh samples goes out on ``imu`` at once. An estimated block puts what is
        due of attitude, drift and servo (its last samples are the newest raw ones too), paced
        on board time, here on the reader thread: a model and its JSON cost less than waking
        another thread, which on a loaded machine can preempt the reader while it holds the
        interpreter lock. Servo is paced on fresh samples only while no estimate comes
        (estimator starting or failing). A key no subscriber matches is paced all the same
        but neither built nor put (counted in ``unmatched``); REST builds its views from the
        newest batch when asked."""
        if batch.estimate is not None:  # an estimated block: its samples went out already
            self._estimated_mono = batch.arrival_mono
            t_board = _last_time(batch)
            attitude = self._attitude_every.due_rows(batch.estimate.t)
            if not self._wanted("attitude", len(attitude)):
                attitude = []
            drift = self._wanted("drift", self._drift_every.due(t_board))
            servo = self._wanted("servo", self._servo_every.due(t_board))
            if attitude or drift or servo:
                self._put_views(batch, attitude=attitude, drift=drift, servo=servo)
            return
        if self._wanted("imu", 1) and self._publish().imu:
            try:
                self._put_imu(batch)
            except Exception:  # a bug here must not cost the pipeline its batch
                self.put_errors["imu"] += 1
                if self.put_errors["imu"] <= 3:
                    log.exception("encoding an imu message failed")
        stale = batch.arrival_mono - self._estimated_mono > ESTIMATES_STALE_S
        if stale and self._wanted("servo", self._servo_every.due(_last_time(batch))):
            self._put_views(batch, attitude=[], drift=False, servo=True)

    def _wanted(self, key: str, due: int) -> bool:
        """Whether the ``due`` messages of ``key`` (a count, or a bool for one) are to be built:
        some are due and a subscriber matches; with none matching they are counted in
        ``unmatched`` instead."""
        if not due:
            return False
        if self.matched[key]:
            return True
        self.unmatched[key] += int(due)
        return False

    def _put_views(self, batch: Batch, *, attitude: list[int], drift: bool, servo: bool) -> None:
        """Put the attitude of each row in ``attitude``, and servo and drift if due."""
        views = self.views
        try:
            last = len(batch.t_board_s) - 1
            for row in attitude:
                self._put_model("attitude", views.attitude(batch, -1 if row == last else row))
            if servo:
                self._put_model("servo", views.servo(batch))
            if drift:
                self._put_model("drift", views.drift(batch))
        except Exception:  # a view's bug must not cost the pipeline its batch
            self.view_errors += 1
            if self.view_errors <= 3:
                log.exception("building a published view failed")

    def _put_imu(self, batch: Batch) -> None:
        clock = batch.clock
        wall = time.time() - time.monotonic()  # monotonic -> wall, now (as clock_info)
        self._put(
            "imu",
            encode_imu(
                batch.index,
                batch.t_board_s,
                batch.gyro,
                batch.acc,
                batch.gimbal,
                clock.offset_s + wall,  # the tick map in wall-clock seconds (clock_info)
                clock.drift_ppm,
                batch.arrival_mono + wall,
            ),
        )

    def on_event(self, event: m.BoardEvent) -> None:
        """A board event (any thread): queued, put on ``events`` by the publishing thread."""
        self.listener.submit(("events", event))

    def _publish_job(self, job: tuple[str, Any]) -> None:
        key, item = job  # ("events", BoardEvent): the only job queued
        self._put_model(key, item)

    def _run_periodic(self) -> None:
        # Health and stats go out even when no telemetry arrives (that is when they matter).
        while not self._stop.wait(1.0 / self._publish().health_hz):
            try:
                for key, view in (("health", self.views.health), ("stats", self.views.stats)):
                    if self._wanted(key, 1):
                        self._put_model(key, view())
            except Exception:
                log.exception("publishing health failed")

    @property
    def busy(self) -> bool:
        """Whether the publishing thread has work in hand or queued."""
        return self.listener.busy

    def apply_rates(self) -> None:
        pub = self._publish()
        self._attitude_every.hz = pub.attitude_hz
        self._servo_every.hz = pub.servo_hz
        self._drift_every.hz = pub.drift_hz

    # --- inbound --------------------------------------------------------------------------------

    def _publish_result(self, result: m.CommandResult) -> None:
        # Zenoh's access control let only an operator's command through (docs/security.md).
        subject = "zenoh-operator" if self._secured else "zenoh-anonymous"
        result_text = "ok" if result.ok else "failed"
        audit(subject, result.command, result_text, channel="zenoh", detail=result.detail)
        self._put_model("cmd/result", result)

    def _on_config(self, query: zenoh.Query) -> None:
        self.queries += 1
        query.reply(
            f"{self.prefix}/config",
            json.dumps(self.views.config_view()),
            encoding=zenoh.Encoding(JSON_ENCODING),
        )

    def _on_state(self, query: zenoh.Query) -> None:
        self.queries += 1
        query.reply(
            f"{self.prefix}/state",
            self.views.state_json(),
            encoding=zenoh.Encoding(JSON_ENCODING),
        )

    # --- views ---------------------------------------------------------------------------------

    def counters(self) -> dict[str, dict[str, int]]:
        out: dict[str, dict[str, int]] = {
            f"zenoh/{key}": {"published": self.published[key], "errors": self.put_errors[key]}
            for key in KEYS
        }
        for key, count in self.unmatched.items():
            out[f"zenoh/{key}"]["unmatched"] = count
        out["zenoh/queue"] = self.listener.counters()
        out["zenoh/inbound"] = {
            "commands": self.inbound.received,
            "invalid": self.inbound.invalid,
            "queries": self.queries,
        }
        return out

    def __repr__(self) -> str:
        return f"ZenohBridge(prefix={self.prefix!r}, dropped={self.listener.dropped})"


def _payload_to(handle: Callable[[bytes], None]) -> Callable[[zenoh.Sample], None]:
    """A subscriber callback handing ``handle`` each sample's payload bytes."""

    def callback(sample: zenoh.Sample) -> None:
        handle(sample.payload.to_bytes())

    return callback


def _first_line(exc: BaseException) -> str:
    """A Zenoh error's message without the Rust source location it ends with."""
    return str(exc).split(" at /", 1)[0].strip() or type(exc).__name__


def _last_time(batch: Batch) -> float:
    """Board time of a batch's newest sample, s (0.0 for an empty batch)."""
    return float(batch.t_board_s[-1]) if len(batch.t_board_s) else 0.0
