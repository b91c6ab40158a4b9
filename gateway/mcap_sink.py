"""MCAP recordings (``stabplat run --record-mcap FILE``, ``stabplat export ... OUT.mcap``).

One MCAP file (the ``mcap`` package's writer, chunked, zstd or lz4 where available) with one
channel per kind of message, all JSON with a JSON schema, so Foxglove opens it as it is:

=============  =================================================================  ==========
topic          message                                                            rate
=============  =================================================================  ==========
``/wire``      the bytes of one read from the link, base64 (whole or part frames)  every read
``/imu``       one batch of calibrated samples: board time, gyro, six accs, gimbal  every batch
``/attitude``  the ``stabplat/<device>/attitude`` JSON (docs/schemas/)            every block
``/servo``     the ``servo`` JSON                                                 ≤ 50 Hz
``/health``    the ``health`` JSON                                                1 Hz
=============  =================================================================  ==========

Log time is the host's Unix time of the read (for an export, the recorded time of the read),
kept non-decreasing. Everything is written on the sink's thread (gateway.sink), never on the
reader thread. The JSON of ``/imu`` and ``/wire`` is made by ``orjson`` straight from the
batch's arrays (one C call per message, no Python float per sample: the stdlib's ``json`` took
1.5 ms a batch, and held the interpreter lock all along); the views' models are pydantic's
JSON.
"""

from __future__ import annotations

import base64
import json
import os
from pathlib import Path
from typing import IO, Any

import numpy as np

from gateway import models as m
from gateway.pipeline import Batch
from gateway.sink import Item, ThreadedSink

__all__ = ["McapSink", "TOPICS", "require_mcap", "imu_json", "wire_json"]

SERVO_PERIOD_NS = 20_000_000  # 50 Hz
HEALTH_PERIOD_NS = 1_000_000_000

_WIRE_SCHEMA = {
    "title": "stabplat.Wire",
    "type": "object",
    "properties": {
        "t_host": {"type": "number", "description": "Unix time of the read, s"},
        "data": {"type": "string", "contentEncoding": "base64", "description": "bytes read"},
    },
    "required": ["t_host", "data"],
}
_VEC3 = {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3}
_IMU_SCHEMA = {
    "title": "stabplat.ImuBatch",
    "type": "object",
    "properties": {
        "index": {"type": "integer", "description": "running index of the first sample"},
        "t_board_s": {"type": "array", "items": {"type": "number"}, "description": "board s"},
        "gyro_radps": {"type": "array", "items": _VEC3, "description": "(N, 3) platform frame"},
        "acc_mps2": {
            "type": "array",
            "items": {"type": "array", "items": {"type": "number"}},
            "description": "(N, 6) xp xn yp yn zp zn",
        },
        "gimbal_rad": {"type": "array", "items": _VEC3, "description": "(N, 3) encoder angles"},
    },
    "required": ["index", "t_board_s", "gyro_radps", "acc_mps2", "gimbal_rad"],
}
TOPICS: dict[str, dict[str, Any]] = {
    "/wire": _WIRE_SCHEMA,
    "/imu": _IMU_SCHEMA,
    "/attitude": m.Attitude.model_json_schema(),
    "/servo": m.Servo.model_json_schema(),
    "/health": m.Health.model_json_schema(),
}
_SCHEMA_NAMES = {
    "/wire": "stabplat.Wire",
    "/imu": "stabplat.ImuBatch",
    "/attitude": "stabplat.Attitude",
    "/servo": "stabplat.Servo",
    "/health": "stabplat.Health",
}


def require_mcap() -> Any:
    """The ``mcap`` writer module, or a clear error naming the extra that installs it."""
    try:
        import orjson  # noqa: F401  (the messages' JSON)
        from mcap import writer
    except ImportError as exc:
        raise RuntimeError(
            "MCAP needs the 'mcap' and 'orjson' packages: pip install 'stabplat[viz]'"
        ) from exc
    return writer


def imu_json(batch: Batch) -> bytes:
    """The ``/imu`` message of one batch (schema ``stabplat.ImuBatch``), float64 as it is."""
    import orjson

    return orjson.dumps(
        {
            "index": batch.index,
            "t_board_s": np.ascontiguousarray(batch.t_board_s),
            "gyro_radps": np.ascontiguousarray(batch.gyro),
            "acc_mps2": np.ascontiguousarray(batch.acc),
            "gimbal_rad": np.ascontiguousarray(batch.gimbal),
        },
        option=orjson.OPT_SERIALIZE_NUMPY,
    )


def wire_json(t_ns: int, data: bytes) -> bytes:
    """The ``/wire`` message of one read (schema ``stabplat.Wire``)."""
    import orjson

    return orjson.dumps({"t_host": t_ns / 1e9, "data": base64.b64encode(data).decode()})


class McapSink(ThreadedSink):
    """Writes what the pipeline produces to ``path`` as MCAP; a context manager."""

    name = "mcap"

    def __init__(self, path: str | os.PathLike[str], gateway: Any, **kwargs: Any) -> None:
        kwargs.setdefault("coalesce_s", 0.05)
        super().__init__(**kwargs)
        self.path = Path(path)
        self.gateway = gateway
        self._writer_mod = require_mcap()
        self._fh: IO[bytes] | None = None
        self._writer: Any = None
        self._channels: dict[str, int] = {}
        self.messages: dict[str, int] = dict.fromkeys(TOPICS, 0)
        self._next_servo = 0
        self._next_health = 0

    def __enter__(self) -> McapSink:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = self.path.open("wb")
        writer = self._writer_mod.Writer(self._fh)
        writer.start(profile="", library="stabplat")
        for topic, schema in TOPICS.items():
            schema_id = writer.register_schema(
                name=_SCHEMA_NAMES[topic],
                encoding="jsonschema",
                data=json.dumps(schema).encode(),
            )
            self._channels[topic] = writer.register_channel(
                topic=topic,
                message_encoding="json",
                schema_id=schema_id,
                metadata={"device": str(getattr(self.gateway, "device", ""))},
            )
        self._writer = writer
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
        if self._writer is not None:
            self._writer.finish()
            self._writer = None
        if self._fh is not None:
            self._fh.close()
            self._fh = None

    def _write(self, topic: str, t_ns: int, payload: str | bytes) -> None:
        data = payload.encode() if isinstance(payload, str) else payload
        t = self.log_time(t_ns)
        self._writer.add_message(
            channel_id=self._channels[topic],
            log_time=t,
            publish_time=t,
            data=data,
            sequence=self.messages[topic],
        )
        self.messages[topic] += 1

    def handle(self, item: Item) -> None:
        gw, t_ns = self.gateway, item.t_ns
        if item.raw is not None:
            self._write("/wire", t_ns, wire_json(t_ns, item.raw))
        batch = item.batch
        if batch is not None and batch.estimate is not None:
            attitude = gw.attitude(batch)
            if attitude is not None:
                self._write("/attitude", t_ns, attitude.model_dump_json())
        elif batch is not None:
            self._write("/imu", t_ns, imu_json(batch))
            if t_ns >= self._next_servo:
                self._next_servo = t_ns + SERVO_PERIOD_NS
                servo = gw.servo(batch)
                if servo is not None:
                    self._write("/servo", t_ns, servo.model_dump_json())
        if t_ns >= self._next_health:
            self._next_health = t_ns + HEALTH_PERIOD_NS
            self._write("/health", t_ns, gw.health().model_dump_json())

    def counters(self) -> dict[str, int]:
        return {**super().counters(), "messages": sum(self.messages.values())}
