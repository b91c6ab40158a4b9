"""The emulated board on the wire: one ack per command, the mode rules, the safe mode."""

from __future__ import annotations

import binascii
import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol import (
    PARAM_SPECS,
    PROTOCOL_VERSION,
    SYNC,
    Ack,
    AxisSetpoint,
    BoardMode,
    Decoder,
    DriftCorrection,
    Encoder,
    Fault,
    GetParam,
    Heartbeat,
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
    raw,
)
from protocol.wire import CRC_INIT
from simulator import Board


class Host:
    """A test host: its own encoder and decoder on the board's bytes."""

    def __init__(self, board: Board) -> None:
        self.board = board
        self.enc = Encoder()
        self.dec = Decoder()

    def send(self, *msgs: object) -> list[int]:
        seqs = []
        for m in msgs:
            self.board.receive(self.enc.encode(m))  # type: ignore[arg-type]
            assert self.enc.last_seq is not None
            seqs.append(self.enc.last_seq)
        return seqs

    def run(self, n: int = 0) -> list[object]:
        return list(self.dec.feed(self.board.step(n)))


def _acks(msgs: list[object]) -> list[Ack]:
    return [m for m in msgs if isinstance(m, Ack)]


def _angle(target: tuple[float, float, float], lock: bool = True, ttl: int = 0) -> Setpoint:
    return Setpoint(SetpointMode.ANGLE, tuple(AxisSetpoint(t, lock) for t in target), ttl)  # type: ignore[arg-type]


def test_telemetry_has_ticks_sequence_and_status() -> None:
    host = Host(Board("static", seed=1))
    msgs = host.run(5000)
    tel = [m for m in msgs if isinstance(m, Telemetry)]
    status = [m for m in msgs if isinstance(m, Status)]
    assert len(tel) == 500 and 9 <= len(status) <= 11  # 10 per frame, ~10 Hz status
    ticks = np.concatenate([t.samples["ticks"] for t in tel]).astype(np.int64)
    assert np.all(np.diff(ticks) == raw.DEFAULT_TICKS_PER_SAMPLE)
    assert host.dec.stats.frames_lost == 0 and host.dec.stats.crc_errors == 0
    seqs = [m.seq for m in msgs]  # type: ignore[attr-defined]
    assert seqs == list(range(len(msgs)))
    assert status[0].mode == BoardMode.DISARMED and not status[0].armed
    assert status[0].sample_rate_hz == 5000 and status[0].batch_size == 10


command = st.one_of(
    st.builds(Heartbeat, st.integers(0, 2**32 - 1)),
    st.builds(ModeCommand, st.sampled_from(list(ModeAction))),
    st.builds(
        Setpoint,
        st.sampled_from(list(SetpointMode)),
        st.tuples(*[st.builds(AxisSetpoint, st.floats(-4, 4), st.booleans())] * 3),
        st.integers(0, 2000),
    ),
    st.builds(SetParam, st.sampled_from(list(PARAM_SPECS)), st.floats(-10, 6000)),
    st.builds(GetParam, st.sampled_from([*PARAM_SPECS, Param.ALL])),
    st.builds(DriftCorrection, st.tuples(*[st.floats(-0.06, 0.06)] * 3)),
)


@given(st.lists(st.tuples(command, st.integers(0, 300)), min_size=1, max_size=12))
@settings(max_examples=60, deadline=None)
def test_every_command_gets_exactly_one_ack_before_what_it_causes(
    script: list[tuple[object, int]],
) -> None:
    board = Board("static", seed=0)
    host = Host(board)
    host.run(20)
    for cmd, wait in script:
        (seq,) = host.send(cmd)
        answer = host.dec.feed(board.take_output())
        acks = _acks(answer)
        assert len(acks) == 1 and acks[0].command_seq == seq
        assert answer[0] is acks[0]  # the ack comes before any report or status
        assert acks[0].ok == (acks[0].reason == NackReason.OK)
        host.run(wait)


def _raw_frame(msg_type: int, seq: int, payload: bytes) -> bytes:
    """A frame with a good CRC around any payload (the encoder would refuse these), laid out
    as docs/protocol.md says: sync, version, type, seq, length, payload, CRC-16 (LE)."""
    body = struct.pack("<BBHH", PROTOCOL_VERSION, msg_type, seq, len(payload)) + payload
    return SYNC + body + struct.pack("<H", binascii.crc_hqx(body, CRC_INIT))


