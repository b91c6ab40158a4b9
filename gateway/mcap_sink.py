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
kept non-decreasing. Nothing runs on the reader thread: the sink's thread (gateway.sink) makes
each message's JSON, ``orjson`` straight from the batch's arrays for ``/imu`` and ``/wire``
(one C call a message, no Python float per sample: the stdlib's ``json`` took 1.5 ms for a
10-sample batch and held the interpreter lock all along), pydantic's for the views, and hands
each wake-up's messages in one pipe write to the writer's own process
(gateway/mcap_writer.py), which does the MCAP records, chunks, zstd and the file off the
gateway's interpreter.
"""

from __future__ import annotations

import base64
import contextlib
import json
import logging
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np

from gateway import models as m
from gateway.mcap_writer import HEADER, MESSAGE
from gateway.pipeline import Batch
from gateway.sink import Item, ThreadedSink

__all__ = ["McapSink", "TOPICS", "require_mcap", "imu_json", "wire_json"]

log = logging.getLogger(__name__)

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
        require_mcap()
        self._proc: subprocess.Popen[bytes] | None = None
        self._pending: list[bytes] = []
        self._index = {topic: i for i, topic in enumerate(TOPICS)}
        self.messages: dict[str, int] = dict.fromkeys(TOPICS, 0)
        self.writer_errors = 0
        self._next_servo = 0
        self._next_health = 0

    def __enter__(self) -> McapSink:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        header = {
            "library": "stabplat",
            "metadata": {"device": str(getattr(self.gateway, "device", ""))},
            "channels": [
                {"topic": topic, "schema_name": _SCHEMA_NAMES[topic], "schema": json.dumps(schema)}
                for topic, schema in TOPICS.items()
            ],
        }
        self._proc = subprocess.Popen(
            # -P: not the script's folder first on sys.path (gateway/events.py is no `events`)
            [sys.executable, "-P", str(Path(__file__).with_name("mcap_writer.py")), str(self.path)],
            stdin=subprocess.PIPE,
            start_new_session=True,  # a Ctrl-C for the gateway must not cut the file short
        )
        body = json.dumps(header).encode()
        self._pending.append(HEADER.pack(len(body)) + body)
        self.flush()
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
        proc, self._proc = self._proc, None
        if proc is None:
            return
        assert proc.stdin is not None
        with contextlib.suppress(OSError):
            proc.stdin.close()  # the end of input: the writer finishes the file
        try:
            code = proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            code = proc.wait()
        if code != 0:
            self.writer_errors += 1
            log.error("the MCAP writer for %s exited with %s", self.path, code)

    def _write(self, topic: str, t_ns: int, payload: str | bytes) -> None:
        data = payload.encode() if isinstance(payload, str) else payload
        self._pending.append(MESSAGE.pack(self._index[topic], self.log_time(t_ns), len(data)))
        self._pending.append(data)
        self.messages[topic] += 1

    def flush(self) -> None:
        """Hand what this wake-up encoded to the writer's process: one write."""
        if not self._pending or self._proc is None:
            return
        data, self._pending = b"".join(self._pending), []
        assert self._proc.stdin is not None
        try:
            self._proc.stdin.write(data)
            self._proc.stdin.flush()
        except OSError:  # the writer died: count it, keep the gateway running
            self.writer_errors += 1
            if self.writer_errors <= 3:
                log.exception("the MCAP writer for %s is gone", self.path)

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
        return {
            **super().counters(),
            "messages": sum(self.messages.values()),
            "writer_errors": self.writer_errors,
        }
