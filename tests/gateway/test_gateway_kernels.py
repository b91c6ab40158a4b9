"""The jitted twins of the reader thread's numpy steps give what the numpy reference gives."""

from __future__ import annotations

import binascii
import dataclasses
import random

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gateway._kernels import FrameCalibrator, telemetry_run, unpack_telemetry
from protocol import (
    BoardMode,
    Decoder,
    Fault,
    Status,
    Telemetry,
    encode_frame,
    make_samples,
    raw,
    testvectors,
)
from protocol.calibration import Calibration
from protocol.wire import BATCH_HEADER_SIZE, HEADER_SIZE, SAMPLE_WIRE_SIZE
from protocol.wire import unpack_telemetry as numpy_unpack


@settings(max_examples=200, deadline=None)
@given(
    frames=st.integers(1, 6),
    batch=st.integers(1, 40),
    offset=st.integers(0, 9),
    gap=st.integers(0, 12),
    data=st.data(),
)
def test_unpack_equals_the_numpy_reference_on_any_payload(
    frames: int, batch: int, offset: int, gap: int, data: st.DataObject
) -> None:
    # arbitrary bytes: every bit pattern of codes, status nibbles, batch header and ticks
    stride = BATCH_HEADER_SIZE + SAMPLE_WIRE_SIZE * batch + gap
    size = offset + stride * frames
    buffer = data.draw(st.binary(min_size=size, max_size=size))
    got = unpack_telemetry(buffer, frames, batch, offset, stride)
    want = numpy_unpack(buffer, frames, batch, offset, stride)
    assert got.dtype == want.dtype and got.shape == want.shape
    assert got.tobytes() == want.tobytes()
    assert not got.flags.writeable


def test_unpack_refuses_a_buffer_too_short() -> None:
    with pytest.raises(ValueError, match="past the end"):
        unpack_telemetry(bytes(BATCH_HEADER_SIZE + SAMPLE_WIRE_SIZE), 1, 2)


def _samples(rng: np.random.Generator, n: int) -> np.ndarray:
    s = make_samples(n)
    s["ticks"] = 1000 + 200 * np.arange(n)
    s["gyro"] = rng.integers(0, 4096, (n, 3))
    s["acc"] = rng.integers(0, 4096, (n, 6))
    s["encoder"] = rng.integers(0, 65536, (n, 3))
    s["motor"] = rng.integers(-32768, 32768, (n, 3))
    return s


