"""Encoder and Decoder behaviour on hand-made inputs: the rules of docs/protocol.md §2-§5."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from protocol import (
    MAX_BATCH,
    MAX_FRAME,
    SAMPLE_DTYPE,
    Ack,
    AxisSetpoint,
    BoardMode,
    Decoder,
    DriftCorrection,
    EncodeError,
    Encoder,
    Fault,
    Heartbeat,
    ModeAction,
    ModeCommand,
    MsgType,
    NackReason,
    Param,
    ProtocolError,
    Rejected,
    SetParam,
    Setpoint,
    SetpointMode,
    Status,
    Telemetry,
    crc16,
    encode_frame,
    link_budget,
    make_samples,
    sample_mode,
    telemetry_payload_size,
)


def frame(msg_type: int, payload: bytes, seq: int = 0, version: int = 1) -> bytes:
    """A frame built by hand from §2, with a good CRC."""
    body = struct.pack("<BBHH", version, msg_type, seq, len(payload)) + payload
    return b"\xa5\x5a" + body + struct.pack("<H", crc16(body))


def telemetry(n: int = 10, t0: int = 5000, period: int = 200) -> Telemetry:
    samples = make_samples(n)
    samples["ticks"] = [(t0 + k * period) % 2**32 for k in range(n)]
    samples["gyro"] = 2048
    samples["acc"] = [2048, 2048, 2048, 2048, 2084, 2084]
    samples["status"] = 0x0030
    return Telemetry(samples)


def test_encoder_numbers_frames_and_wraps() -> None:
    encoder = Encoder(start_seq=65534)
    assert encoder.last_seq is None
    seqs = []
    for i in range(4):
        data = encoder.encode(Heartbeat(i))
        seqs.append(int.from_bytes(data[4:6], "little"))
        assert encoder.last_seq == seqs[-1]
    assert seqs == [65534, 65535, 0, 1]
    assert "next_seq=2" in repr(encoder)


def test_encoder_ignores_message_seq_and_failed_encodes_use_no_number() -> None:
    encoder = Encoder()
    encoder.encode(Heartbeat(1, seq=999))
    assert encoder.last_seq == 0
    with pytest.raises(EncodeError):
        encoder.encode(Heartbeat(-1))
    assert encoder.last_seq == 0 and encoder.next_seq == 1


def test_decoded_messages_carry_the_frame_seq() -> None:
    encoder = Encoder(start_seq=300)
    sent = (Heartbeat(1), telemetry(), Ack(MsgType.HEARTBEAT, 300))
    messages = Decoder().feed(b"".join(encoder.encode(m) for m in sent))
    assert [m.seq for m in messages] == [300, 301, 302]


def test_telemetry_frame_size_matches_the_budget() -> None:
    data = encode_frame(telemetry(10), 0)
    assert len(data) == 278 == 10 + telemetry_payload_size(10)
    assert (len(data) / 10) * 5000 / 200_000 < 0.70  # 69.5 % of 2 Mbaud 8N1


def test_decoded_samples_are_read_only_views_of_the_right_dtype() -> None:
    decoder = Decoder()
    msgs = decoder.feed(encode_frame(telemetry(), 0) + encode_frame(telemetry(), 1))
    assert all(m.samples.dtype == SAMPLE_DTYPE for m in msgs)  # type: ignore[union-attr]
    with pytest.raises(ValueError):
        msgs[0].samples["gyro"][0, 0] = 1  # type: ignore[union-attr]
    assert sample_mode(msgs[0].samples["status"]).tolist() == [3] * 10  # type: ignore[union-attr]


def test_ticks_wrap_inside_a_batch() -> None:
    msg = telemetry(5, t0=2**32 - 300, period=200)
    (decoded,) = Decoder().feed(encode_frame(msg, 0))
    assert decoded.samples["ticks"].tolist() == [2**32 - 300, 2**32 - 100, 100, 300, 500]  # type: ignore[union-attr]


@pytest.mark.parametrize(
    ("change", "match"),
    [
        (lambda s: s["gyro"].__setitem__((0, 0), 4096), "12-bit"),
        (lambda s: s["ticks"].__setitem__(3, s["ticks"][3] + 1), "evenly spaced"),
        (lambda s: s["status"].__setitem__(2, 0x0040), "status bits"),
        (lambda s: s["ticks"].__setitem__(slice(None), np.arange(10) * 70000), "u16"),
    ],
)
def test_unrepresentable_telemetry_is_refused(change, match: str) -> None:  # type: ignore[no-untyped-def]
    msg = telemetry()
    samples = msg.samples.copy()
    change(samples)
    with pytest.raises(EncodeError, match=match):
        encode_frame(Telemetry(samples), 0)


def test_telemetry_batch_limits() -> None:
    encode_frame(telemetry(MAX_BATCH), 0)
    assert len(encode_frame(telemetry(MAX_BATCH), 0)) <= MAX_FRAME
    for n in (0, MAX_BATCH + 1):
        with pytest.raises(EncodeError):
            encode_frame(telemetry(n) if n else Telemetry(make_samples(0)), 0)
    with pytest.raises(EncodeError):
        encode_frame(Telemetry(np.zeros(3, dtype=[("ticks", "<u4")])), 0)


def test_non_contiguous_samples_encode() -> None:
    msg = telemetry(20)
    every_other = Telemetry(msg.samples[::2])
    (decoded,) = Decoder().feed(encode_frame(every_other, 0))
    assert decoded == every_other


@pytest.mark.parametrize(
    "msg",
    [
        Setpoint(SetpointMode.ANGLE, (AxisSetpoint(3000.0), AxisSetpoint(), AxisSetpoint())),
        Setpoint(SetpointMode.ANGLE, (AxisSetpoint(math.nan), AxisSetpoint(), AxisSetpoint())),
        Setpoint(SetpointMode.RATE, ttl_ms=70000),
        DriftCorrection((3.0, 0.0, 0.0)),
        SetParam(Param.BATCH_SIZE, math.nan),
        SetParam(0x10000, 1.0),
        Heartbeat(2**32),
    ],
)
def test_out_of_range_values_are_refused(msg) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(EncodeError):
        encode_frame(msg, 0)


def test_errors_share_a_root_and_a_builtin() -> None:
    with pytest.raises(ProtocolError):
        encode_frame(object(), 0)  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        encode_frame(Heartbeat(1), 65536)


def test_setpoint_needs_three_axes() -> None:
    with pytest.raises(ValueError):
        Setpoint(SetpointMode.ANGLE, (AxisSetpoint(),))  # type: ignore[arg-type]
    assert len(Setpoint(SetpointMode.NEUTRAL).axes) == 3


def test_sequence_gaps_count_lost_frames_across_the_wrap() -> None:
    encoder = Encoder(start_seq=65533)
    frames = [encoder.encode(Heartbeat(i)) for i in range(8)]  # seqs 65533 .. 4
    decoder = Decoder()
    kept = [f for i, f in enumerate(frames) if i not in (1, 3, 4)]
    messages = decoder.feed(b"".join(kept))
    assert [m.seq for m in messages] == [65533, 65535, 2, 3, 4]
    assert decoder.stats.frames_lost == 0  # still inside the reorder window (§4)
    assert decoder.flush() == []
    assert decoder.stats.frames_lost == 3


def test_crc_failure_rescans_from_the_byte_after_the_false_start() -> None:
    """A sync plus a length that spans the next good frame must not swallow it."""
    good = [encode_frame(Heartbeat(i), i) for i in range(3)]
    false_start = b"\xa5\x5a\x01\x84\x00\x00" + struct.pack("<H", 20)  # claims 20 payload bytes
    decoder = Decoder()
    messages = decoder.feed(false_start + b"".join(good))
    assert [m.seq for m in messages] == [0, 1, 2]
    assert decoder.stats.crc_errors == 1
    assert decoder.stats.bytes_skipped == len(false_start)


def test_length_65535_is_oversize_and_skipped_at_once() -> None:
    decoder = Decoder()
    bad = b"\xa5\x5a\x01\x01\x00\x00\xff\xff"
    messages = decoder.feed(bad + encode_frame(Heartbeat(1), 0))
    assert len(messages) == 1
    assert decoder.stats.oversize == 1 and decoder.stats.bytes_skipped == len(bad)
    assert decoder.pending == 0


def test_smaller_max_payload() -> None:
    decoder = Decoder(max_payload=32)
    messages = decoder.feed(encode_frame(telemetry(), 0) + encode_frame(Heartbeat(1), 1))
    assert [type(m) for m in messages] == [Heartbeat]
    assert decoder.stats.oversize == 1
    with pytest.raises(ValueError):
        Decoder(max_payload=2000)


def test_partial_frames_wait_and_buffer_stays_bounded() -> None:
    decoder = Decoder()
    data = encode_frame(telemetry(MAX_BATCH), 0)
    assert decoder.feed(data[:-1]) == []
    assert decoder.pending == len(data) - 1 < MAX_FRAME
    assert len(decoder.feed(data[-1:])) == 1
    assert decoder.pending == 0
    decoder.feed(b"\x00" * 5000 + b"\xa5")
    assert decoder.pending == 1


BAD = "bad_payload"


@pytest.mark.parametrize(
    ("data", "reason", "counter"),
    [
        (frame(0x7E, b"\x00"), NackReason.UNKNOWN_TYPE, "unknown_type"),
        (frame(MsgType.HEARTBEAT, b"\x00" * 5), NackReason.BAD_LENGTH, BAD),
        (frame(MsgType.TELEMETRY, b"\x00" * 9), NackReason.BAD_LENGTH, BAD),
        (frame(MsgType.TELEMETRY, b"\x00" * 8), NackReason.BAD_LENGTH, BAD),
        (frame(MsgType.MODE_COMMAND, b"\x09"), NackReason.BAD_VALUE, BAD),
        (frame(MsgType.SETPOINT, b"\x07" + b"\x00" * 15), NackReason.BAD_VALUE, BAD),
        (frame(MsgType.SETPOINT, b"\x00\x08" + b"\x00" * 14), NackReason.BAD_VALUE, BAD),
        (frame(MsgType.STATUS, bytes(20) + b"\x09" + bytes(11)), NackReason.BAD_VALUE, BAD),
        (frame(MsgType.STATUS, bytes(26)), NackReason.BAD_LENGTH, BAD),
        (frame(MsgType.HEARTBEAT, b"\x00" * 4, version=2), NackReason.BAD_VERSION, "bad_version"),
    ],
)
def test_good_crc_but_undecodable(data: bytes, reason: NackReason, counter: str) -> None:
    after = encode_frame(ModeCommand(ModeAction.ARM), 1)
    quiet = Decoder()
    assert quiet.feed(data + after) == [ModeCommand(ModeAction.ARM, seq=1)]
    assert getattr(quiet.stats, counter) == 1
    assert quiet.stats.frames_ok == 1 and quiet.stats.crc_errors == 0
    board = Decoder(report_rejected=True)
    rejected, arm = board.feed(data + after)
    assert rejected == Rejected(data[3], reason, 0)
    assert arm == ModeCommand(ModeAction.ARM, seq=1)


def test_reset_forgets_buffer_and_sequence() -> None:
    decoder = Decoder()
    decoder.feed(encode_frame(Heartbeat(0), 10) + b"\xa5\x5a\x01")
    decoder.reset()
    assert decoder.pending == 0
    decoder.feed(encode_frame(Heartbeat(0), 0))
    assert decoder.stats.frames_lost == 0


def test_flush_recovers_frames_behind_an_incomplete_false_start() -> None:
    decoder = Decoder()
    false_start = b"\xa5\x5a\x01\x84\x00\x00\x00\x04"  # claims 1024 bytes, never completed
    assert decoder.feed(false_start + encode_frame(Heartbeat(7), 0)) == []
    assert decoder.flush() == [Heartbeat(7, seq=0)]
    assert decoder.pending == 0
    assert decoder.stats.bytes_skipped == len(false_start)


def test_repr_shows_the_counters() -> None:
    decoder = Decoder()
    decoder.feed(b"\x01\x02" + encode_frame(Heartbeat(1), 0))
    text = repr(decoder)
    assert "frames_ok=1" in text and "bytes_skipped=2" in text and "crc_errors=0" in text


def test_feed_accepts_bytearray_and_memoryview() -> None:
    data = encode_frame(Heartbeat(5), 0)
    assert Decoder().feed(bytearray(data)) == Decoder().feed(memoryview(data)) == [Heartbeat(5)]


def test_telemetry_equality() -> None:
    a, b = telemetry(), telemetry()
    assert a == b and a != Telemetry(b.samples, seq=1)
    c = b.samples.copy()
    c["motor"][0, 0] = 1
    assert a != Telemetry(c)
    assert a != "telemetry"


def test_link_budget_matches_the_spec() -> None:
    default = link_budget()
    assert default.frame_bytes == 278 and default.bytes_per_sample == pytest.approx(27.8)
    assert default.frames_per_s == 500
    assert default.telemetry_load == pytest.approx(0.695)
    assert default.load == pytest.approx(140_320 / 200_000)
    assert link_budget(batch=1).load > 1.0  # the naive one-sample frame does not fit
    assert link_budget(baud=1_875_000).load < 0.8  # nor does the F2812's nearest SCI rate hurt
    assert len(encode_frame(telemetry(32), 0)) == link_budget(batch=32).frame_bytes == 850


def test_reserved_low_bits_of_the_batch_status_are_ignored() -> None:
    data = bytearray(encode_frame(telemetry(3), 0))
    data[8 + 6] |= 0x0F  # batch_status bits 0-3, which a sender must leave at 0
    data[-2:] = crc16(bytes(data[2:-2])).to_bytes(2, "little")
    (decoded,) = Decoder().feed(bytes(data))
    assert decoded == telemetry(3)


def test_block_encoding_of_a_realistic_stream() -> None:
    samples = np.concatenate([telemetry(10, t0=5000 + 2000 * k).samples for k in range(50)])
    samples["gyro"] = np.arange(len(samples) * 3).reshape(-1, 3) % 4096
    samples["status"][::7] |= 0x0003  # per-sample bits vary inside a batch
    encoder = Encoder(start_seq=65500)
    data = encoder.encode_telemetry(samples)
    assert encoder.last_seq == (65500 + 49) % 65536
    decoded = Decoder().feed(data)
    assert len(decoded) == 50
    assert np.array_equal(np.concatenate([m.samples for m in decoded]), samples)  # type: ignore[union-attr]


def test_block_encoding_refuses_partial_batches_and_bad_samples() -> None:
    encoder = Encoder()
    samples = telemetry(10).samples
    with pytest.raises(EncodeError):
        encoder.encode_telemetry(samples, batch=3)
    bad = samples.copy()
    bad["acc"][4, 0] = 5000
    with pytest.raises(EncodeError):
        encoder.encode_telemetry(bad, batch=5)
    assert encoder.last_seq is None


def _refit(data: bytearray) -> bytes:
    data[-2:] = crc16(bytes(data[2:-2])).to_bytes(2, "little")
    return bytes(data)


def test_reserved_high_bits_of_the_batch_status_and_faults_are_ignored() -> None:
    data = bytearray(encode_frame(telemetry(3), 0))
    data[8 + 7] |= 0xF0  # batch_status bits 12-15, reserved
    (decoded,) = Decoder().feed(_refit(data))
    assert decoded == telemetry(3)
    status = encode_frame(Status(BoardMode.DISARMED, Fault.NONE, False, 0, 24.0, 20.0,
                                 (1, 0, 0), 5000, 10), 0)  # fmt: skip
    data = bytearray(status)
    data[8 + 4 + 3] = 0x80  # fault bit 31, reserved
    data[8 + 21] |= 0xFE  # flags bits 1-7, reserved
    data[8 + 31] = 0x55  # the reserved byte
    (decoded,) = Decoder().feed(_refit(data))
    assert decoded == Decoder().feed(status)[0]


def test_undefined_telemetry_values_are_bad_payloads() -> None:
    mode7 = bytearray(encode_frame(telemetry(3), 0))
    mode7[8 + 6] |= 0x70
    period0 = bytearray(encode_frame(telemetry(3), 1))
    period0[8 + 4 : 8 + 6] = b"\x00\x00"
    single = bytearray(encode_frame(telemetry(1), 2))
    single[8 + 4 : 8 + 6] = b"\x00\x00"  # N = 1: a period of 0 is allowed
    decoder = Decoder(report_rejected=True)
    out = decoder.feed(_refit(mode7) + _refit(period0) + _refit(single))
    assert out[:2] == [Rejected(1, NackReason.BAD_VALUE, 0), Rejected(1, NackReason.BAD_VALUE, 1)]
    assert isinstance(out[2], Telemetry)
    assert decoder.stats.bad_payload == 2 and decoder.stats.frames_ok == 1


def test_the_encoder_refuses_what_the_rules_forbid() -> None:
    reserved = telemetry(3)
    samples = reserved.samples.copy()
    samples["status"] |= 0x1000
    with pytest.raises(EncodeError):
        encode_frame(Telemetry(samples), 0)
    samples = telemetry(3).samples.copy()
    samples["ticks"] = 77  # all at one tick: period 0
    with pytest.raises(EncodeError):
        encode_frame(Telemetry(samples), 0)


def test_each_receiver_decodes_only_its_direction() -> None:
    command = encode_frame(Heartbeat(1), 0)
    report = encode_frame(Ack(MsgType.HEARTBEAT, 0), 1)
    host, board = Decoder(receiver="host"), Decoder(receiver="board", report_rejected=True)
    assert host.feed(command + report) == [Ack(MsgType.HEARTBEAT, 0, seq=1)]
    assert host.stats.unknown_type == 1
    assert board.feed(command + report) == [
        Heartbeat(1, seq=0), Rejected(MsgType.ACK, NackReason.UNKNOWN_TYPE, 1)
    ]