def test_undecodable_frames_are_nacked_with_a_reason() -> None:
    board = Board("static", seed=0)
    host = Host(board)
    board.receive(_raw_frame(0x99, 7, b""))  # a type no board knows
    board.receive(_raw_frame(int(MsgType.HEARTBEAT), 8, b"\x00\x00\x00"))  # 3 bytes, not 4
    board.receive(_raw_frame(int(MsgType.MODE_COMMAND), 9, b"\x09"))  # no action 9
    acks = _acks(host.run())
    assert [(a.command_seq, a.reason) for a in acks] == [
        (7, NackReason.UNKNOWN_TYPE), (8, NackReason.BAD_LENGTH), (9, NackReason.BAD_VALUE)
    ]
    assert all(not a.ok for a in acks)


def test_mode_rules_and_reasons() -> None:
    board = Board("static", seed=0)
    host = Host(board)
    host.send(_angle((0.0, 0.0, 0.0)))
    assert _acks(host.run())[0].reason == NackReason.NOT_ARMED
    host.send(ModeCommand(ModeAction.ARM))
    msgs = host.run()
    assert _acks(msgs)[0].ok and board.mode == BoardMode.NEUTRAL
    assert any(isinstance(m, Status) and m.mode == BoardMode.NEUTRAL for m in msgs)
    host.send(_angle((1.0, 0.0, 0.0)))  # beyond the 45° roll limit
    assert _acks(host.run())[0].reason == NackReason.OUT_OF_RANGE
    host.send(SetParam(Param.SAMPLE_RATE_HZ, 2000.0))
    assert _acks(host.run())[0].reason == NackReason.BUSY
    host.send(SetParam(Param.TICK_HZ, 1.0), SetParam(0x7777, 1.0), DriftCorrection((0.1, 0, 0)))
    assert [a.reason for a in _acks(host.run())] == [
        NackReason.READ_ONLY, NackReason.UNKNOWN_PARAM, NackReason.OUT_OF_RANGE
    ]
    host.send(ModeCommand(ModeAction.EMERGENCY_STOP))
    host.run()
    assert board.mode == BoardMode.ESTOP and Fault.ESTOP in board.faults
    assert not board.engine.probe().motor.any()
    host.send(ModeCommand(ModeAction.ARM), _angle((0.0, 0.0, 0.0)), SetParam(Param.POS_KP_ROLL, 5))
    assert {a.reason for a in _acks(host.run())} == {NackReason.ESTOP_LATCHED}
    host.send(ModeCommand(ModeAction.CLEAR_FAULTS))
    host.run()
    assert board.mode == BoardMode.DISARMED and board.faults == Fault.NONE


def test_parameters_set_and_report_what_is_in_effect() -> None:
    board = Board("static", seed=0)
    host = Host(board)
    host.send(SetParam(Param.SAMPLE_RATE_HZ, 3000.0), GetParam(Param.ALL))
    msgs = host.run()
    reports = [m for m in msgs if isinstance(m, ParamReport)]
    assert reports[0].param == Param.SAMPLE_RATE_HZ
    assert math.isclose(reports[0].value, 1e6 / 333, rel_tol=1e-6)
    assert len(reports) == 1 + len(PARAM_SPECS)
    tel = [m for m in host.run(600) if isinstance(m, Telemetry)]
    assert int(tel[-1].samples["ticks"][1]) - int(tel[-1].samples["ticks"][0]) == 333
    host.send(SetParam(Param.RATE_KP_PITCH, 7.5), GetParam(Param.RATE_KP_PITCH))
    reports = [m for m in host.run() if isinstance(m, ParamReport)]
    assert [r.value for r in reports] == [7.5, 7.5]


def test_angle_setpoint_points_the_platform_and_drift_correction_applies() -> None:
    board = Board("static", seed=2)
    host = Host(board)
    host.send(ModeCommand(ModeAction.ARM), _angle((0.1, -0.05, 0.3)))
    for _ in range(10):
        host.send(Heartbeat(0))
        host.run(500)
    assert np.allclose(board.truth()["euler_rad"], (0.1, -0.05, 0.3), atol=0.01)
    drift = board.truth()["drift"]
    before = board.truth()["q"]
    host.send(DriftCorrection(tuple(float(d) for d in drift)))  # type: ignore[arg-type]
    for _ in range(10):
        host.send(Heartbeat(0))
        host.run(500)
    corrected = np.degrees(2 * np.arccos(min(1.0, abs(float(np.dot(before, board.truth()["q"]))))))
    assert corrected < 0.05  # uncorrected the platform would turn by |drift| * 1 s
    assert np.degrees(np.linalg.norm(drift)) * 1.0 > 3 * corrected


