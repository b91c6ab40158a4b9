"""Byte layouts: the frame header, the CRC, and every message's payload (docs/protocol.md).

Pure functions between message objects and payload bytes, little-endian throughout. Framing
(sync search, sequence numbers, resynchronisation) is `protocol.framing`'s job, not this one's.
Payload decoders raise ValueError (or struct.error) on a payload they cannot represent; the
decoder turns that into a counted, rejected frame.
"""

from __future__ import annotations

import binascii
import math
import struct
from collections.abc import Callable
from typing import Any

import numpy as np
import numpy.typing as npt

from protocol.errors import EncodeError
from protocol.messages import (
    FAULT_DEFINED_MASK,
    SAMPLE_DTYPE,
    STATUS_BATCH_MASK,
    STATUS_MODE_MASK,
    STATUS_RESERVED_MASK,
    Ack,
    AckResult,
    AttitudeReference,
    AxisSetpoint,
    BoardMode,
    DriftCorrection,
    Fault,
    GetParam,
    GyroCalibration,
    Heartbeat,
    Message,
    ModeAction,
    ModeCommand,
    MsgType,
    NackReason,
    ParamReport,
    SetParam,
    Setpoint,
    SetpointMode,
    Status,
    Telemetry,
)
from protocol.params import Param

__all__ = [
    "BATCH_HEADER_SIZE",
    "BOARD_MAX_PAYLOAD",
    "CRC_CHECK_VALUE",
    "CRC_INIT",
    "CRC_SIZE",
    "HEADER_SIZE",
    "MAX_BATCH",
    "MAX_FRAME",
    "MAX_PAYLOAD",
    "PAYLOAD_FIELDS",
    "PAYLOAD_SIZE",
    "PROTOCOL_VERSION",
    "SAMPLE_WIRE_SIZE",
    "STATUS_UPTIME_OFFSET",
    "SYNC",
    "crc16",
    "decode_payload",
    "encode_payload",
    "encode_telemetry_frames",
    "message_type",
    "payload_fields",
    "telemetry_payload_size",
    "unpack_telemetry",
]

# --- Frame ----------------------------------------------------------------------------------
SYNC = b"\xa5\x5a"
PROTOCOL_VERSION = 1
HEADER = struct.Struct("<2sBBHH")  # sync, version, type, seq, payload length
HEADER_SIZE = HEADER.size  # 8
CRC_SIZE = 2
MAX_PAYLOAD = 1024
MAX_FRAME = HEADER_SIZE + MAX_PAYLOAD + CRC_SIZE  # 1034
BOARD_MAX_PAYLOAD = 32  # the board's receive limit (docs/protocol.md §5): longest command

# CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, xorout 0, over the bytes from
# the version byte to the end of the payload; sent little-endian after the payload.
CRC_INIT = 0xFFFF
CRC_CHECK_VALUE = 0x29B1  # crc16(b"123456789")


def crc16(data: bytes | bytearray | memoryview) -> int:
    """CRC-16/CCITT-FALSE of `data` (check value 0x29B1 for b"123456789")."""
    return binascii.crc_hqx(data, CRC_INIT)


# --- Telemetry ------------------------------------------------------------------------------
BATCH_HEADER = struct.Struct("<IHH")  # first sample's ticks, tick period, batch status
BATCH_HEADER_SIZE = BATCH_HEADER.size  # 8
SAMPLE_WIRE_SIZE = 26  # 9 ADC codes in 14 B (+ 4 status bits), 3 encoders, 3 motors
MAX_BATCH = (MAX_PAYLOAD - BATCH_HEADER_SIZE) // SAMPLE_WIRE_SIZE  # 39

_MAX_MODE_BITS = int(max(BoardMode)) << 4
# Word columns of SAMPLE_DTYPE viewed as (N, 18) u16: ticks 0-1, gyro 2-4, acc 5-10,
# encoder 11-13, motor 14-16, status 17.
_WORDS = SAMPLE_DTYPE.itemsize // 2
assert SAMPLE_DTYPE.itemsize == 36 and SAMPLE_DTYPE.fields is not None
assert SAMPLE_DTYPE.fields["gyro"][1] == 4 and SAMPLE_DTYPE.fields["acc"][1] == 10


