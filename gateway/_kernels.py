"""Jitted twins of the two per-frame numpy steps on the gateway's reader thread.

At 5 kHz the board sends 500 telemetry frames a second, and the reader sleeps between them,
so each frame is handled with cold caches. The numpy formulations (``protocol.wire.
unpack_telemetry``, ``protocol.calibration.Calibration.*_si``) are about twenty array
operations per frame each, and there cost ~140 µs and ~130 µs a frame; these plain loops do
both in ~35 µs. ``protocol`` stays numpy only (docs/architecture.md): the decoder takes an
``unpack`` argument, and the pipeline calibrates with :class:`FrameCalibrator`.

- :func:`unpack_telemetry`: the same signature and the same read-only ``(frames, batch)``
  ``SAMPLE_DTYPE`` array as ``protocol.wire.unpack_telemetry``, bit for bit (a property test
  compares the two on arbitrary payloads);
- :func:`telemetry_run`: the decoder's ``check_run``: how many good telemetry frames follow
  one another in the buffer (sync, header, sequence, mode, period, CRC and the final-0xA5
  rule), one loop and a two-bytes-a-step CRC table, so that ``Decoder.feed`` takes a whole
  read's frames in one step instead of one Python iteration each (the differential tests
  feed corrupted, reordered and cut streams to it and to the frame-by-frame decoder);
  :func:`host_decoder` is the gateway's decoder with both;
- :func:`unwrap_ticks`: the per-sample rule of ``gateway.timesync.TickUnwrapper`` (wraps
  removed, a step backwards taken as zero), one loop instead of the vectorised fast path and
  its fallback;
- :class:`FrameCalibrator`: decoded samples -> gyro rad/s, specific force m/s², gimbal angles
  rad and motor fraction, the formulas of ``Calibration`` and ``raw.motor_fraction`` with the
  same operations in the same order (the linear maps' sums may differ from numpy's matmul in
  the last bit; tests compare to 1e-13).

The wire layout is docs/protocol.md, "Telemetry"; the word layout of a decoded sample is
``protocol.messages.SAMPLE_DTYPE`` (18 little-endian u16: ticks lo/hi, nine ADC codes, three
encoders, three motors, status).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit
from numpy.typing import NDArray

from protocol import raw
from protocol.calibration import Calibration
from protocol.framing import Decoder, encode_frame
from protocol.messages import (
    SAMPLE_DTYPE,
    STATUS_BATCH_MASK,
    STATUS_MODE_MASK,
    BoardMode,
    MsgType,
    Telemetry,
    make_samples,
)
from protocol.wire import (
    BATCH_HEADER_SIZE,
    CRC_INIT,
    CRC_SIZE,
    HEADER_SIZE,
    PROTOCOL_VERSION,
    SAMPLE_WIRE_SIZE,
    SYNC,
)

__all__ = [
    "FrameCalibrator",
    "host_decoder",
    "telemetry_run",
    "unpack_telemetry",
    "unwrap_ticks",
    "warm_up",
]

FloatArray = NDArray[np.float64]

# as the estimator's and the simulator's kernels: cached, and no C-callable wrapper (nothing
# calls these from C; it would be compiled with every kernel on a first start)
_JIT: dict[str, Any] = {"cache": True, "no_cfunc_wrapper": True}

_WORDS = SAMPLE_DTYPE.itemsize // 2
assert SAMPLE_DTYPE.itemsize == 36 and _WORDS == 18  # the layout the kernels write


@njit(**_JIT)
def _unpack_words(
    buf: NDArray[np.uint8], frames: int, batch: int, offset: int, stride: int,
    words: NDArray[np.uint16], batch_mask: int,
) -> None:
    """Fill ``words (frames * batch, 18)`` from ``frames`` payloads ``stride`` bytes apart."""
    i = 0
    for fr in range(frames):
        base = offset + fr * stride
        t0 = (np.int64(buf[base]) | (np.int64(buf[base + 1]) << 8)
              | (np.int64(buf[base + 2]) << 16) | (np.int64(buf[base + 3]) << 24))
        period = np.int64(buf[base + 4]) | (np.int64(buf[base + 5]) << 8)
        batch_status = (np.int64(buf[base + 6]) | (np.int64(buf[base + 7]) << 8)) & batch_mask
        p = base + BATCH_HEADER_SIZE
        for j in range(batch):
            tick = (t0 + period * j) & 0xFFFFFFFF  # wrapping u32, as the board counts
            words[i, 0] = tick & 0xFFFF
            words[i, 1] = tick >> 16
            # nine 12-bit codes in 13.5 bytes: code 2c in the low 12 bits of the u16 at 3c,
            # code 2c+1 in the high 12 bits of the u16 at 3c+1, code 8 and the status nibble
            # in the u16 at 12
            for c in range(4):
                lo = np.int64(buf[p + 3 * c]) | (np.int64(buf[p + 3 * c + 1]) << 8)
                hi = np.int64(buf[p + 3 * c + 1]) | (np.int64(buf[p + 3 * c + 2]) << 8)
                words[i, 2 + 2 * c] = lo & 0x0FFF
                words[i, 3 + 2 * c] = hi >> 4
            last = np.int64(buf[p + 12]) | (np.int64(buf[p + 13]) << 8)
            words[i, 10] = last & 0x0FFF
            for c in range(6):  # encoders, then motors: u16 / i16 as they are
                words[i, 11 + c] = np.int64(buf[p + 14 + 2 * c]) | (
                    np.int64(buf[p + 15 + 2 * c]) << 8)
            words[i, 17] = (last >> 12) | batch_status
            p += SAMPLE_WIRE_SIZE
            i += 1


def _crc_tables() -> NDArray[np.int64]:
    """CRC-16/CCITT-FALSE (polynomial 0x1021, MSB first) two bytes at a time: row 0 is the
    usual table (the CRC register's top byte xor the next byte -> the next register), row 1
    the same for the byte before, so that ``crc' = T1[(crc >> 8) ^ b0] ^ T0[(crc & 0xFF) ^ b1]``
    (both follow from the CRC being linear)."""
    tables = np.empty((2, 256), dtype=np.int64)
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else crc << 1
        tables[0, byte] = crc & 0xFFFF
    for byte in range(256):
        t = int(tables[0, byte])
        tables[1, byte] = ((t & 0xFF) << 8) ^ int(tables[0, t >> 8])
    return tables


_CRC_TABLES = _crc_tables()  # a constant of the compiled code
_VERSION = PROTOCOL_VERSION
_TELEMETRY = int(MsgType.TELEMETRY)
_MAX_MODE_BITS = int(max(BoardMode)) << 4
# the sync bytes and the mode bits of batch_status' low byte, as _good_run checks them
assert SYNC == b"\xa5\x5a" and STATUS_MODE_MASK == 0x70


@njit(**_JIT)
def _good_run(buf: NDArray[np.uint8], start: int, length: int, seq: int) -> int:
    """Frames from ``start`` on, back to back, that a ``protocol.framing.RunChecker``
    counts (each check it lists, in one loop)."""
    t0 = _CRC_TABLES[0]
    t1 = _CRC_TABLES[1]
    stride = length + HEADER_SIZE + CRC_SIZE
    count = (buf.shape[0] - start) // stride
    needs_period = length > BATCH_HEADER_SIZE + SAMPLE_WIRE_SIZE
    for k in range(count):
        p = start + k * stride
        if (buf[p] != 0xA5 or buf[p + 1] != 0x5A or buf[p + 2] != _VERSION
                or buf[p + 3] != _TELEMETRY):
            return k
        if (np.int64(buf[p + 4]) | (np.int64(buf[p + 5]) << 8)) != (seq + k) & 0xFFFF:
            return k
        if (np.int64(buf[p + 6]) | (np.int64(buf[p + 7]) << 8)) != length:
            return k
        if (np.int64(buf[p + 14]) & 0x70) > _MAX_MODE_BITS:  # an undefined mode
            return k
        if needs_period and buf[p + 12] == 0 and buf[p + 13] == 0:
            return k
        end = p + stride
        if buf[end - 1] == 0xA5:  # rule 4: the frame-by-frame path resumes on it
            return k
        crc = np.int64(CRC_INIT)
        i = p + 2
        body_end = end - CRC_SIZE
        while i + 1 < body_end:
            crc = (t1[(crc >> 8) ^ np.int64(buf[i])]
                   ^ t0[(crc & 0xFF) ^ np.int64(buf[i + 1])])
            i += 2
        if i < body_end:
            crc = ((crc << 8) & 0xFFFF) ^ t0[(crc >> 8) ^ np.int64(buf[i])]
        if crc != (np.int64(buf[end - 2]) | (np.int64(buf[end - 1]) << 8)):
            return k
    return count


def telemetry_run(buffer: bytes, start: int, length: int, seq: int) -> int:
    """A ``protocol.framing.RunChecker``: how many good telemetry frames with
    ``length``-byte payloads, numbered on from ``seq``, follow one another from ``start``."""
    return int(_good_run(np.frombuffer(buffer, np.uint8), start, length, seq))


def unpack_telemetry(
    buffer: bytes, frames: int, batch: int, offset: int = 0, stride: int | None = None
) -> NDArray[np.void]:
    """``protocol.wire.unpack_telemetry``, compiled: ``frames`` payloads of ``batch`` samples
    from ``buffer`` at ``offset``, ``stride`` bytes apart -> read-only (frames, batch)
    SAMPLE_DTYPE."""
    if stride is None:
        stride = BATCH_HEADER_SIZE + SAMPLE_WIRE_SIZE * batch
    out = np.empty((frames, batch), dtype=SAMPLE_DTYPE)
    if frames and batch:
        if offset + (frames - 1) * stride + BATCH_HEADER_SIZE + SAMPLE_WIRE_SIZE * batch > len(
            buffer
        ):
            raise ValueError("telemetry payloads run past the end of the buffer")
        words = out.view("<u2").reshape(frames * batch, _WORDS)
        _unpack_words(np.frombuffer(buffer, np.uint8), frames, batch, offset, stride, words,
                      STATUS_BATCH_MASK)
    out.flags.writeable = False
    return out


@njit(**_JIT)
def unwrap_ticks(
    ticks: NDArray[np.uint32], prev: int, base: int, out: NDArray[np.int64]
) -> tuple[int, int, bool]:
    """Unwrap ``ticks (N,)`` u4 into ``out (N,)`` int64, continuing from the raw tick ``prev``
    that was unwrapped to ``base``: each step is ``(tick − previous tick) mod 2³²``, and a step
    of half the range or more (backwards: the board restarted) counts as zero. Returns
    ``(last raw tick, last unwrapped tick, whether a step went backwards)``."""
    backwards = False
    for i in range(ticks.shape[0]):
        tick = int(ticks[i])
        step = (tick - prev + 4294967296) % 4294967296
        if step >= 2147483648:
            backwards = True
            step = 0
        base += step
        out[i] = base
        prev = tick
    return prev, base, backwards


@njit(**_JIT)
def _calibrate(
    words: NDArray[np.uint16], g_scale: FloatArray, g_bias: FloatArray, g_mt: FloatArray,
    a_scale: FloatArray, a_bias: FloatArray, a_mt: FloatArray, e_offset: FloatArray,
    e_direction: FloatArray, counts_per_rev: float, motor_full_scale: float,
    gyro: FloatArray, acc: FloatArray, gimbal: FloatArray, motor: FloatArray,
) -> None:
    """Codes of ``n`` samples -> SI, in the order of operations of ``Calibration``:
    ``((code − bias) · scale) @ Mᵀ``; encoder turns ``(count − offset) · dir / counts``
    reduced to [0, 1), times 2π, roll and pitch into (−π, π]; motor ``clip(cmd / full, ±1)``."""
    two_pi = 2.0 * math.pi
    for i in range(words.shape[0]):
        for r in range(3):
            v = 0.0
            for c in range(3):
                v += ((words[i, 2 + c] - g_bias[c]) * g_scale[c]) * g_mt[c, r]
            gyro[i, r] = v
        for r in range(6):
            v = 0.0
            for c in range(6):
                v += ((words[i, 5 + c] - a_bias[c]) * a_scale[c]) * a_mt[c, r]
            acc[i, r] = v
        for r in range(3):
            turns = (words[i, 11 + r] - e_offset[r]) * e_direction[r] / counts_per_rev
            turns = turns - math.floor(turns)
            angle = turns * two_pi
            if r < 2 and angle > math.pi:
                angle -= two_pi
            gimbal[i, r] = angle
            command = np.int64(words[i, 14 + r])
            if command >= 32768:  # the u16 word of an i16
                command -= 65536
            motor[i, r] = min(max(command / motor_full_scale, -1.0), 1.0)


class FrameCalibrator:
    """One calibration's maps, applied to decoded samples in one jitted pass.

    ``calibrator(samples (N,) SAMPLE_DTYPE) -> (gyro (N, 3) rad/s, acc (N, 6) m/s²,
    gimbal (N, 3) rad, motor (N, 3))``: what ``Calibration.gyro_si``, ``acc_si``,
    ``encoder_rad`` and ``raw.motor_fraction`` give for the same fields.
    """

    __slots__ = ("calibration", "_params")

    def __init__(self, calibration: Calibration) -> None:
        self.calibration = calibration

        def arr(values: object) -> FloatArray:
            return np.ascontiguousarray(np.asarray(values, dtype=np.float64))

        c = calibration
        self._params = (
            arr(c.gyro_scale), arr(c.gyro_bias), arr(np.asarray(c.gyro_misalignment).T),
            arr(c.acc_scale), arr(c.acc_bias), arr(np.asarray(c.acc_misalignment).T),
            arr(c.encoder_offset), arr(c.encoder_direction),
            float(raw.ENCODER_COUNTS_PER_REV), float(raw.MOTOR_FULL_SCALE),
        )

    def __call__(
        self, samples: NDArray[np.void]
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        n = len(samples)
        words = np.ascontiguousarray(samples).view("<u2").reshape(n, _WORDS)
        words.flags.writeable = False  # one compiled signature for decoded and joined samples
        gyro, gimbal, motor = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
        acc = np.empty((n, 6))
        _calibrate(words, *self._params, gyro, acc, gimbal, motor)
        return gyro, acc, gimbal, motor

    def __repr__(self) -> str:
        return f"FrameCalibrator({self.calibration!r})"


def host_decoder() -> Decoder:
    """The gateway's decoder of the board's stream: ``protocol.Decoder`` with both compiled
    steps (``stabplat bench protocol`` times this one)."""
    return Decoder(unpack=unpack_telemetry, check_run=telemetry_run, receiver="host")


def warm_up() -> None:
    """Compile both kernels (or load them from numba's cache) with the argument types of the
    live path, so that the first frames are not held up behind the compiler (about a second
    on a fresh install, during which the board's first acks would time out)."""
    # Two samples a frame: the live path unwraps the read-only tick field of the samples
    # read, a strided view (layout 'A'), or a contiguous one ('C') when a read holds one
    # sample. numba compiles one specialization per layout, so the warm-up calls both (with a
    # one-sample frame alone it compiled only 'C', and the gateway its first frames' 'A').
    samples = make_samples(2)
    samples["ticks"] = (0, 200)
    frames = [encode_frame(Telemetry(samples), seq) for seq in range(3)]
    decoder = host_decoder()
    message = decoder.feed(b"".join(frames))[-1]  # the last two in one telemetry_run
    assert isinstance(message, Telemetry)
    FrameCalibrator(Calibration.nominal())(message.samples)
    ticks = message.samples["ticks"]
    out = np.empty(2, dtype=np.int64)
    unwrap_ticks(ticks, 0, 0, out)  # a read of several samples: a strided view ('A')
    unwrap_ticks(ticks[:1], 0, 0, out)  # a read of one (a batch-1 board): contiguous ('C')
