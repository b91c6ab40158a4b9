"""The C reference (protocol/c/) built with gcc, against every vector and against our decoder.

The library is compiled here into a temporary folder with the octets held one per uint16_t
(`-DSP_OCTET_UINT16`, the C28x representation), warnings as errors. Every vector is encoded
from its `wire` fields and must give `frame_hex`, and decoded from `frame_hex` back to them;
every stream vector gives its messages and counters fed whole and one octet at a time. Then
random and corrupted streams (hypothesis) must give the same messages and the same §5.1
counters from the C decoder as from `protocol.Decoder`, for the host and the board side.
"""

from __future__ import annotations

import random
import struct
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from protocol_helpers import build_garbage, build_message, chunked, garbage_specs, message_specs
from test_protocol_properties import damage

from protocol import Decoder, Encoder, Message, MsgType, Rejected, Telemetry, testvectors
from protocol.c import build
from protocol.wire import CRC_SIZE, HEADER_SIZE, payload_fields

CASES = [(name, case) for name in testvectors.names() for case in testvectors.load(name)["cases"]]
IDS = [f"{name}:{case['name']}" for name, case in CASES]
STREAMS = testvectors.load("streams")["cases"]


@pytest.fixture(scope="module")
def c_ref(tmp_path_factory: pytest.TempPathFactory) -> build.CReference:
    folder = tmp_path_factory.mktemp("c-reference")
    return build.CReference(build.compile_library(folder, octet16=True), octet16=True)


def test_the_8_bit_build_compiles_and_agrees(tmp_path: Path, c_ref: build.CReference) -> None:
    eight = build.CReference(build.compile_library(tmp_path, octet16=False), octet16=False)
    for case in STREAMS:
        data = bytes.fromhex(case["stream_hex"])
        assert eight.decode(data) == c_ref.decode(data)


def _f32_bits(value: float) -> int:
    return int(struct.unpack("<I", struct.pack("<f", value))[0])


def _flat(wire: dict[str, Any], msg_type: int) -> list[int]:
    """Wire fields in table order as integers (f32 as its bits), as sp_test_encode takes."""
    if msg_type == MsgType.TELEMETRY:
        out = [wire["t0"], wire["period"], wire["batch_status"]]
        for row in wire["samples"]:
            out += [*row["adc"], row["s"], *row["encoder"], *row["motor"]]
        return out
    out = []
    for name, value in wire.items():
        if name == "value":
            out.append(_f32_bits(value))
        elif isinstance(value, list):
            out += value
        else:
            out.append(value)
    return out


def _nan_safe(line: str) -> str:
    """A PARAM_REPORT/SET_PARAM value that is a NaN compares as "nan" (its payload may be
    quieted by the round trip through a Python float)."""
    parts = line.split()
    if parts[0] == "M" and int(parts[1]) in (MsgType.PARAM_REPORT, MsgType.SET_PARAM):
        bits = int(parts[4])
        if bits >> 23 & 0xFF == 0xFF and bits & 0x7FFFFF:
            parts[4] = "nan"
    return " ".join(parts)


def python_line(msg: Message) -> str:
    """The line sp_host_test.c writes for a message, from our decoder's message."""
    if isinstance(msg, Rejected):
        return f"R {msg.msg_type} {msg.seq} {int(msg.reason)}"
    if isinstance(msg, Telemetry):
        rows = "".join(
            " " + " ".join(map(str, [int(s["ticks"]), *s["gyro"], *s["acc"], *s["encoder"],
                                     *s["motor"], int(s["status"])])) + ";"
            for s in msg.samples
        )  # fmt: skip
        return f"M 1 {msg.seq}{rows}"
    frame = Encoder(msg.seq).encode(msg) if not _has_nan(msg) else _nan_frame(msg)
    fields = payload_fields(frame[3], frame[HEADER_SIZE:-CRC_SIZE])
    values = " ".join(map(str, _flat(fields, frame[3])))
    return _nan_safe(f"M {frame[3]} {msg.seq} {values}")


def _has_nan(msg: Message) -> bool:
    value = getattr(msg, "value", 0.0)
    return isinstance(value, float) and value != value


def _nan_frame(msg: Message) -> bytes:
    """A frame for a ParamReport/SetParam holding NaN (our encoder refuses NaN)."""
    msg_type = MsgType.PARAM_REPORT if type(msg).__name__ == "ParamReport" else MsgType.SET_PARAM
    payload = struct.pack("<Hf", int(msg.param), float("nan"))  # type: ignore[union-attr]
    return bytes([0xA5, 0x5A, 1, msg_type]) + struct.pack("<HH", msg.seq, 6) + payload + b"\0\0"