def test_a_decoder_with_the_twin_decodes_a_stream_like_the_default() -> None:
    rng = np.random.default_rng(3)
    stream = (
        b"".join(encode_frame(Telemetry(_samples(rng, 10)), seq) for seq in range(20))
        + b"\x00garbage\xaa\x55"
        + encode_frame(Telemetry(_samples(rng, 7)), 20)
    )
    got = Decoder(unpack=unpack_telemetry).feed(stream)
    want = Decoder().feed(stream)
    assert len(got) == len(want) == 21
    for a, b in zip(got, want, strict=True):
        assert a.seq == b.seq and a.samples.tobytes() == b.samples.tobytes()


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_calibrator_equals_calibration(seed: int) -> None:
    rng = np.random.default_rng(seed)
    nominal = Calibration.nominal()
    cal = Calibration(
        gyro_scale=tuple(np.array(nominal.gyro_scale) * (1 + 0.05 * rng.standard_normal(3))),
        gyro_bias=tuple(2047.5 + 20 * rng.standard_normal(3)),
        gyro_misalignment=tuple(map(tuple, np.eye(3) + 0.01 * rng.standard_normal((3, 3)))),
        acc_scale=tuple(np.array(nominal.acc_scale) * rng.choice([-1.0, 1.0], 6)),
        acc_bias=tuple(2047.5 + 20 * rng.standard_normal(6)),
        acc_misalignment=tuple(map(tuple, np.eye(6) + 0.01 * rng.standard_normal((6, 6)))),
        encoder_offset=tuple(float(v) for v in rng.integers(0, 65536, 3)),
        encoder_direction=tuple(rng.choice([-1.0, 1.0], 3)),
    )
    samples = _samples(rng, 500)
    gyro, acc, gimbal, motor = FrameCalibrator(cal)(samples)
    np.testing.assert_allclose(gyro, cal.gyro_si(samples["gyro"]), rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(acc, cal.acc_si(samples["acc"]), rtol=1e-13, atol=1e-13)
    np.testing.assert_array_equal(gimbal, cal.encoder_rad(samples["encoder"]))
    np.testing.assert_array_equal(motor, raw.motor_fraction(samples["motor"]))
    assert motor.min() < -0.9 and motor.max() > 0.9  # both signs of the i16 were exercised


# --- the run checker: the gateway's decoder takes back-to-back telemetry in one step ---------

_STATUS = Status(
    mode=BoardMode.ANGLE, faults=Fault.NONE, armed=True, loop_overruns=0, supply_v=24.0,
    temperature_c=35.5, firmware_version=(1, 0, 0), sample_rate_hz=5000, batch_size=10,
    heartbeat_age_ms=20,
)  # fmt: skip


def gateway_decoder() -> Decoder:
    return Decoder(unpack=unpack_telemetry, check_run=telemetry_run, receiver="host")


def outcome(decoder: Decoder, pieces: list[bytes]) -> tuple[list[tuple[object, ...]], dict]:
    """(type, seq, contents) of every message, then the counters, after feeding and flushing."""
    messages = [m for piece in pieces for m in decoder.feed(piece)] + decoder.flush()
    seen = [
        (type(m).__name__, m.seq, m.samples.tobytes() if isinstance(m, Telemetry) else repr(m))
        for m in messages
    ]
    return seen, decoder.stats.as_dict()


def _telemetry_frame(rng: np.random.Generator, seq: int, batch: int) -> bytes:
    s = _samples(rng, batch)
    s["status"] = 0x30
    return encode_frame(Telemetry(s), seq)


def _patched(frame: bytes, at: int, value: int) -> bytes:
    """`frame` with payload byte `at` set to `value` and the CRC made good again (what our
    encoder refuses to send, as a board with a bug would)."""
    body = bytearray(frame[2:-2])
    body[HEADER_SIZE - 2 + at] = value
    return frame[:2] + bytes(body) + binascii.crc_hqx(bytes(body), 0xFFFF).to_bytes(2, "little")


@pytest.mark.parametrize("case", testvectors.load("streams")["cases"], ids=lambda c: c["name"])
@pytest.mark.parametrize("chunk", [0, 1, 5, 4096])
def test_the_gateway_decoder_meets_every_stream_vector(case: dict, chunk: int) -> None:
    data = bytes.fromhex(case["stream_hex"])
    pieces = [data] if chunk == 0 else [data[i : i + chunk] for i in range(0, len(data), chunk)]
    decoder = Decoder(unpack=unpack_telemetry, check_run=telemetry_run)
    seen, stats = outcome(decoder, pieces)
    assert [{"message": name, "seq": seq} for name, seq, _ in seen] == case["messages"]
    assert {k: stats[k] for k in case["stats"]} == case["stats"]
    assert outcome(Decoder(), pieces) == (seen, stats)


def _edited(frame: bytes, how: int, at: int) -> bytes:
    """One of the damages a link does to a frame, or none (how 0)."""
    at %= len(frame)
    if how == 1:  # a bit flipped
        return frame[:at] + bytes([frame[at] ^ 0x10]) + frame[at + 1 :]
    if how == 2:  # cut short
        return frame[:at]
    if how == 3:  # lost its last byte (the 0xA5 rescue when that byte is 0xA5)
        return frame[:-1]
    if how == 4:  # a stray byte inserted
        return frame[:at] + b"\xa5" + frame[at:]
    if how == 5:  # twice (a duplicate)
        return frame + frame
    if how == 6:  # gone
        return b""
    return frame


_KINDS = ["telemetry"] * 4 + ["status", "jump", "back", "a5", "mode", "period"]


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), batch=st.sampled_from([1, 2, 10]))
def test_the_run_checker_changes_no_message_and_no_counter(seed: int, batch: int) -> None:
    # A plan drawn from the seed (hypothesis' own lists favour short plain ones, and the cases
    # that matter need several frames in a row): kinds of frame, a damage for some, cuts.
    r = random.Random(seed)
    start_seq = r.choice([0, 100, 0xFFF0, 0xFFFF])
    plan = [
        (r.choice(_KINDS), r.randrange(14), r.randrange(1 << 16)) for _ in range(r.randrange(1, 60))
    ]
    cuts = [r.randrange(1, 6000) for _ in range(r.randrange(9))]
    rng = np.random.default_rng(seed)
    seq = start_seq
    parts: list[bytes] = []
    for kind, how, at in plan:
        if kind == "jump":  # numbers lost, sometimes beyond the reorder window
            seq = (seq + 1 + at % 40) & 0xFFFF
        elif kind == "back":  # reordered or restarted
            seq = (seq - 1 - at % 40) & 0xFFFF
        if kind == "status":
            frame = encode_frame(dataclasses.replace(_STATUS, uptime_ms=at), seq)
        elif kind == "a5":  # a frame whose CRC ends in 0xA5, often without that byte (rescue)
            frame = _ending_in_a5(_telemetry_frame(rng, seq, batch))
            how = 3 if how % 2 else 0
        elif kind == "mode":  # an undefined mode in batch_status (rejected)
            frame = _patched(_telemetry_frame(rng, seq, batch), 6, 0x70)
        elif kind == "period":  # ticks that do not advance (rejected unless one sample)
            frame = _patched(_patched(_telemetry_frame(rng, seq, batch), 4, 0), 5, 0)
        else:
            frame = _telemetry_frame(rng, seq, batch)
        parts.append(_edited(frame, how if how < 7 else 0, at))  # half of them whole
        seq = (seq + 1) & 0xFFFF
    data = b"".join(parts)
    bounds = sorted({0, len(data), *(c % (len(data) + 1) for c in cuts)})
    pieces = [data[a:b] for a, b in zip(bounds, bounds[1:], strict=False)]
    want = outcome(Decoder(receiver="host"), pieces)
    assert outcome(gateway_decoder(), pieces) == want