def telemetry_payload_size(batch: int) -> int:
    """Payload bytes of a telemetry frame holding `batch` samples."""
    return BATCH_HEADER_SIZE + SAMPLE_WIRE_SIZE * batch


def _check_samples(samples: Any) -> npt.NDArray[np.void]:
    if not isinstance(samples, np.ndarray) or samples.dtype != SAMPLE_DTYPE or samples.ndim != 1:
        raise EncodeError("telemetry samples must be a 1-D array of SAMPLE_DTYPE")
    return samples if samples.flags.c_contiguous else np.ascontiguousarray(samples)


Ints = npt.NDArray[Any]


def _pack_samples(
    samples: npt.NDArray[np.void], frames: int, batch: int
) -> tuple[Ints, Ints, Ints, Ints]:
    """(frames * batch,) contiguous samples -> per frame (t0, period, batch_status) and the
    packed sample words (frames, batch, 13) u16. Raises EncodeError if not representable."""
    words = samples.view("<u2").reshape(frames, batch, _WORDS)
    ticks = samples["ticks"].reshape(frames, batch)
    t0 = ticks[:, 0]
    if batch > 1:
        period = ticks[:, 1] - t0  # u32 arithmetic wraps
        if period.max() > 0xFFFF:
            raise EncodeError("tick period does not fit in u16")
        if batch > 2 and (ticks[:, 2:] - ticks[:, 1:-1] != period[:, None]).any():
            raise EncodeError("telemetry ticks must be evenly spaced")
    else:
        period = np.zeros(frames, dtype=np.uint32)
    if words[:, :, 2:11].max() > 0x0FFF:
        raise EncodeError("ADC codes must be 12-bit (0..4095)")
    status = words[:, :, 17]
    if ((status ^ status[:, :1]) & STATUS_BATCH_MASK).any():
        raise EncodeError("status bits 4..11 must be equal across a telemetry batch")
    if (status & STATUS_RESERVED_MASK).any():
        raise EncodeError("status bits 12..15 are reserved and must be 0")
    if (status & STATUS_MODE_MASK > _MAX_MODE_BITS).any():
        raise EncodeError("status bits 4..6 must hold a BoardMode (0..5)")
    if batch > 1 and not period.all():
        raise EncodeError("a telemetry batch of more than one sample needs a tick period > 0")
    batch_status = status[:, 0] & STATUS_BATCH_MASK
    # The nine codes and the status nibble form the 112-bit little-endian integer
    # sum(code_k << 12k) | nibble << 108, i.e. 7 u16 words; codes 0..7 repeat every 3 words.
    # u16 arithmetic drops the bits shifted out, which is exactly the packing.
    packed = np.empty((frames, batch, SAMPLE_WIRE_SIZE // 2), dtype="<u2")
    groups = words[:, :, 2:10].reshape(frames, batch, 2, 4)
    pairs = packed[:, :, 0:6].reshape(frames, batch, 2, 3)
    pairs[..., 0] = groups[..., 0] | (groups[..., 1] << 12)
    pairs[..., 1] = (groups[..., 1] >> 4) | (groups[..., 2] << 8)
    pairs[..., 2] = (groups[..., 2] >> 8) | (groups[..., 3] << 4)
    packed[:, :, 6] = words[:, :, 10] | (status << 12)
    packed[:, :, 7:13] = words[:, :, 11:17]  # encoders, then motors (i16 bits as u16)
    return t0, period, batch_status, packed


def _encode_telemetry(msg: Telemetry) -> bytes:
    samples = _check_samples(msg.samples)
    n = len(samples)
    if not 1 <= n <= MAX_BATCH:
        raise EncodeError(f"telemetry batch of {n} samples; allowed 1..{MAX_BATCH}")
    t0, period, batch_status, packed = _pack_samples(samples, 1, n)
    return BATCH_HEADER.pack(int(t0[0]), int(period[0]), int(batch_status[0])) + packed.tobytes()


def encode_telemetry_frames(samples: npt.NDArray[np.void], batch: int, first_seq: int) -> bytes:
    """Many telemetry frames at once: (frames * batch,) SAMPLE_DTYPE -> the frames, back to
    back, with seqs first_seq, first_seq + 1, ... (mod 65536). Byte for byte what one
    `encode_frame` per batch gives, vectorised over the frames."""
    samples = _check_samples(samples)
    if not 1 <= batch <= MAX_BATCH or len(samples) % batch:
        raise EncodeError(f"{len(samples)} samples are not whole batches of {batch}")
    frames = len(samples) // batch
    if frames == 0:
        return b""
    t0, period, batch_status, packed = _pack_samples(samples, frames, batch)
    payload = telemetry_payload_size(batch)
    size = HEADER_SIZE + payload + CRC_SIZE
    out = np.empty((frames, size // 2), dtype="<u2")  # every frame size is even
    out[:, 0] = SYNC[0] | SYNC[1] << 8
    out[:, 1] = PROTOCOL_VERSION | MsgType.TELEMETRY << 8
    out[:, 2] = (first_seq + np.arange(frames, dtype=np.uint32)) & 0xFFFF
    out[:, 3] = payload
    out[:, 4] = t0 & 0xFFFF
    out[:, 5] = t0 >> 16
    out[:, 6] = period
    out[:, 7] = batch_status
    out[:, 8:-1] = packed.reshape(frames, -1)
    raw = out.data.cast("B")
    crc = binascii.crc_hqx
    out[:, -1] = [crc(raw[i * size + 2 : (i + 1) * size - 2], CRC_INIT) for i in range(frames)]
    return out.tobytes()


def unpack_telemetry(
    buffer: bytes, frames: int, batch: int, offset: int = 0, stride: int | None = None
) -> npt.NDArray[np.void]:
    """`frames` telemetry payloads of `batch` samples each -> read-only (frames, batch)
    SAMPLE_DTYPE, vectorised over all of them at once.

    The first payload starts at `offset` in `buffer`, the next ones `stride` bytes apart
    (default: back to back, the payload size; the frame size when they are still framed).
    """
    if stride is None:
        stride = BATCH_HEADER_SIZE + SAMPLE_WIRE_SIZE * batch
    shape = (frames, batch)
    at = offset + BATCH_HEADER_SIZE  # first sample
    per_sample = (stride, SAMPLE_WIRE_SIZE)
    # Strided views straight into the received bytes, unaligned where the packing is.
    evens = np.ndarray((*shape, 4), "<u2", buffer, at, (*per_sample, 3))  # codes 0, 2, 4, 6
    odds = np.ndarray((*shape, 4), "<u2", buffer, at + 1, (*per_sample, 3))  # codes 1, 3, 5, 7
    last = np.ndarray(shape, "<u2", buffer, at + 12, per_sample)  # code 8 | status nibble << 12
    enc_motor = np.ndarray((*shape, 6), "<u2", buffer, at + 14, (*per_sample, 2))
    # Batch header fields, broadcast over the samples of their frame by a zero stride.
    t0 = np.ndarray(shape, "<u4", buffer, offset, (stride, 0))
    period = np.ndarray(shape, "<u2", buffer, offset + 4, (stride, 0))
    batch_status = np.ndarray(shape, "<u2", buffer, offset + 6, (stride, 0))

    out = np.empty(shape, dtype=SAMPLE_DTYPE)
    words = out.view("<u2").reshape(frames, batch, _WORDS)
    np.bitwise_and(evens, 0x0FFF, out=words[:, :, 2:10:2])
    np.right_shift(odds, 4, out=words[:, :, 3:11:2])
    np.bitwise_and(last, 0x0FFF, out=words[:, :, 10])
    np.copyto(words[:, :, 11:17], enc_motor)
    status = words[:, :, 17]
    np.right_shift(last, 12, out=status)
    # batch_status bits 0-3 and 12-15 are reserved: ignored on receipt
    np.bitwise_or(status, batch_status & STATUS_BATCH_MASK, out=status)
    # Ticks: first sample's tick + k * period, in wrapping u32 arithmetic.
    ticks = out["ticks"]
    np.multiply(period, _sample_index(batch), out=ticks)
    np.add(ticks, t0, out=ticks)
    out.flags.writeable = False
    return out


_INDEX: dict[int, npt.NDArray[np.uint32]] = {}


def _sample_index(batch: int) -> npt.NDArray[np.uint32]:
    index = _INDEX.get(batch)
    if index is None:
        index = _INDEX[batch] = np.arange(batch, dtype=np.uint32)
        index.flags.writeable = False
    return index


# --- Fixed-size payloads ----------------------------------------------------------------------
_STATUS = struct.Struct("<IIIHhHHBBBBBBIBB")
STATUS_UPTIME_OFFSET = 26  # u32 uptime_ms in the STATUS payload (the decoder's restart check)
_ACK = struct.Struct("<HBBB")
_PARAM_VALUE = struct.Struct("<Hf")  # ParamReport and SetParam
_SETPOINT = struct.Struct("<BBHiii")
_GET_PARAM = struct.Struct("<H")
_HEARTBEAT = struct.Struct("<I")
_DRIFT = struct.Struct("<iii")
_MODE = struct.Struct("<B")
_REFERENCE = struct.Struct("<IiiiiB")
_TILT_ONLY_BIT = 0x01
_GYRO_CALIBRATION = struct.Struct("<9h")

MICRO = 1e6  # setpoint targets: 1 µrad, 1 µrad/s
NANO = 1e9  # drift: 1 nrad/s
Q30 = float(1 << 30)  # attitude reference quaternion components: 2^-30
_ARMED_BIT = 0x01

PAYLOAD_SIZE: dict[MsgType, int] = {
    MsgType.STATUS: _STATUS.size,  # 32
    MsgType.ACK: _ACK.size,  # 5
    MsgType.PARAM_REPORT: _PARAM_VALUE.size,  # 6
    MsgType.SETPOINT: _SETPOINT.size,  # 16
    MsgType.SET_PARAM: _PARAM_VALUE.size,  # 6
    MsgType.GET_PARAM: _GET_PARAM.size,  # 2
    MsgType.HEARTBEAT: _HEARTBEAT.size,  # 4
    MsgType.DRIFT_CORRECTION: _DRIFT.size,  # 12
    MsgType.MODE_COMMAND: _MODE.size,  # 1
    MsgType.ATTITUDE_REFERENCE: _REFERENCE.size,  # 21
    MsgType.GYRO_CALIBRATION: _GYRO_CALIBRATION.size,  # 18
}


# Field names of each fixed payload, in wire order, as docs/protocol.md's tables name them
# (`x[i]` are elements of array x). The test vectors carry these fields (`wire`).
PAYLOAD_FIELDS: dict[MsgType, tuple[struct.Struct, tuple[str, ...]]] = {
    MsgType.STATUS: (_STATUS, (
        "ticks", "faults", "loop_overruns", "supply_mv", "temperature", "sample_rate_hz",
        "heartbeat_age_ms", "mode", "flags", "batch_size", "fw_major", "fw_minor", "fw_patch",
        "uptime_ms", "protocol_revision", "reserved",
    )),
    MsgType.ACK: (_ACK, ("command_seq", "command_type", "result", "reason")),
    MsgType.PARAM_REPORT: (_PARAM_VALUE, ("param", "value")),
    MsgType.SETPOINT: (_SETPOINT, (
        "mode", "lock", "ttl_ms", "target[0]", "target[1]", "target[2]",
    )),
    MsgType.SET_PARAM: (_PARAM_VALUE, ("param", "value")),
    MsgType.GET_PARAM: (_GET_PARAM, ("param",)),
    MsgType.HEARTBEAT: (_HEARTBEAT, ("counter",)),
    MsgType.DRIFT_CORRECTION: (_DRIFT, ("drift[0]", "drift[1]", "drift[2]")),
    MsgType.MODE_COMMAND: (_MODE, ("action",)),
    MsgType.ATTITUDE_REFERENCE: (_REFERENCE, ("ticks", "q[0]", "q[1]", "q[2]", "q[3]", "flags")),
    MsgType.GYRO_CALIBRATION: (
        _GYRO_CALIBRATION, tuple(f"correction[{i}]" for i in range(9))
    ),
}  # fmt: skip


def payload_fields(msg_type: int, payload: bytes) -> dict[str, Any]:
    """A payload's fields by their table names, as the integers (or f32) on the wire.

    Telemetry: t0, period, batch_status and per sample `adc` (the nine codes c0..c8), `s`
    (the status nibble), `encoder` and `motor`. Raises KeyError for a type without a table.
    """
    if msg_type == MsgType.TELEMETRY:
        t0, period, batch_status = BATCH_HEADER.unpack_from(payload)
        rows = []
        for k in range((len(payload) - BATCH_HEADER_SIZE) // SAMPLE_WIRE_SIZE):
            at = BATCH_HEADER_SIZE + k * SAMPLE_WIRE_SIZE
            packed = int.from_bytes(payload[at : at + 14], "little")
            words = struct.unpack_from("<3H3h", payload, at + 14)
            rows.append({
                "adc": [packed >> (12 * i) & 0xFFF for i in range(9)],
                "s": packed >> 108,
                "encoder": list(words[:3]),
                "motor": list(words[3:]),
            })  # fmt: skip
        return {"t0": t0, "period": period, "batch_status": batch_status, "samples": rows}
    layout, names = PAYLOAD_FIELDS[MsgType(msg_type)]
    out: dict[str, Any] = {}
    for name, value in zip(names, layout.unpack(payload), strict=True):
        if name.endswith("]"):
            out.setdefault(name[: name.index("[")], []).append(value)
        else:
            out[name] = value
    return out


def _fixed(value: float, scale: float, what: str) -> int:
    if not math.isfinite(value):
        raise EncodeError(f"{what} must be finite, got {value}")
    out = round(value * scale)
    if not -0x80000000 <= out <= 0x7FFFFFFF:
        raise EncodeError(f"{what} {value} outside the i32 range at scale {scale:g}")
    return out


def _f32(value: float, what: str) -> float:
    if math.isnan(value):
        raise EncodeError(f"{what} must not be NaN")
    return float(value)


def _enum_or_int(enum: type[Any], value: int) -> Any:
    try:
        return enum(value)
    except ValueError:
        return value


def _encode_status(m: Status) -> bytes:
    major, minor, patch = m.firmware_version
    if int(m.faults) & ~FAULT_DEFINED_MASK:
        raise EncodeError("fault bits 11..31 are reserved and must be 0")
    return _STATUS.pack(
        m.ticks,
        int(m.faults),
        m.loop_overruns,
        round(m.supply_v * 1000.0),
        round(m.temperature_c * 100.0),
        m.sample_rate_hz,
        m.heartbeat_age_ms,
        int(m.mode),
        _ARMED_BIT if m.armed else 0,
        m.batch_size,
        major,
        minor,
        patch,
        m.uptime_ms,
        m.protocol_revision,
        0,  # reserved
    )


def _decode_status(p: bytes, seq: int) -> Status:
    (ticks, faults, overruns, supply_mv, temp_cc, rate, hb_age,
     mode, flags, batch, major, minor, patch, uptime, revision, _) = _STATUS.unpack(p)  # fmt: skip
    return Status(
        mode=BoardMode(mode),
        faults=Fault(faults & FAULT_DEFINED_MASK),  # reserved bits ignored
        armed=bool(flags & _ARMED_BIT),
        loop_overruns=overruns,
        supply_v=supply_mv / 1000.0,
        temperature_c=temp_cc / 100.0,
        firmware_version=(major, minor, patch),
        sample_rate_hz=rate,
        batch_size=batch,
        heartbeat_age_ms=hb_age,
        ticks=ticks,
        uptime_ms=uptime,
        protocol_revision=revision,
        seq=seq,
    )


def _encode_ack(m: Ack) -> bytes:
    return _ACK.pack(m.command_seq, int(m.command_type), int(m.result), int(m.reason))


def _decode_ack(p: bytes, seq: int) -> Ack:
    command_seq, command_type, result, reason = _ACK.unpack(p)
    return Ack(
        command_type=_enum_or_int(MsgType, command_type),
        command_seq=command_seq,
        result=AckResult(result),
        reason=_enum_or_int(NackReason, reason),
        seq=seq,
    )


def _encode_param_report(m: ParamReport) -> bytes:
    return _PARAM_VALUE.pack(int(m.param), _f32(m.value, "parameter value"))


def _decode_param_report(p: bytes, seq: int) -> ParamReport:
    param, value = _PARAM_VALUE.unpack(p)
    return ParamReport(param=_enum_or_int(Param, param), value=value, seq=seq)


def _encode_setpoint(m: Setpoint) -> bytes:
    locks = sum(1 << i for i, axis in enumerate(m.axes) if axis.lock)
    targets = (_fixed(a.target, MICRO, "setpoint target") for a in m.axes)
    return _SETPOINT.pack(int(SetpointMode(m.mode)), locks, m.ttl_ms, *targets)


def _decode_setpoint(p: bytes, seq: int) -> Setpoint:
    mode, locks, ttl_ms, *targets = _SETPOINT.unpack(p)
    if locks & ~0x07:
        raise ValueError("undefined lock bits")
    roll, pitch, azimuth = (
        AxisSetpoint(target / MICRO, bool(locks >> i & 1)) for i, target in enumerate(targets)
    )
    return Setpoint(SetpointMode(mode), (roll, pitch, azimuth), ttl_ms, seq)


def _encode_set_param(m: SetParam) -> bytes:
    return _PARAM_VALUE.pack(int(m.param), _f32(m.value, "parameter value"))


def _decode_set_param(p: bytes, seq: int) -> SetParam:
    param, value = _PARAM_VALUE.unpack(p)
    return SetParam(param=_enum_or_int(Param, param), value=value, seq=seq)


def _encode_get_param(m: GetParam) -> bytes:
    return _GET_PARAM.pack(int(m.param))


def _decode_get_param(p: bytes, seq: int) -> GetParam:
    (param,) = _GET_PARAM.unpack(p)
    return GetParam(param=_enum_or_int(Param, param), seq=seq)


def _encode_heartbeat(m: Heartbeat) -> bytes:
    return _HEARTBEAT.pack(m.counter)


def _decode_heartbeat(p: bytes, seq: int) -> Heartbeat:
    (counter,) = _HEARTBEAT.unpack(p)
    return Heartbeat(counter=counter, seq=seq)


def _encode_drift(m: DriftCorrection) -> bytes:
    if len(m.drift) != 3:
        raise EncodeError("drift needs 3 components (x, y, z)")
    return _DRIFT.pack(*(_fixed(d, NANO, "drift") for d in m.drift))


def _decode_drift(p: bytes, seq: int) -> DriftCorrection:
    x, y, z = _DRIFT.unpack(p)
    return DriftCorrection(drift=(x / NANO, y / NANO, z / NANO), seq=seq)


def _encode_mode(m: ModeCommand) -> bytes:
    return _MODE.pack(int(ModeAction(m.action)))


def _decode_mode(p: bytes, seq: int) -> ModeCommand:
    (action,) = _MODE.unpack(p)
    return ModeCommand(action=ModeAction(action), seq=seq)


def _encode_reference(m: AttitudeReference) -> bytes:
    if len(m.q) != 4:
        raise EncodeError("the attitude reference needs a quaternion of 4 components")
    if not 0 <= m.ticks <= 0xFFFFFFFF:
        raise EncodeError(f"ticks {m.ticks} outside u32")
    components = (_fixed(c, Q30, "quaternion component") for c in m.q)
    return _REFERENCE.pack(m.ticks, *components, _TILT_ONLY_BIT if m.tilt_only else 0)


def _decode_reference(p: bytes, seq: int) -> AttitudeReference:
    ticks, w, x, y, z, flags = _REFERENCE.unpack(p)
    if flags & ~_TILT_ONLY_BIT:
        raise ValueError("undefined attitude reference flags")
    q = (w / Q30, x / Q30, y / Q30, z / Q30)
    return AttitudeReference(ticks=ticks, q=q, tilt_only=bool(flags & _TILT_ONLY_BIT), seq=seq)


def _encode_gyro_calibration(m: GyroCalibration) -> bytes:
    if len(m.correction) != 9:
        raise EncodeError("the gyro calibration needs 9 elements (δM row-major)")
    values = [_fixed(c, MICRO, "gyro correction") for c in m.correction]
    if any(not -0x8000 <= v <= 0x7FFF for v in values):
        raise EncodeError("a gyro correction element is outside the i16 range (±0.032767)")
    return _GYRO_CALIBRATION.pack(*values)


def _decode_gyro_calibration(p: bytes, seq: int) -> GyroCalibration:
    values = tuple(c / MICRO for c in _GYRO_CALIBRATION.unpack(p))
    return GyroCalibration(correction=values, seq=seq)  # type: ignore[arg-type]


_ENCODERS: dict[type, tuple[MsgType, Callable[[Any], bytes]]] = {
    Telemetry: (MsgType.TELEMETRY, _encode_telemetry),
    Status: (MsgType.STATUS, _encode_status),
    Ack: (MsgType.ACK, _encode_ack),
    ParamReport: (MsgType.PARAM_REPORT, _encode_param_report),
    Setpoint: (MsgType.SETPOINT, _encode_setpoint),
    SetParam: (MsgType.SET_PARAM, _encode_set_param),
    GetParam: (MsgType.GET_PARAM, _encode_get_param),
    Heartbeat: (MsgType.HEARTBEAT, _encode_heartbeat),
    DriftCorrection: (MsgType.DRIFT_CORRECTION, _encode_drift),
    ModeCommand: (MsgType.MODE_COMMAND, _encode_mode),
    AttitudeReference: (MsgType.ATTITUDE_REFERENCE, _encode_reference),
    GyroCalibration: (MsgType.GYRO_CALIBRATION, _encode_gyro_calibration),
}

# Decoders of the fixed-size payloads, by type byte (telemetry is decoded in bulk).
PAYLOAD_DECODERS: dict[int, Callable[[bytes, int], Message]] = {
    MsgType.STATUS: _decode_status,
    MsgType.ACK: _decode_ack,
    MsgType.PARAM_REPORT: _decode_param_report,
    MsgType.SETPOINT: _decode_setpoint,
    MsgType.SET_PARAM: _decode_set_param,
    MsgType.GET_PARAM: _decode_get_param,
    MsgType.HEARTBEAT: _decode_heartbeat,
    MsgType.DRIFT_CORRECTION: _decode_drift,
    MsgType.MODE_COMMAND: _decode_mode,
    MsgType.ATTITUDE_REFERENCE: _decode_reference,
    MsgType.GYRO_CALIBRATION: _decode_gyro_calibration,
}


def message_type(msg: Message) -> MsgType:
    """The frame type byte for a message object."""
    try:
        return _ENCODERS[type(msg)][0]
    except KeyError:
        raise EncodeError(f"{type(msg).__name__} is not an encodable message") from None


def encode_payload(msg: Message) -> tuple[MsgType, bytes]:
    """Message -> (type, payload bytes). Raises EncodeError if it cannot be represented."""
    try:
        msg_type, encode = _ENCODERS[type(msg)]
    except KeyError:
        raise EncodeError(f"{type(msg).__name__} is not an encodable message") from None
    try:
        return msg_type, encode(msg)
    except (struct.error, ValueError, TypeError, OverflowError) as exc:
        if isinstance(exc, EncodeError):
            raise
        raise EncodeError(f"cannot encode {type(msg).__name__}: {exc}") from exc


def decode_payload(msg_type: int, payload: bytes, seq: int) -> Message:
    """One non-telemetry payload -> message. Raises ValueError/KeyError on bad input; the
    decoder catches those. For telemetry use `unpack_telemetry`."""
    if msg_type == MsgType.TELEMETRY:
        size = len(payload) - BATCH_HEADER_SIZE
        if size <= 0 or size % SAMPLE_WIRE_SIZE:
            raise ValueError("telemetry payload length is not a whole number of samples")
        batch = size // SAMPLE_WIRE_SIZE
        return Telemetry(unpack_telemetry(payload, 1, batch)[0], seq)
    if len(payload) != PAYLOAD_SIZE[MsgType(msg_type)]:
        raise ValueError("payload length wrong for the type")
    return PAYLOAD_DECODERS[msg_type](payload, seq)
