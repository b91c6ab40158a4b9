"""The gateway's one Zenoh session: publishers, the setpoint subscriber, queryables, liveliness.

Keys under ``stabplat/<device>/`` (docs/zenoh.md): ``attitude``, ``imu``, ``drift``, ``servo``,
``health``, ``stats`` are published; ``cmd/setpoint`` is subscribed (the REST setpoint schema,
JSON), and every command received there is answered on ``cmd/result``; ``config`` and
``state`` are queryables; ``alive`` is a liveliness token.

Congestion control is chosen per key on purpose: telemetry (attitude, imu, drift, servo,
health, stats) uses DROP, since a stale sample is worth nothing and a slow subscriber must
never stall the pipeline; command results use BLOCK, since losing one would leave a client
waiting. Remote publishers of ``cmd/setpoint`` should use BLOCK for the same reason.

Threads: ``imu`` is put on the pipeline's reader thread as each read is decoded (vectorised
encoding, DROP congestion control: a put never waits for a subscriber), so a sample reaches
the network without a thread hand-off. Everything that builds a JSON model (attitude, drift,
servo) is only *decided* there (rate limits) and queued as ``(key, batch)`` to the bridge's
publishing thread, which wakes only for what is due (about 150 times a second by default, not
for every 2 ms frame). Health and stats have a timer thread of their own.

Zenoh callbacks run on Zenoh's threads; they call the gateway's thread-safe domain methods and
never touch asyncio. The session is a context manager and is always closed (an open session
with a Python callback hangs the interpreter at exit).
"""

from __future__ import annotations

import contextlib
import json
import logging
import threading
import time
from typing import TYPE_CHECKING, Any

import numpy as np
import zenoh
from pydantic import ValidationError

from gateway import models as m
from gateway import security
from gateway.audit import audit
from gateway.errors import GatewayError
from gateway.imu_codec import IMU_ENCODING, encode_imu
from gateway.pipeline import Batch, QueuedListener
from gateway.settings import DEFAULT_ZENOH_ENDPOINT, ZenohSettings

if TYPE_CHECKING:
    from gateway.service import Gateway

__all__ = ["ZenohBridge", "zenoh_config", "KEYS", "JSON_ENCODING"]

log = logging.getLogger(__name__)

JSON_ENCODING = "application/json"
# key -> (encoding, congestion control)
KEYS: dict[str, tuple[str, zenoh.CongestionControl]] = {
    "attitude": (JSON_ENCODING, zenoh.CongestionControl.DROP),
    "imu": (IMU_ENCODING, zenoh.CongestionControl.DROP),
    "drift": (JSON_ENCODING, zenoh.CongestionControl.DROP),
    "servo": (JSON_ENCODING, zenoh.CongestionControl.DROP),
    "health": (JSON_ENCODING, zenoh.CongestionControl.DROP),
    "stats": (JSON_ENCODING, zenoh.CongestionControl.DROP),
    "cmd/result": (JSON_ENCODING, zenoh.CongestionControl.BLOCK),
}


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
    return config


class _Every:
    """True at most ``hz`` times a second (host monotonic time)."""

    def __init__(self, hz: float) -> None:
        self.hz = hz
        self._next = 0.0

    def due(self, now: float) -> bool:
        period = 1.0 / self.hz
        if now < self._next - 0.2 * period:  # slack: blocks arrive with jitter
            return False
        self._next += period
        if self._next <= now:  # first call, or fell behind: no burst to catch up
            self._next = now + period
        return True


