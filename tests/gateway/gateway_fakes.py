"""A minimal protocol-level board for plumbing tests: level and still, acks every command.

Real encoded bytes both ways (protocol.Encoder / Decoder), so the gateway's whole stack runs.
``ack=False`` makes it ignore commands, to exercise timeouts and retries; the full physics
lives in ``simulator`` and is used by the end-to-end tests.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from protocol import Ack, Calibration, Decoder, Encoder, Telemetry, make_samples, raw
from protocol.messages import AttitudeReference, DriftCorrection, GetParam, Heartbeat

G = raw.STANDARD_GRAVITY_M_S2


class FakeBoard:
    """A transport (read/write/close) that emits 5 kHz telemetry in batches of 10."""

    def __init__(self, *, rate_hz: int = 5000, batch: int = 10, ack: bool = True) -> None:
        self.rate_hz, self.batch, self.ack = rate_hz, batch, ack
        self._enc = Encoder()
        self._dec = Decoder(report_rejected=True)
        cal = Calibration.nominal()
        self._gyro = np.round(cal.gyro_codes(np.zeros((1, 3))))[0].astype(np.uint16)
        self._acc = np.round(cal.acc_codes(np.array([[0, 0, 0, 0, G, G]])))[0].astype(np.uint16)
        self._t0: float | None = None  # starts streaming on the first read, like a port opening
        self._sent = 0
        self._out = bytearray()
        self._lock = threading.Lock()
        self.commands: list[object] = []
        self.closed = False

    def _frames_due(self) -> int:
        if self._t0 is None:
            self._t0 = time.monotonic()
        return int((time.monotonic() - self._t0) * self.rate_hz / self.batch) - self._sent

    def _frame(self) -> bytes:
        s = make_samples(self.batch)
        tick0 = self._sent * self.batch * (raw.BOARD_TICK_HZ // self.rate_hz)
        s["ticks"] = (
            tick0 + np.arange(self.batch) * (raw.BOARD_TICK_HZ // self.rate_hz)
        ) % raw.TICK_WRAP
        s["gyro"] = self._gyro
        s["acc"] = self._acc
        self._sent += 1
        return self._enc.encode(Telemetry(samples=s))

    def read(self, max_bytes: int, timeout: float) -> bytes:
        deadline = time.monotonic() + timeout
        while True:
            with self._lock:
                for _ in range(max(0, self._frames_due())):
                    self._out += self._frame()
                if self._out:
                    data = bytes(self._out[:max_bytes])
                    del self._out[:max_bytes]
                    return data
            now = time.monotonic()
            if now >= deadline:
                return b""
            time.sleep(min(deadline - now, self.batch / self.rate_hz))

    def write(self, data: bytes) -> None:
        for msg in self._dec.feed(data):
            self.commands.append(msg)
            if self.ack:
                with self._lock:
                    self._out += self._enc.encode(Ack(command_type=_type(msg), command_seq=msg.seq))

    def close(self) -> None:
        self.closed = True

    def non_heartbeats(self) -> list[object]:
        """Commands other than the gateway's own (heartbeats, the parameter query on connect,
        the pointing feedback: drift corrections and attitude references)."""
        own = Heartbeat | GetParam | DriftCorrection | AttitudeReference
        return [c for c in self.commands if not isinstance(c, own)]


def _type(msg: object) -> int:
    from protocol.wire import encode_payload

    return int(encode_payload(msg)[0])  # type: ignore[arg-type]