def test_a_long_run_with_a_lost_frame_and_a_wrap_counts_like_frame_by_frame() -> None:
    rng = np.random.default_rng(5)
    seqs = [*range(65500, 65536), *range(0, 40), *range(41, 100)]  # wraps, then 40 is lost
    data = b"".join(_telemetry_frame(rng, s, 10) for s in seqs)
    for chunk in (len(data), 4096, 1000):
        pieces = [data[i : i + chunk] for i in range(0, len(data), chunk)]
        seen, stats = outcome(gateway_decoder(), pieces)
        assert [seq for _, seq, _ in seen] == seqs
        assert stats["frames_lost"] == 1 and stats["frames_ok"] == len(seqs)
        assert outcome(Decoder(receiver="host"), pieces) == (seen, stats)


def test_the_run_checker_stops_at_the_first_frame_it_may_not_take() -> None:
    rng = np.random.default_rng(6)
    frames = [_telemetry_frame(rng, s, 10) for s in range(8)]
    data = b"".join(frames)
    stride = len(frames[0])
    assert telemetry_run(data, 0, stride - 10, 0) == 8
    assert telemetry_run(data, 0, stride - 10, 1) == 0  # not the number that continues
    assert telemetry_run(data + data[:100], stride, stride - 10, 1) == 7  # a partial frame
    for at, byte in ((3 * stride + 20, 0xFF), (3 * stride + 4, 0x55), (3 * stride + 1, 0xFF)):
        broken = bytearray(data)
        broken[at] ^= byte  # a payload byte (CRC), the seq, the sync
        assert telemetry_run(bytes(broken), 0, stride - 10, 0) == 3


def _ending_in_a5(frame: bytes) -> bytes:
    return next(  # two payload bytes span every CRC
        f
        for v in range(1 << 16)
        if (f := _patched(_patched(frame, 9, v & 0xFF), 10, v >> 8)).endswith(b"\xa5")
    )


@pytest.mark.parametrize("batch", [1, 10])
def test_the_0xa5_rescue_inside_a_run(batch: int) -> None:
    # frame 2 ends in 0xA5 and lost it: frame 3's sync byte completes it (§5 rule 4)
    rng = np.random.default_rng(7)
    frames = [_telemetry_frame(rng, s, batch) for s in range(6)]
    frames[2] = _ending_in_a5(frames[2])[:-1]
    seen, stats = outcome(gateway_decoder(), [b"".join(frames)])
    assert [seq for _, seq, _ in seen] == list(range(6))
    assert stats["frames_lost"] == 0 and stats["bytes_skipped"] == 0
