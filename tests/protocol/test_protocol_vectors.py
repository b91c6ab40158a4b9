"""The JSON test vectors, checked in both directions, against independent reference code.

The reference CRC and ADC packing here are written from docs/protocol.md, bit by bit, not
from the package, so a change of the wire format in the package cannot pass unnoticed.
"""

from __future__ import annotations

import pytest

from protocol import CRC_CHECK_VALUE, Decoder, Telemetry, crc16, encode_frame
from protocol import testvectors as tv

CASES = [
    pytest.param(name, case, id=f"{name}:{case['name']}")
    for name in tv.names()
    for case in tv.load(name)["cases"]
]
STREAMS = [pytest.param(c, id=c["name"]) for c in tv.load("streams")["cases"]]


def reference_crc(data: bytes) -> int:
    """CRC-16/CCITT-FALSE, bitwise, from the parameter table of the spec."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else crc << 1
            crc &= 0xFFFF
    return crc


def test_crc_check_value() -> None:
    assert crc16(b"123456789") == CRC_CHECK_VALUE == 0x29B1
    assert reference_crc(b"123456789") == 0x29B1


def test_every_message_type_has_a_vector_file() -> None:
    types = {tv.load(name)["type"] for name in tv.names()}
    assert len(types) == len(tv.MESSAGE_CLASSES) == 12


@pytest.mark.parametrize(("name", "case"), CASES)
def test_fields_encode_to_the_frame(name: str, case: dict) -> None:
    message = tv.message_from_fields(tv.load(name)["message"], case["fields"])
    assert encode_frame(message, case["seq"]).hex() == case["frame_hex"]


@pytest.mark.parametrize(("name", "case"), CASES)
def test_frame_decodes_to_the_fields(name: str, case: dict) -> None:
    decoder = Decoder()
    messages = decoder.feed(bytes.fromhex(case["frame_hex"]))
    assert len(messages) == 1
    assert type(messages[0]).__name__ == tv.load(name)["message"]
    assert messages[0].seq == case["seq"]
    assert tv.message_to_fields(messages[0]) == case["fields"]
    assert decoder.stats.frames_ok == 1 and decoder.stats.bytes_skipped == 0


@pytest.mark.parametrize(("name", "case"), CASES)
def test_frame_layout_matches_the_spec(name: str, case: dict) -> None:
    frame = bytes.fromhex(case["frame_hex"])
    assert frame[:2] == b"\xa5\x5a"
    assert frame[2] == 1
    assert frame[3] == tv.load(name)["type"]
    assert int.from_bytes(frame[4:6], "little") == case["seq"]
    length = int.from_bytes(frame[6:8], "little")
    assert len(frame) == 8 + length + 2
    assert int.from_bytes(frame[-2:], "little") == reference_crc(frame[2:-2])


def test_telemetry_packing_matches_the_spec() -> None:
    """Sample k of a telemetry frame, unpacked with the 112-bit formula of §7.1."""
    for case in tv.load("telemetry")["cases"]:
        frame = bytes.fromhex(case["frame_hex"])
        payload = frame[8:-2]
        samples = case["fields"]["samples"]
        t0 = int.from_bytes(payload[0:4], "little")
        period = int.from_bytes(payload[4:6], "little")
        batch_status = int.from_bytes(payload[6:8], "little")
        assert len(payload) == 8 + 26 * len(samples)
        for k, sample in enumerate(samples):
            raw = payload[8 + 26 * k : 8 + 26 * (k + 1)]
            packed = int.from_bytes(raw[:14], "little")
            codes = [(packed >> (12 * j)) & 0xFFF for j in range(9)]
            assert codes == sample["gyro"] + sample["acc"]
            assert batch_status | (packed >> 108) == sample["status"]
            words = [int.from_bytes(raw[i : i + 2], "little") for i in range(14, 26, 2)]
            assert words[:3] == sample["encoder"]
            assert [w - 65536 if w >= 32768 else w for w in words[3:]] == sample["motor"]
            assert (t0 + k * period) % 2**32 == sample["ticks"]


@pytest.mark.parametrize("case", STREAMS)
@pytest.mark.parametrize("chunk", [0, 1, 5])
def test_streams(case: dict, chunk: int) -> None:
    data = bytes.fromhex(case["stream_hex"])
    decoder = Decoder()
    if chunk == 0:
        messages = decoder.feed(data)
    else:
        pieces = [data[i : i + chunk] for i in range(0, len(data), chunk)]
        messages = [m for piece in pieces for m in decoder.feed(piece)]
    messages += decoder.flush()
    assert [{"message": type(m).__name__, "seq": m.seq} for m in messages] == case["messages"]
    stats = decoder.stats.as_dict()
    assert {k: stats[k] for k in case["stats"]} == case["stats"]
    assert stats["bytes_received"] == len(data)


def test_vector_files_are_current() -> None:
    assert tv.main(["--check"]) == 0


def test_vectors_load_from_the_package() -> None:
    assert (tv.vectors_dir() / "telemetry.json").is_file()
    message = tv.message_from_fields("Telemetry", tv.load("telemetry")["cases"][0]["fields"])
    assert isinstance(message, Telemetry) and len(message) == 10
