"""Hypothesis strategies and stream builders shared by the protocol tests.

Every strategy makes messages whose values sit on the wire's grid (µrad, mV, f32, ...), so an
encode/decode round trip must return an equal object.
"""

from __future__ import annotations

import dataclasses
import random
from typing import Any

import numpy as np
from hypothesis import strategies as st

from protocol import (
    MAX_BATCH,
    SYNC,
    Ack,
    AckResult,
    AxisSetpoint,
    BoardMode,
    DriftCorrection,
    Fault,
    GetParam,
    Heartbeat,
    Message,
    ModeAction,
    ModeCommand,
    MsgType,
    NackReason,
    Param,
    ParamReport,
    SetParam,
    Setpoint,
    SetpointMode,
    Status,
    Telemetry,
    encode_frame,
    make_samples,
)

U16 = st.integers(0, 0xFFFF)
U32 = st.integers(0, 0xFFFFFFFF)
I32 = st.integers(-(2**31), 2**31 - 1)
F32 = st.floats(width=32, allow_nan=False)


def enum_or_int(enum: Any, value: int) -> Any:
    try:
        return enum(value)
    except ValueError:
        return value


@st.composite
def telemetry(draw: st.DrawFn, max_batch: int = MAX_BATCH) -> Telemetry:
    n = draw(st.integers(1, max_batch))
    t0 = draw(U32)
    period = draw(st.integers(1, 0xFFFF)) if n > 1 else 0
    # bits 4..11, a defined mode (0..5) in 4..6; 12..15 are reserved (docs/protocol.md §7.1)
    batch_status = (draw(st.integers(0, 0xFF)) & ~0x07 | draw(st.integers(0, 5))) << 4
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    samples = make_samples(n)
    samples["ticks"] = (t0 + period * np.arange(n, dtype=np.uint64)) & 0xFFFFFFFF
    samples["gyro"] = rng.integers(0, 4096, (n, 3))
    samples["acc"] = rng.integers(0, 4096, (n, 6))
    samples["encoder"] = rng.integers(0, 65536, (n, 3))
    samples["motor"] = rng.integers(-32768, 32768, (n, 3))
    samples["status"] = batch_status | rng.integers(0, 16, n)
    return Telemetry(samples)


status = st.builds(
    Status,
    mode=st.sampled_from(BoardMode),
    faults=st.integers(0, 0x7FF).map(Fault),
    uptime_ms=U32,
    armed=st.booleans(),
    loop_overruns=U32,
    supply_v=U16.map(lambda mv: mv / 1000.0),
    temperature_c=st.integers(-32768, 32767).map(lambda cc: cc / 100.0),
    firmware_version=st.tuples(*(st.integers(0, 255),) * 3),
    sample_rate_hz=U16,
    batch_size=st.integers(0, 255),
    heartbeat_age_ms=U16,
    ticks=U32,
)

ack = st.builds(
    Ack,
    command_type=st.integers(0, 255).map(lambda v: enum_or_int(MsgType, v)),
    command_seq=U16,
    result=st.sampled_from(AckResult),
    reason=st.integers(0, 255).map(lambda v: enum_or_int(NackReason, v)),
)

param_id = st.one_of(st.sampled_from(Param), U16.map(lambda v: enum_or_int(Param, v)))

axis = st.builds(AxisSetpoint, target=I32.map(lambda u: u / 1e6), lock=st.booleans())

setpoint = st.builds(
    Setpoint, mode=st.sampled_from(SetpointMode), axes=st.tuples(axis, axis, axis), ttl_ms=U16
)

commands = st.one_of(
    setpoint,
    st.builds(SetParam, param=param_id, value=F32),
    st.builds(GetParam, param=param_id),
    st.builds(Heartbeat, counter=U32),
    st.builds(DriftCorrection, drift=st.tuples(*(I32.map(lambda n: n / 1e9),) * 3)),
    st.builds(ModeCommand, action=st.sampled_from(ModeAction)),
)

board_messages = st.one_of(
    telemetry(), status, ack, st.builds(ParamReport, param=param_id, value=F32)
)

# Small messages keep the per-example cost of stream properties low; telemetry stays in, short.
any_message = st.one_of(commands, board_messages)
stream_message = st.one_of(commands, status, ack, telemetry(max_batch=12))


def with_seq(msg: Message, seq: int) -> Message:
    return dataclasses.replace(msg, seq=seq)


def chunked(data: bytes, cuts: list[int]) -> list[bytes]:
    """Split data at the given (unsorted, possibly repeated) offsets."""
    points = sorted({min(max(c, 0), len(data)) for c in cuts})
    edges = [0, *points, len(data)]
    return [data[a:b] for a, b in zip(edges, edges[1:], strict=False) if b > a]