@pytest.mark.parametrize(("name", "case"), CASES, ids=IDS)
def test_c_encodes_every_vector_from_its_wire_fields(
    c_ref: build.CReference, name: str, case: dict[str, Any]
) -> None:
    msg_type = testvectors.load(name)["type"]
    assert (
        c_ref.encode(msg_type, case["seq"], _flat(case["wire"], msg_type)).hex()
        == (case["frame_hex"])
    )


@pytest.mark.parametrize(("name", "case"), CASES, ids=IDS)
def test_c_decodes_every_vector_to_its_wire_fields(
    c_ref: build.CReference, name: str, case: dict[str, Any]
) -> None:
    data = bytes.fromhex(case["frame_hex"])
    lines, counters = c_ref.decode(data)
    msg_type = testvectors.load(name)["type"]
    if msg_type == MsgType.TELEMETRY:
        expected = python_line(testvectors.message_from_fields("Telemetry", case["fields"],
                                                               case["seq"]))  # fmt: skip
    else:
        values = " ".join(map(str, _flat(case["wire"], msg_type)))
        expected = _nan_safe(f"M {msg_type} {case['seq']} {values}")
    assert lines == [expected]
    assert counters["frames_ok"] == 1 and counters["bytes_skipped"] == 0


@pytest.mark.parametrize("chunk", [0, 1], ids=["whole", "octet-by-octet"])
@pytest.mark.parametrize("case", STREAMS, ids=[c["name"] for c in STREAMS])
def test_c_decodes_every_stream_vector(
    c_ref: build.CReference, case: dict[str, Any], chunk: int
) -> None:
    data = bytes.fromhex(case["stream_hex"])
    lines, counters = c_ref.decode(data, chunk)
    assert [(int(line.split()[1]), int(line.split()[2])) for line in lines] == [
        (testvectors.load(testvectors.names()[0])["type"] if m["message"] == "Telemetry"
         else _type_of(m["message"]), m["seq"])
        for m in case["messages"]
    ]  # fmt: skip
    assert {k: counters[k] for k in case["stats"]} == case["stats"]
    assert counters["bytes_received"] == len(data)


def _type_of(message: str) -> int:
    return int(MsgType[{"Heartbeat": "HEARTBEAT", "Status": "STATUS"}[message]])


def both(c_ref: build.CReference, data: bytes, cuts: list[int], receiver: str) -> None:
    """Our decoder and the C one on the same bytes: same messages, same counters."""
    board = receiver == "board"
    decoder = Decoder(receiver=receiver, report_rejected=board, max_payload=32 if board else 1024)
    messages: list[Message] = []
    for chunk in chunked(data, cuts):
        messages += decoder.feed(chunk)
    messages += decoder.flush()
    lines, counters = c_ref.decode(
        data, random.Random(len(data)).choice([0, 1, 7, 300]), receiver=receiver,
        report_rejected=board, max_payload=32 if board else 1024,
    )  # fmt: skip
    assert [_nan_safe(line) for line in lines] == [python_line(m) for m in messages]
    assert counters == decoder.stats.as_dict()


def _stream(specs: list[tuple[int, int]], damages: list[int], gaps: list[tuple[int, int]],
            seqs: list[int]) -> bytes:  # fmt: skip
    out = bytearray()
    for i, (kind, seed) in enumerate(specs):
        out += build_garbage(*gaps[i])
        frame = Encoder(seqs[i]).encode(build_message(kind, seed))
        out += damage(frame, damages[i])
    return bytes(out)


SEQ_STEPS = st.lists(
    st.one_of(st.just(1), st.integers(-40, 40), st.integers(0, 0xFFFF)), min_size=10, max_size=10
)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    specs=st.lists(message_specs, min_size=1, max_size=10),
    damages=st.lists(st.integers(0, 2**32 - 1), min_size=10, max_size=10),
    gaps=st.lists(garbage_specs, min_size=10, max_size=10),
    steps=SEQ_STEPS,
    cuts=st.lists(st.integers(0, 3000), max_size=8),
    receiver=st.sampled_from(["any", "host", "board"]),
)
def test_c_and_python_agree_on_corrupted_streams(
    c_ref: build.CReference,
    specs: list[tuple[int, int]],
    damages: list[int],
    gaps: list[tuple[int, int]],
    steps: list[int],
    cuts: list[int],
    receiver: str,
) -> None:
    seqs, seq = [], 0
    for step in steps:
        seq = (seq + step) % 65536
        seqs.append(seq)
    both(c_ref, _stream(specs, damages, gaps, seqs), cuts, receiver)


@settings(max_examples=200, deadline=None)
@given(data=st.binary(max_size=600), cuts=st.lists(st.integers(0, 600), max_size=6))
def test_c_and_python_agree_on_random_bytes(
    c_ref: build.CReference, data: bytes, cuts: list[int]
) -> None:
    both(c_ref, b"\xa5\x5a" + data if data[:1] == b"\x01" else data, cuts, "any")
