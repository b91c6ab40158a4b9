"""Test vectors: canonical frames for every message type, shared with the board's firmware.

`protocol/vectors/<name>.json` hold, per message type, cases of (seq, fields, frame_hex), and
`streams.json` holds corrupted byte streams with what a decoder must make of them (docs/protocol.md
§14). This module defines the cases, converts between messages and JSON-ready fields, loads the
files from the installed package, and regenerates them:

    python -m protocol.testvectors --write    # after a deliberate change of the spec
    python -m protocol.testvectors --check    # exit 1 if the files differ from the code
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import math
import sys
from collections.abc import Callable, Iterator, Mapping
from enum import IntEnum
from importlib import resources
from importlib.resources.abc import Traversable
from pathlib import Path
from typing import Any

import numpy as np

from protocol.framing import Decoder, encode_frame
from protocol.messages import (
    SAMPLE_DTYPE,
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
    SampleStatus,
    SetParam,
    Setpoint,
    SetpointMode,
    Status,
    Telemetry,
    make_samples,
)
from protocol.params import Param
from protocol.wire import CRC_SIZE, HEADER_SIZE, crc16, message_type, payload_fields

__all__ = [
    "MESSAGE_CLASSES",
    "build_vectors",
    "load",
    "message_from_fields",
    "message_to_fields",
    "names",
    "vectors_dir",
]

MESSAGE_CLASSES: dict[str, type] = {
    cls.__name__: cls
    for cls in (
        Telemetry, Status, Ack, ParamReport, Setpoint, SetParam, GetParam, Heartbeat,
        DriftCorrection, ModeCommand, AttitudeReference, GyroCalibration,
    )
}  # fmt: skip

_FILE_NAMES: dict[type, str] = {
    Telemetry: "telemetry",
    Status: "status",
    Ack: "ack",
    ParamReport: "param_report",
    Setpoint: "setpoint",
    SetParam: "set_param",
    GetParam: "get_param",
    Heartbeat: "heartbeat",
    DriftCorrection: "drift_correction",
    ModeCommand: "mode_command",
    AttitudeReference: "attitude_reference",
    GyroCalibration: "gyro_calibration",
}


def vectors_dir() -> Traversable:
    """The vectors folder inside the installed `protocol` package."""
    return resources.files("protocol") / "vectors"


def names() -> list[str]:
    """Names of the per-message vector files (without .json), in message-type order."""
    return list(_FILE_NAMES.values())


def load(name: str) -> dict[str, Any]:
    """Parsed contents of `vectors/<name>.json`."""
    return json.loads((vectors_dir() / f"{name}.json").read_text(encoding="utf-8"))


# --- messages <-> JSON fields -----------------------------------------------------------------


def _plain(value: Any) -> Any:
    if isinstance(value, IntEnum | Fault):
        return int(value)
    if isinstance(value, AxisSetpoint):
        return {"target": value.target, "lock": value.lock}
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    return value


def _samples_to_fields(samples: np.ndarray) -> list[dict[str, Any]]:
    return [
        {
            "ticks": int(s["ticks"]),
            "gyro": [int(v) for v in s["gyro"]],
            "acc": [int(v) for v in s["acc"]],
            "encoder": [int(v) for v in s["encoder"]],
            "motor": [int(v) for v in s["motor"]],
            "status": int(s["status"]),
        }
        for s in samples
    ]


def _samples_from_fields(rows: list[Mapping[str, Any]]) -> np.ndarray:
    samples = make_samples(len(rows))
    for i, row in enumerate(rows):
        for name in SAMPLE_DTYPE.names or ():
            samples[name][i] = row[name]
    return samples


def message_to_fields(msg: Message) -> dict[str, Any]:
    """Message -> JSON-ready fields (enums as numbers, SI floats as decoded), without seq."""
    if isinstance(msg, Telemetry):
        return {"samples": _samples_to_fields(msg.samples)}
    return {
        f.name: _plain(getattr(msg, f.name)) for f in dataclasses.fields(msg) if f.name != "seq"
    }


def _enum_or_int(enum: type[IntEnum]) -> Callable[[int], Any]:
    def convert(value: int) -> Any:
        try:
            return enum(value)
        except ValueError:
            return value

    return convert


_CONVERTERS: dict[type, dict[str, Callable[[Any], Any]]] = {
    Status: {"mode": BoardMode, "faults": Fault, "armed": bool, "firmware_version": tuple},
    Ack: {
        "command_type": _enum_or_int(MsgType),
        "result": AckResult,
        "reason": _enum_or_int(NackReason),
    },
    ParamReport: {"param": _enum_or_int(Param)},
    SetParam: {"param": _enum_or_int(Param)},
    GetParam: {"param": _enum_or_int(Param)},
    Setpoint: {
        "mode": SetpointMode,
        "axes": lambda axes: tuple(AxisSetpoint(a["target"], a["lock"]) for a in axes),
    },
    DriftCorrection: {"drift": tuple},
    ModeCommand: {"action": ModeAction},
    AttitudeReference: {"q": tuple},
    GyroCalibration: {"correction": tuple},
}


def message_from_fields(message: str, fields: Mapping[str, Any], seq: int = 0) -> Message:
    """Inverse of message_to_fields: `message` is the class name, e.g. "Setpoint"."""
    cls = MESSAGE_CLASSES[message]
    if cls is Telemetry:
        return Telemetry(_samples_from_fields(fields["samples"]), seq)
    converters = _CONVERTERS.get(cls, {})
    kwargs = {k: converters.get(k, lambda v: v)(v) for k, v in fields.items()}
    return cls(**kwargs, seq=seq)  # type: ignore[no-any-return]


# --- the cases ----------------------------------------------------------------------------------


def _telemetry_level() -> Telemetry:
    """10 samples at 5 kHz, level and at rest, gimbals near zero, ANGLE mode, armed."""
    n = 10
    samples = make_samples(n)
    samples["ticks"] = 1_000_000 + 200 * np.arange(n)
    samples["gyro"] = [2047, 2048, 2049] + np.arange(n)[:, None] % 3 - 1
    samples["acc"] = [2048, 2047, 2047, 2048, 2084, 2083]
    samples["encoder"] = [[65535 - k, k, 16384] for k in range(n)]
    samples["motor"] = [[-120 + 10 * k, 45, -7] for k in range(n)]
    batch = (int(BoardMode.ANGLE) << 4) | SampleStatus.ARMED
    samples["status"] = batch
    samples["status"][7] = batch | SampleStatus.LOOP_OVERRUN
    return Telemetry(samples)


def _telemetry_edges() -> Telemetry:
    """Ticks wrapping inside the batch, codes at both rails, extreme motor commands; the
    per-sample status bits 0-2 are what §7.1 defines for these codes."""
    n = 4
    samples = make_samples(n)
    samples["ticks"] = [(0xFFFFFF00 + 200 * k) & 0xFFFFFFFF for k in range(n)]
    samples["gyro"] = [[0, 4095, 0x0ABC], [4095, 0, 0x0123], [1, 4094, 2048], [0xFFF, 0xFFF, 0xFFF]]
    samples["acc"] = [[k * 500, 4095 - k * 500, 0, 4095, 0x0555, 0x0AAA] for k in range(n)]
    samples["encoder"] = [[0, 65535, 0xA55A], [1, 0x5AA5, 32768], [65535, 0, 0], [2, 3, 4]]
    samples["motor"] = [[32767, -32767, 0], [-32767, 1, -1], [0, 0, 0], [100, -100, 32767]]
    batch = (int(BoardMode.RATE) << 4) | SampleStatus.ARMED | SampleStatus.FAULT
    sat = SampleStatus.GYRO_SAT | SampleStatus.ACC_SAT | SampleStatus.TORQUE_SAT
    samples["status"] = [batch | sat, batch | sat, batch | SampleStatus.ACC_SAT, batch | sat]
    return Telemetry(samples)


def _cases() -> Iterator[tuple[str, int, Message]]:
    yield "batch of 10 at 5 kHz, level, at rest", 0, _telemetry_level()
    yield "ticks wrap inside the batch, codes at the rails", 65535, _telemetry_edges()
    yield "armed, ANGLE, no faults", 42, Status(
        mode=BoardMode.ANGLE,
        faults=Fault.NONE,
        armed=True,
        loop_overruns=3,
        supply_v=24.012,
        temperature_c=41.25,
        firmware_version=(1, 2, 3),
        sample_rate_hz=5000,
        batch_size=10,
        heartbeat_age_ms=87,
        ticks=123_456_789,
        uptime_ms=123_456,
    )
    yield "heartbeat lost: NEUTRAL", 43, Status(
        mode=BoardMode.NEUTRAL,
        faults=Fault.HEARTBEAT_LOST | Fault.SETPOINT_EXPIRED,
        armed=True,
        loop_overruns=0,
        supply_v=23.5,
        temperature_c=-5.5,
        firmware_version=(1, 2, 3),
        sample_rate_hz=5000,
        batch_size=10,
        heartbeat_age_ms=0xFFFF,
        ticks=0xFFFFFFFF,
        uptime_ms=4_294_967,
    )
    yield "emergency stop, up for more than 49.7 days", 44, Status(
        mode=BoardMode.ESTOP,
        faults=Fault.ESTOP,
        armed=False,
        loop_overruns=17,
        supply_v=24.1,
        temperature_c=38.0,
        firmware_version=(1, 2, 3),
        sample_rate_hz=5000,
        batch_size=10,
        heartbeat_age_ms=95,
        ticks=0x12345678,
        uptime_ms=0xFFFFFFFF,
    )
    yield "ACK of a heartbeat", 100, Ack(MsgType.HEARTBEAT, 7)
    yield "NACK of a setpoint, out of range", 101, Ack(
        MsgType.SETPOINT, 8, AckResult.NACK, NackReason.OUT_OF_RANGE
    )
    yield "NACK of an unknown type", 102, Ack(0x99, 9, AckResult.NACK, NackReason.UNKNOWN_TYPE)
    yield "pitch rate-loop gain", 200, ParamReport(Param.RATE_KP_PITCH, 0.75)
    yield "sample rate", 201, ParamReport(Param.SAMPLE_RATE_HZ, 5000.0)
    yield "ANGLE, roll and pitch locked, azimuth follows", 1, Setpoint(
        SetpointMode.ANGLE,
        (AxisSetpoint(0.1, True), AxisSetpoint(-0.25, True), AxisSetpoint(3.141593, False)),
        ttl_ms=250,
    )
    yield "RATE, azimuth scan at 0.5 rad/s", 2, Setpoint(
        SetpointMode.RATE,
        (AxisSetpoint(0.0, True), AxisSetpoint(0.0, True), AxisSetpoint(0.5, True)),
    )
    yield "NEUTRAL", 3, Setpoint(SetpointMode.NEUTRAL)
    yield "batch size 20", 4, SetParam(Param.BATCH_SIZE, 20.0)
    yield "azimuth torque limit", 5, SetParam(Param.TORQUE_LIMIT_AZIMUTH, 1.5)
    yield "all parameters", 6, GetParam(Param.ALL)
    yield "one parameter", 7, GetParam(Param.HEARTBEAT_TIMEOUT_MS)
    yield "counter 0x12345678", 8, Heartbeat(0x12345678)
    yield "drift estimate", 9, DriftCorrection((1.5e-05, -2.5e-06, 7.2921e-05))
    yield "arm", 10, ModeCommand(ModeAction.ARM)
    yield "emergency stop", 11, ModeCommand(ModeAction.EMERGENCY_STOP)
    # components on the 2^-30 grid, so that the fields are exactly what decoding gives
    yield "level, azimuth 30 degrees", 12, AttitudeReference(
        0x0001E848, _q30((math.cos(math.radians(15.0)), 0.0, 0.0, math.sin(math.radians(15.0))))
    )
    yield "roll 10, pitch -20, azimuth 135 degrees, tilt only, tick near the u32 wrap", 13, (
        AttitudeReference(
            0xFFFFFF38,
            _q30((0.38941790405737065, -0.12697316175171494, -0.14549751542762218,
                  0.9005897985202398)),
            tilt_only=True,
        )
    )


    # δM row-major in ppm steps (what decoding gives): scale errors on the diagonal,
    # misalignments off it, one element at each end of the i16 range
    yield "a unit's scale and misalignment", 14, GyroCalibration(
        (-0.0032, -0.00266, -0.0011, -0.0003, 0.00196, 0.00103, 0.00102, -0.00054, -0.00197)
    )
    yield "nominal again (all zeros), then the range's ends", 15, GyroCalibration(
        (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.03, -0.03)
    )


def _q30(q: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
    w, x, y, z = (round(c * (1 << 30)) / (1 << 30) for c in q)
    return (w, x, y, z)


def _stream_cases() -> Iterator[tuple[str, list[bytes | str | Message]]]:
    """Streams: raw byte strings and messages (encoded with consecutive seqs); a string names
    the damage done to the next message's frame."""
    hb = [Heartbeat(i) for i in range(4)]
    yield "garbage before, between and after frames", [
        b"\x00\xff\xa5\x13\x5a\xa5", hb[0], b"\xa5\xa5\x5a", hb[1], b"\x01\x02", hb[2], b"\xa5"
    ]
    yield "false start with a plausible length in front of a frame", [
        b"\xa5\x5a\x01\x84\x00\x00\x28\x00", hb[0], hb[1], b"\x00" * 40, hb[2]
    ]
    yield "length 65535", [b"\xa5\x5a\x01\x01\x00\x00\xff\xff", hb[0], hb[1]]
    yield "truncated frame, then complete ones", [hb[0], "truncate", hb[1], hb[2], hb[3]]
    yield "flipped bit in a payload", [hb[0], "flip", hb[1], hb[2]]
    yield "unknown type with a good CRC", [hb[0], "unknown", hb[1], hb[2]]
    yield "two frames glued, then a telemetry frame", [hb[0], hb[1], _telemetry_level()]
    yield "a frame that lost its last byte, 0xA5", [
        bytes.fromhex("a55a0184000004000000000080ab a55a0184010004004600000056"),
        bytes.fromhex("a55a018402000400020000004ec9 a55a0184030004000300000029f8"),
    ]
    yield "reordered, duplicated and lost frames", [
        b"".join(encode_frame(Heartbeat(0), seq) for seq in (0, 2, 1, 3, 3, 5, 4, 6, 9))
    ]
    yield "a sender restart announced by its STATUS", [
        encode_frame(_status(60_000), 40_000),
        encode_frame(Heartbeat(0), 40_001),
        encode_frame(_status(2), 0),
        encode_frame(Heartbeat(0), 1),
    ]
    yield "a sequence that jumps far back (a restart whose STATUS was lost)", [
        b"".join(encode_frame(Heartbeat(0), seq) for seq in (30_000, 30_001, 1, 2))
    ]