def same_messages(got: list[Message], want: list[Message]) -> bool:
    return len(got) == len(want) and all(g == w for g, w in zip(got, want, strict=True))


# --- Cheap stream material ------------------------------------------------------------------
# Stream properties draw only (kind, seed) pairs from hypothesis and build the messages and the
# garbage from them with a seeded generator: drawing whole messages through strategies costs
# ~10x more per example, and these properties need thousands of streams, not clever values.

MESSAGE_KINDS = 10
GARBAGE_KINDS = 6


def build_telemetry(seed: int, n: int) -> Telemetry:
    """A batch of n samples with random codes, ticks and status, from a seed."""
    rng = np.random.default_rng(seed)
    samples = make_samples(n)
    t0, period = int(rng.integers(0, 2**32)), int(rng.integers(1, 2**16)) if n > 1 else 0
    samples["ticks"] = (t0 + period * np.arange(n, dtype=np.uint64)) & 0xFFFFFFFF
    samples["gyro"] = rng.integers(0, 4096, (n, 3))
    samples["acc"] = rng.integers(0, 4096, (n, 6))
    samples["encoder"] = rng.integers(0, 65536, (n, 3))
    samples["motor"] = rng.integers(-32768, 32768, (n, 3))
    # batch bits 4..11 with a defined mode (0..5 in bits 4..6); 12..15 are reserved (§7.1)
    batch = int(rng.integers(0, 256)) & ~0x07 | int(rng.integers(0, 6))
    samples["status"] = (batch << 4) | rng.integers(0, 16, n)
    return Telemetry(samples)


def build_message(kind: int, seed: int) -> Message:
    """A message of one of the ten types with values on the wire grid, from a seed."""
    r = random.Random(seed)
    bits = r.getrandbits
    kind %= MESSAGE_KINDS
    if kind == 0:
        return build_telemetry(seed, r.randint(1, 12))
    if kind == 1:
        return Status(
            mode=r.choice(list(BoardMode)),
            faults=Fault(bits(11)),
            armed=r.random() < 0.5,
            loop_overruns=bits(32),
            supply_v=bits(16) / 1000.0,
            temperature_c=(bits(16) - 32768) / 100.0,
            firmware_version=(bits(8), bits(8), bits(8)),
            sample_rate_hz=bits(16),
            batch_size=bits(8),
            heartbeat_age_ms=bits(16),
            ticks=bits(32),
        )
    if kind == 2:
        return Ack(
            enum_or_int(MsgType, bits(8)),
            bits(16),
            r.choice(list(AckResult)),
            enum_or_int(NackReason, bits(8)),
        )
    f32 = float(np.float32(r.uniform(-1e6, 1e6)))
    param = enum_or_int(Param, r.choice([bits(16), *[int(p) for p in Param]]))
    if kind == 3:
        return ParamReport(param, f32)
    if kind == 4:
        axes = tuple(AxisSetpoint((bits(32) - 2**31) / 1e6, r.random() < 0.5) for _ in range(3))
        return Setpoint(r.choice(list(SetpointMode)), axes, bits(16))  # type: ignore[arg-type]
    if kind == 5:
        return SetParam(param, f32)
    if kind == 6:
        return GetParam(param)
    if kind == 7:
        return Heartbeat(bits(32))
    if kind == 8:
        return DriftCorrection(tuple((bits(32) - 2**31) / 1e9 for _ in range(3)))  # type: ignore[arg-type]
    return ModeCommand(r.choice(list(ModeAction)))


def build_garbage(kind: int, seed: int) -> bytes:
    """Bytes that are not a frame: random, bare syncs, plausible headers, frame fragments."""
    r = random.Random(seed)
    kind %= GARBAGE_KINDS
    if kind == 0:
        return b""
    if kind == 1:
        return r.randbytes(r.randint(1, 40))
    if kind == 2:
        return SYNC
    if kind == 3:
        return SYNC[:1]
    if kind == 4:  # a plausible header: version 1, a known type, a length up to 64
        header = [1, r.choice([1, 2, 3, 0x84]), *r.randbytes(2), r.randint(0, 64), 0]
        return SYNC + bytes(header)
    frame = encode_frame(build_message(r.randrange(MESSAGE_KINDS), seed), r.getrandbits(16))
    return frame[: r.randint(1, len(frame) - 1)]


# One draw per item: the kind is the seed's residue (seeds 0..9 give every kind once).
message_specs = st.integers(0, 2**32 - 1).map(lambda v: (v % MESSAGE_KINDS, v))
garbage_specs = st.integers(0, 2**32 - 1).map(lambda v: (v % GARBAGE_KINDS, v))
