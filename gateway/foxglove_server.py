"""``stabplat run --foxglove HOST:PORT``: a Foxglove WebSocket server (the ``foxglove-sdk``).

Channels (docs/foxglove-layout.json arranges them in a 3D panel and plots):

==================  ============================================================  ========
topic               message                                                       rate
==================  ============================================================  ========
``/tf``             FrameTransform ``world`` (ENU) -> ``platform``: the attitude   ≤ 50 Hz
``/attitude``       roll, pitch, azimuth and their 1-sigma, degrees                ≤ 50 Hz
``/rates``          platform angular rate about roll, pitch, azimuth, °/s           ≤ 50 Hz
``/gimbal``         encoder angles (°) and rates (°/s), motor drive, board mode    ≤ 50 Hz
``/drift``          estimated gyro drift x, y, z, °/h                              5 Hz
``/health``         the ``stabplat/<device>/health`` JSON                          1 Hz
==================  ============================================================  ========

The quaternion convention (estimator.quaternion) maps platform vectors to the reference frame,
which is exactly the rotation of a FrameTransform from parent ``world`` to child ``platform``.
The server has its own SDK context, so two gateways in one process do not mix. The reader
thread only decides (rate limits, and whether a client subscribes to a channel that is due)
and queues; messages are built and logged on the sink's thread, and only for the channels
some client subscribes to (``Channel.has_sinks``): nobody watching costs nothing.
"""

from __future__ import annotations

from typing import Any

from gateway import models as m
from gateway.pipeline import Batch
from gateway.sink import Item, ThreadedSink

__all__ = ["FoxgloveSink", "require_foxglove", "SUBPROTOCOL"]

SUBPROTOCOL = "foxglove.sdk.v1"  # the SDK's server also accepts foxglove.websocket.v1
FAST_HZ = 50.0
DRIFT_HZ = 5.0
HEALTH_PERIOD_NS = 1_000_000_000


def require_foxglove() -> Any:
    """The ``foxglove`` module, or a clear error naming the extra that installs it."""
    try:
        import foxglove
    except ImportError as exc:
        raise RuntimeError(
            "--foxglove needs the 'foxglove-sdk' package: pip install 'stabplat[viz]'"
        ) from exc
    return foxglove


def _axes(prefix: str, values: Any, suffix: str) -> dict[str, float]:
    return {
        f"{prefix}{name}{suffix}": float(v)
        for name, v in zip(("roll", "pitch", "azimuth"), values, strict=True)
    }


def _schema(props: list[str], title: str) -> dict[str, Any]:
    return {
        "title": title,
        "type": "object",
        "properties": {p: {"type": "number"} for p in props},
    }