class ZenohBridge:
    """Opens the session, declares everything, publishes batches from its own listener."""

    def __init__(self, gateway: Gateway) -> None:
        self.gateway = gateway
        self.device = gateway.device
        self.prefix = f"stabplat/{self.device}"
        self._session: zenoh.Session | None = None
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._declared: list[Any] = []
        self.name = "zenoh"  # the pipeline listener protocol: submit() below
        self.listener: QueuedListener[tuple[str, Batch]] = QueuedListener(
            "zenoh", self._publish_job, maxsize=gateway.settings.publish.queue_size
        )
        self.published: dict[str, int] = dict.fromkeys(KEYS, 0)
        self.put_errors: dict[str, int] = dict.fromkeys(KEYS, 0)
        self.commands_received = 0
        self.commands_invalid = 0
        self.queries = 0
        pub = gateway.settings.publish
        self._attitude_every = _Every(pub.attitude_hz)
        self._servo_every = _Every(pub.servo_hz)
        self._drift_every = _Every(pub.drift_hz)
        self._stop = threading.Event()
        self._periodic: threading.Thread | None = None

    # --- lifecycle --------------------------------------------------------------------------

    def __enter__(self) -> ZenohBridge:
        settings = self.gateway.settings.zenoh
        with security.session_config(self.gateway.settings) as config:
            self._session = zenoh.open(config)
        try:
            self._declare()
        except Exception:
            self._session.close()
            raise
        self.listener.start()
        self.gateway.pipeline.add_listener(self)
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
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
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
        self._declared.append(
            session.declare_subscriber(f"{self.prefix}/cmd/setpoint", self._on_setpoint)
        )
        self._declared.append(session.declare_queryable(f"{self.prefix}/config", self._on_config))
        self._declared.append(session.declare_queryable(f"{self.prefix}/state", self._on_state))
        self._declared.append(session.liveliness().declare_token(f"{self.prefix}/alive"))
        if self.gateway.settings.security.mode == "tls":
            self._declared.append(
                security.watch_subjects(session, self.gateway.settings, self.gateway.refusals)
            )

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
        """The pipeline's listener hook, on the reader thread: never blocks."""
        now = time.monotonic()
        if batch.estimate is not None:  # an estimated block: its samples went out already
            if self._attitude_every.due(now):
                self.listener.submit(("attitude", batch))
            if self._drift_every.due(now):
                self.listener.submit(("drift", batch))
            return
        if self.gateway.settings.publish.imu:
            try:
                self._put_imu(batch)
            except Exception:  # a bug here must not cost the pipeline its batch
                self.put_errors["imu"] += 1
                if self.put_errors["imu"] <= 3:
                    log.exception("encoding an imu message failed")
        if self._servo_every.due(now):
            self.listener.submit(("servo", batch))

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

    def _publish_job(self, job: tuple[str, Batch]) -> None:
        key, batch = job
        gw = self.gateway
        if key == "attitude":
            self._put_model("attitude", gw.attitude(batch))
        elif key == "drift":
            self._put_model("drift", gw.drift(batch))
        else:
            self._put_model("servo", gw.servo(batch))

    def _run_periodic(self) -> None:
        # Health and stats go out even when no telemetry arrives (that is when they matter).
        while not self._stop.wait(1.0 / self.gateway.settings.publish.health_hz):
            try:
                self._put_model("health", self.gateway.health())
                self._put_model("stats", self.gateway.stats())
            except Exception:
                log.exception("publishing health failed")

    def apply_rates(self) -> None:
        pub = self.gateway.settings.publish
        self._attitude_every.hz = pub.attitude_hz
        self._servo_every.hz = pub.servo_hz
        self._drift_every.hz = pub.drift_hz

    # --- inbound --------------------------------------------------------------------------------

    def _on_setpoint(self, sample: zenoh.Sample) -> None:
        self.commands_received += 1
        try:
            request = m.SetpointRequest.model_validate_json(sample.payload.to_bytes())
            future, _ = self.gateway.submit_setpoint(request)
        except (ValidationError, GatewayError, ValueError) as exc:
            self.commands_invalid += 1
            self._publish_result(
                m.CommandResult(ok=False, command="setpoint", attempts=0, detail=str(exc))
            )
            return

        def done(f: Any) -> None:
            exc = f.exception()
            if exc is None:
                outcome = f.result()
                self._publish_result(
                    m.CommandResult(ok=True, command="setpoint", attempts=outcome.attempts)
                )
            else:
                self._publish_result(
                    m.CommandResult(ok=False, command="setpoint", attempts=0, detail=str(exc))
                )

        future.add_done_callback(done)

    def _publish_result(self, result: m.CommandResult) -> None:
        # Zenoh's access control let only an operator's command through (docs/security.md).
        secured = self.gateway.settings.security.mode != "open"
        subject = "zenoh-operator" if secured else "zenoh-anonymous"
        result_text = "ok" if result.ok else "failed"
        audit(subject, result.command, result_text, channel="zenoh", detail=result.detail)
        self._put_model("cmd/result", result)

    def _on_config(self, query: zenoh.Query) -> None:
        self.queries += 1
        query.reply(
            f"{self.prefix}/config",
            json.dumps(self.gateway.config_view()),
            encoding=zenoh.Encoding(JSON_ENCODING),
        )

    def _on_state(self, query: zenoh.Query) -> None:
        self.queries += 1
        query.reply(
            f"{self.prefix}/state",
            self.gateway.state().model_dump_json(),
            encoding=zenoh.Encoding(JSON_ENCODING),
        )

    # --- views ---------------------------------------------------------------------------------

    def counters(self) -> dict[str, dict[str, int]]:
        out: dict[str, dict[str, int]] = {
            f"zenoh/{key}": {"published": self.published[key], "errors": self.put_errors[key]}
            for key in KEYS
        }
        out["zenoh/queue"] = self.listener.counters()
        out["zenoh/inbound"] = {
            "commands": self.commands_received,
            "invalid": self.commands_invalid,
            "queries": self.queries,
        }
        return out

    def __repr__(self) -> str:
        return f"ZenohBridge(prefix={self.prefix!r}, dropped={self.listener.dropped})"


_ = (np, DEFAULT_ZENOH_ENDPOINT)