def test_heartbeat_loss_goes_to_neutral_and_latches_the_fault() -> None:
    board = Board("ship", seed=3)
    host = Host(board)
    host.send(ModeCommand(ModeAction.ARM), _angle((0.0, 0.0, 0.0)))
    msgs = host.run(2000)  # 0.4 s < 500 ms timeout
    assert board.mode == BoardMode.ANGLE
    msgs = host.run(1000)  # past 0.5 s without a command frame
    assert board.mode == BoardMode.NEUTRAL
    assert Fault.HEARTBEAT_LOST in board.faults
    status = [m for m in msgs if isinstance(m, Status)]
    lost = [s for s in status if s.mode == BoardMode.NEUTRAL and Fault.HEARTBEAT_LOST in s.faults]
    assert lost and lost[0].heartbeat_age_ms == 500  # the STATUS sent at the timeout
    assert 500 < board.status().heartbeat_age_ms < 700  # still counting, not "none yet"
    tel = [m for m in msgs if isinstance(m, Telemetry)][-1]
    assert tel.samples["status"][0] & (1 << 9) and tel.samples["status"][0] & (1 << 8)
    host.send(_angle((0.0, 0.0, 0.0)))
    assert _acks(host.run())[0].reason == NackReason.FAULT_ACTIVE
    host.run(2500)  # neutral: the gimbals go to zero relative to the base
    assert np.degrees(np.abs(board.truth()["gimbal_rad"])).max() < 0.2
    host.send(ModeCommand(ModeAction.CLEAR_FAULTS), _angle((0.0, 0.0, 0.0)))
    assert all(a.ok for a in _acks(host.run(100)))
    assert board.mode == BoardMode.ANGLE


def test_setpoint_ttl_expires_to_neutral() -> None:
    board = Board("static", seed=0)
    host = Host(board)
    host.send(ModeCommand(ModeAction.ARM), _angle((0.0, 0.0, 0.0), ttl=100))
    host.run(400)
    assert board.mode == BoardMode.ANGLE
    host.run(200)
    assert board.mode == BoardMode.NEUTRAL and Fault.SETPOINT_EXPIRED in board.faults


def test_angle_limit_stops_the_gimbal_and_latches_the_fault() -> None:
    """On a base tilted 30° in roll, holding the platform level needs -30° of roll gimbal;
    with ANGLE_LIMIT_ROLL = 20° the gimbal stops at the limit and says so."""
    board = Board("static", seed=4, base_roll_deg=30.0)
    host = Host(board)
    host.send(SetParam(Param.ANGLE_LIMIT_ROLL, math.radians(20.0)), ModeCommand(ModeAction.ARM),
              _angle((0.0, 0.0, 0.0)))
    msgs: list[object] = []
    for _ in range(8):
        host.send(Heartbeat(0))
        msgs += host.run(1000)
    roll = math.degrees(board.truth()["gimbal_rad"][0])
    assert -21.0 < roll < -19.0
    assert Fault.ANGLE_LIMIT in board.faults
    tel = [m for m in msgs if isinstance(m, Telemetry)][-1]
    assert tel.samples["status"][0] & (1 << 11)


@given(
    st.lists(command, min_size=1, max_size=8),
    st.lists(st.integers(1, 40), min_size=1, max_size=30),
    st.binary(max_size=40).filter(lambda b: b"\xa5" not in b),
)
@settings(max_examples=60, deadline=None)
def test_commands_split_anywhere_and_wrapped_in_garbage_are_each_acked_once(
    cmds: list[object], cuts: list[int], junk: bytes
) -> None:
    board = Board("static", seed=0)
    enc = Encoder()
    stream = b"".join(junk + enc.encode(c) for c in cmds) + junk  # type: ignore[arg-type]
    pos, i = 0, 0
    while pos < len(stream):
        step = cuts[i % len(cuts)]
        board.receive(stream[pos : pos + step])
        pos, i = pos + step, i + 1
    acks = _acks(Decoder().feed(board.step(10)))
    assert [a.command_seq for a in acks] == list(range(len(cmds)))