def _status(uptime_ms: int) -> Status:
    return Status(
        mode=BoardMode.DISARMED,
        faults=Fault.NONE,
        armed=False,
        loop_overruns=0,
        supply_v=24.0,
        temperature_c=30.0,
        firmware_version=(1, 2, 3),
        sample_rate_hz=5000,
        batch_size=10,
        ticks=uptime_ms * 1000 & 0xFFFFFFFF,
        uptime_ms=uptime_ms,
    )


def _build_stream(items: list[Any]) -> bytes:
    out = bytearray()
    seq = 0
    mode = None
    for item in items:
        if isinstance(item, str):
            mode = item
            continue
        if isinstance(item, bytes):
            out += item
            continue
        frame = bytearray(encode_frame(item, seq))
        if mode == "truncate":
            frame = frame[: len(frame) // 2]
        elif mode == "flip":
            frame[-3] ^= 0x10  # last payload byte
        elif mode == "unknown":
            frame[3] = 0x7E  # a type nobody defines, with the CRC made good again
            frame[-2:] = crc16(bytes(frame[2:-2])).to_bytes(2, "little")
        mode = None
        out += frame
        seq += 1
    return bytes(out)


def build_vectors() -> dict[str, dict[str, Any]]:
    """The full contents of every vector file, keyed by file name (without .json)."""
    files: dict[str, dict[str, Any]] = {}
    for case_name, seq, msg in _cases():
        name = _FILE_NAMES[type(msg)]
        entry = files.setdefault(
            name,
            {"message": type(msg).__name__, "type": int(message_type(msg)), "cases": []},
        )
        frame = encode_frame(msg, seq)
        case: dict[str, Any] = {"name": case_name, "seq": seq}
        with contextlib.suppress(KeyError):  # a type whose table PAYLOAD_FIELDS lacks
            case["wire"] = payload_fields(frame[3], frame[HEADER_SIZE:-CRC_SIZE])
        case["fields"] = message_to_fields(msg)
        case["frame_hex"] = frame.hex()
        entry["cases"].append(case)
    streams = []
    for case_name, items in _stream_cases():
        data = _build_stream(items)
        decoder = Decoder()
        messages = decoder.feed(data) + decoder.flush()
        streams.append(
            {
                "name": case_name,
                "stream_hex": data.hex(),
                "messages": [
                    {"message": type(m).__name__, "seq": m.seq} for m in messages
                ],
                "stats": {
                    k: v for k, v in decoder.stats.as_dict().items() if k != "bytes_received"
                },
            }
        )
    files["streams"] = {
        "description": "Byte streams a decoder must turn into exactly these messages and "
        "counters, whether fed whole or one byte at a time (followed by an end-of-stream flush).",
        "cases": streams,
    }
    return files


def _dump(content: Any, indent: str = "") -> str:
    """JSON where every object or list that fits in 96 characters stays on one line."""
    flat = json.dumps(content)
    if len(flat) + len(indent) <= 96 or not isinstance(content, dict | list) or not content:
        return flat
    inner = indent + "  "
    if isinstance(content, dict):
        items = [f"{inner}{json.dumps(k)}: {_dump(v, inner)}" for k, v in content.items()]
        return "{\n" + ",\n".join(items) + "\n" + indent + "}"
    items = [inner + _dump(v, inner) for v in content]
    return "[\n" + ",\n".join(items) + "\n" + indent + "]"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m protocol.testvectors", description=__doc__)
    group = parser.add_mutually_exclusive_group(required=True)
    group.add_argument("--write", action="store_true", help="rewrite the vector files")
    group.add_argument("--check", action="store_true", help="compare the files with the code")
    args = parser.parse_args(argv)
    folder = Path(str(vectors_dir()))
    stale = []
    for name, content in build_vectors().items():
        path = folder / f"{name}.json"
        if args.write:
            path.write_text(_dump(content) + "\n", encoding="utf-8")
        elif not path.exists() or path.read_text(encoding="utf-8") != _dump(content) + "\n":
            stale.append(path.name)
    if stale:
        print("stale vector files: " + ", ".join(stale), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