class FoxgloveSink(ThreadedSink):
    """Serves the platform to Foxglove on ``host:port`` (port 0: any free one, see ``port``)."""

    name = "foxglove"

    def __init__(self, gateway: Any, host: str = "127.0.0.1", port: int = 8765) -> None:
        super().__init__(maxsize=256, coalesce_s=0.02)
        self.gateway = gateway
        self.host = host
        self._port = port
        self._fox = require_foxglove()
        self._server: Any = None
        self._context: Any = None
        self._channels: dict[str, Any] = {}
        self._next_fast = 0.0
        self._next_servo = 0.0
        self._next_drift = 0.0
        self._next_health = 0
        self.logged = 0
        self.messages: dict[str, int] = {}  # per topic

    @property
    def port(self) -> int:
        return int(self._server.port) if self._server is not None else self._port

    def __enter__(self) -> FoxgloveSink:
        fox = self._fox
        from foxglove.channels import FrameTransformChannel

        context = self._context = fox.Context()  # kept: a dropped context drops its channels
        self._server = fox.start_server(
            name=f"stabplat {self.gateway.device}",
            host=self.host,
            port=self._port,
            context=context,
        )
        meta = {"device": str(self.gateway.device)}
        self._channels["/tf"] = FrameTransformChannel("/tf", context=context, metadata=meta)
        schemas = {
            "/attitude": _schema(
                [*_axes("", (0, 0, 0), "_deg"), *_axes("sigma_", (0, 0, 0), "_deg")],
                "stabplat.Attitude",
            ),
            "/rates": _schema(list(_axes("", (0, 0, 0), "_dps")), "stabplat.Rates"),
            "/gimbal": _schema(
                [
                    *_axes("", (0, 0, 0), "_deg"),
                    *_axes("", (0, 0, 0), "_rate_dps"),
                    *_axes("motor_", (0, 0, 0), ""),
                ],
                "stabplat.Gimbal",
            ),
            "/drift": _schema(["x_dph", "y_dph", "z_dph"], "stabplat.Drift"),
            "/health": m.Health.model_json_schema(),
        }
        for topic, schema in schemas.items():
            self._channels[topic] = fox.Channel(
                topic, schema=schema, message_encoding="json", context=context, metadata=meta
            )
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
        if self._server is not None:
            self._server.stop()
            self._server = None

    def _watched(self, *topics: str) -> bool:
        """Does some client subscribe to one of ``topics``? (a call into the SDK, no I/O)"""
        return any(self._channels[t].has_sinks() for t in topics)

    def wants(self, batch: Batch) -> bool:
        # On the reader thread: one block in two, one batch in ten, not every one, and only
        # when a client subscribes to what would be logged.
        now = batch.arrival_mono
        if batch.estimate is not None:
            if now < self._next_fast:
                return False
            self._next_fast = now + 1.0 / FAST_HZ
            return self._watched("/tf", "/attitude", "/rates", "/drift", "/health")
        if now < self._next_servo:
            return False
        self._next_servo = now + 1.0 / FAST_HZ
        return self._watched("/gimbal", "/health")

    def _log(self, topic: str, msg: Any, t_ns: int) -> None:
        self._channels[topic].log(msg, log_time=t_ns)
        self.logged += 1
        self.messages[topic] = self.messages.get(topic, 0) + 1

    def handle(self, item: Item) -> None:
        gw, t_ns, batch = self.gateway, self.log_time(item.t_ns), item.batch
        if batch is None:
            return
        if batch.estimate is not None:
            if self._watched("/tf", "/attitude", "/rates"):
                att = gw.attitude(batch)
                if att is not None:
                    self._log_attitude(att, t_ns)
            if batch.arrival_mono >= self._next_drift and self._watched("/drift"):
                self._next_drift = batch.arrival_mono + 1.0 / DRIFT_HZ
                drift = gw.drift(batch)
                if drift is not None:
                    d = drift.drift_dph
                    self._log("/drift", {"x_dph": d[0], "y_dph": d[1], "z_dph": d[2]}, t_ns)
        elif self._watched("/gimbal"):
            servo = gw.servo(batch)
            if servo is not None:
                gimbal = {
                    **_axes("", servo.gimbal_deg, "_deg"),
                    **_axes("", servo.gimbal_rate_dps, "_rate_dps"),
                    **_axes("motor_", servo.motor, ""),
                    "board_mode": servo.board_mode,
                }
                self._log("/gimbal", gimbal, t_ns)
        if t_ns >= self._next_health and self._watched("/health"):
            self._next_health = t_ns + HEALTH_PERIOD_NS
            self._log("/health", gw.health().model_dump(mode="json"), t_ns)

    def _log_attitude(self, att: m.Attitude, t_ns: int) -> None:
        """``/tf``, ``/attitude`` and ``/rates`` of one attitude, each if subscribed."""
        if self._watched("/tf"):
            from foxglove.messages import FrameTransform, Quaternion, Timestamp, Vector3

            w, x, y, z = att.q
            self._log(
                "/tf",
                FrameTransform(
                    timestamp=Timestamp(sec=t_ns // 1_000_000_000, nsec=t_ns % 1_000_000_000),
                    parent_frame_id="world",
                    child_frame_id="platform",
                    translation=Vector3(x=0.0, y=0.0, z=0.0),
                    rotation=Quaternion(x=x, y=y, z=z, w=w),
                ),
                t_ns,
            )
        if self._watched("/attitude"):
            self._log(
                "/attitude",
                {**_axes("", att.euler_deg, "_deg"), **_axes("sigma_", att.sigma_deg, "_deg")},
                t_ns,
            )
        if self._watched("/rates"):
            self._log("/rates", _axes("", att.rate_dps, "_dps"), t_ns)

    def counters(self) -> dict[str, int]:
        return {**super().counters(), "logged": self.logged}