def test_protocol_parameter_defaults_are_the_boards_power_up_values() -> None:
    from protocol import PARAM_SPECS, axis_param
    from simulator.models import ServoConfig

    servo = ServoConfig()
    for group, values in (
        ("RATE_KP", servo.rate_kp),
        ("RATE_KI", servo.rate_ki),
        ("POS_KP", servo.pos_kp),
        ("POS_KI", servo.pos_ki),
        ("TORQUE_LIMIT", servo.torque_limit_nm),
        ("RATE_LIMIT", servo.rate_limit_rad_s),
        ("ANGLE_LIMIT", servo.angle_limit_rad),
    ):
        for axis, value in enumerate(values):
            assert PARAM_SPECS[axis_param(group, axis)].default == pytest.approx(value), group


def _armed_run(board: Board, seconds: int, poke_status: bool = False) -> tuple[bytes, list[Status]]:
    """Arm, heartbeat every 100 ms for `seconds`; the telemetry sample bytes and the STATUS."""
    host = Host(board)
    host.send(ModeCommand(ModeAction.ARM))
    samples, status = [], []
    for i in range(seconds * 10):
        host.send(Heartbeat(i))
        if poke_status:  # asking for STATUS or housekeeping must change nothing
            for _ in range(3):
                board.status()
                board.housekeeping()
        for m in host.run(500):
            if isinstance(m, Telemetry):
                samples.append(m.samples.tobytes())
            elif isinstance(m, Status):
                status.append(m)
    return b"".join(samples), status


def test_status_reports_plausible_supply_temperature_and_no_overruns() -> None:
    telemetry, status = _armed_run(Board("ship", seed=3), 20)
    supply = np.array([s.supply_v for s in status])
    temperature = np.array([s.temperature_c for s in status])
    assert len(status) >= 200
    # supply: near 24 V, noisy (not a constant), never out of range
    assert np.all((supply > 23.0) & (supply < 25.0))
    assert 0.002 < np.std(np.diff(supply)) < 0.05
    # temperature: warming slowly from ambient, no jumps larger than the sensor noise allows
    assert 20.0 < temperature[0] < 30.0
    assert temperature[-20:].mean() - temperature[:20].mean() > 0.2
    assert np.max(np.abs(np.diff(temperature))) < 0.3
    # loop overruns: the emulated control cycle cannot overrun (docs/simulator.md)
    assert all(s.loop_overruns == 0 for s in status)
    assert all(not s.faults & (Fault.SUPPLY | Fault.OVERTEMP | Fault.LOOP_OVERRUN) for s in status)
    # status() is an observer: same answer twice, and the sensor stream does not depend on it
    board = Board("ship", seed=3)
    assert board.status() == board.status()
    poked, poked_status = _armed_run(board, 20, poke_status=True)
    assert poked == telemetry and poked_status == status
    # each seed is its own unit
    assert Board("ship", seed=4).housekeeping()[0] != Board("ship", seed=3).housekeeping()[0]


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"batch": 0}, "batch"),
        ({"batch": 33}, "batch"),
        ({"rate_hz": 0.0}, "rate_hz"),
        ({"rate_hz": float("nan")}, "rate_hz"),
        ({"seed": -1}, "seed"),
        ({"scenario": "nope"}, "unknown scenario"),
    ],
)
def test_bad_board_arguments_are_scenario_errors(kwargs: dict[str, object], message: str) -> None:
    from simulator import ScenarioError

    with pytest.raises(ScenarioError, match=message):
        Board(**kwargs)  # type: ignore[arg-type]


def test_stepping_frame_by_frame_gives_the_same_samples_as_one_long_step() -> None:
    """The live board steps one 2 ms frame at a time and slices base motion evaluated ahead;
    that must be a pure saving: the same bytes as stepping the whole span at once (ship:
    every motion term is non-zero)."""
    whole, framewise = Board("ship", seed=3), Board("ship", seed=3)
    long = whole.step(1234)
    parts = b"".join(framewise.step(n) for n in [10] * 100 + [7, 3, 1, 200, 23])
    assert parts == long and len(long) > 0
