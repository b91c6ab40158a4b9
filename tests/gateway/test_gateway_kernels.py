"""The jitted twins of the reader thread's numpy steps give what the numpy reference gives."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gateway._kernels import FrameCalibrator, unpack_telemetry
from protocol import Decoder, Telemetry, encode_frame, make_samples, raw
from protocol.calibration import Calibration
from protocol.wire import BATCH_HEADER_SIZE, SAMPLE_WIRE_SIZE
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
    stream = b"".join(
        encode_frame(Telemetry(_samples(rng, 10)), seq) for seq in range(20)
    ) + b"\x00garbage\xaa\x55" + encode_frame(Telemetry(_samples(rng, 7)), 20)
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
