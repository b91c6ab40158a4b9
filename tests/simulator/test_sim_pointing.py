"""The board's side of pointing: the TORQUE_LIMIT fault only on real saturation, and the
ATTITUDE_REFERENCE and GYRO_CALIBRATION commands (docs/protocol.md §8.7, §8.8) on the emulated
board, through real bytes.

Bounds are the ones docs/simulator.md states (firmware steps 6 and 7).
"""

from __future__ import annotations

import math

import numpy as np

from estimator import quaternion as quat
from estimator.tilt import tilt_angle
from gateway.lockframe import lock_frame_euler
from protocol import (
    Ack,
    AttitudeReference,
    AxisSetpoint,
    Decoder,
    DriftCorrection,
    Encoder,
    Fault,
    GyroCalibration,
    Heartbeat,
    ModeAction,
    ModeCommand,
    NackReason,
    Setpoint,
    SetpointMode,
    Telemetry,
)
from simulator import Board, GimbalModel, GyroModel
from simulator import _kernels as k
from simulator.board import REFERENCE_HISTORY

DRIFT_FREE = GyroModel(bias_sigma_dps=0.0, bias_instability_dps=0.0)
CHUNK = 250  # 50 ms at 5 kHz, heartbeats in between


class Host:
    """Bytes both ways, as the gateway would send them."""

    def __init__(self, board: Board) -> None:
        self.board = board
        self.encoder = Encoder()
        self.decoder = Decoder()
        self.acks: list[Ack] = []
        self.frame_ends: list[int] = []  # ticks of the last sample of every frame received
        self.longest_clip = np.zeros(3)  # s, per axis, unbroken |motor| at full scale
        self._clip = np.zeros(3)

    def send(self, command: object) -> Ack:
        self.board.receive(self.encoder.encode(command))
        for msg in self.decoder.feed(self.board.take_output()):
            if isinstance(msg, Ack):
                self.acks.append(msg)
        return self.acks[-1]

    def run(self, seconds: float) -> None:
        for _ in range(round(seconds * self.board.rate_hz / CHUNK)):
            self.board.receive(self.encoder.encode(Heartbeat(0)))
            for msg in self.decoder.feed(self.board.step(CHUNK)):
                if isinstance(msg, Telemetry):
                    self.frame_ends.append(int(msg.samples["ticks"][-1]))
            full = np.abs(self.board._last.motor) >= 32767 if self.board._last else None
            assert full is not None
            for row in full:
                self._clip = np.where(row, self._clip + 1.0 / self.board.rate_hz, 0.0)
                self.longest_clip = np.maximum(self.longest_clip, self._clip)


def _lock(target_deg: tuple[float, float, float]) -> Setpoint:
    return Setpoint(
        SetpointMode.ANGLE, tuple(AxisSetpoint(math.radians(t), True) for t in target_deg)  # type: ignore[arg-type]
    )


def _armed(**params: object) -> Host:
    host = Host(Board("static", seed=3, **params))
    assert host.send(ModeCommand(ModeAction.ARM)).ok
    host.run(0.2)
    assert host.send(_lock((0.0, 0.0, 0.0))).ok
    host.run(0.5)
    return host


def test_a_ten_degree_step_in_lock_completes_without_a_torque_fault() -> None:
    for axis in range(3):
        target = [0.0, 0.0, 0.0]
        target[axis] = 10.0
        host = _armed(gyro=DRIFT_FREE)
        assert host.send(_lock((target[0], target[1], target[2]))).ok
        host.run(1.5)
        angle = np.degrees(host.board.truth()["euler_rad"])
        assert abs(angle[axis] - 10.0) < 0.1, (axis, angle)  # the step completed
        assert host.longest_clip[axis] > 0.0  # the motor did clip while it accelerated
        assert host.board.faults == Fault.NONE, (axis, host.board.faults)


def test_a_blocked_gimbal_still_raises_torque_limit() -> None:
    # Coulomb friction of 50 N·m on the roll bearing: the 2 N·m motor cannot move it
    host = _armed(gyro=DRIFT_FREE, gimbal=GimbalModel(coulomb_nm=(50.0, 0.04, 0.03)))
    assert host.board.faults == Fault.NONE
    assert host.send(_lock((10.0, 0.0, 0.0))).ok
    host.run(0.3)  # clipped, but not yet for 0.5 s
    assert Fault.TORQUE_LIMIT not in host.board.faults
    host.run(0.5)
    assert Fault.TORQUE_LIMIT in host.board.faults
    assert abs(math.degrees(host.board.truth()["gimbal_rad"][0])) < 0.01  # it never moved


def test_an_attitude_reference_moves_the_board_estimate_and_a_retry_changes_nothing() -> None:
    host = _armed()
    board = host.board
    tick = host.frame_ends[-1]
    q_then = board._history_q[np.flatnonzero(board._history_ticks == tick)[-1]].copy()
    offset = quat.from_euler(np.radians([1.0, -2.0, 3.0]))
    q_ref = quat.multiply(offset, q_then)
    before = board.engine.state[k.S_QEST : k.S_QEST + 4].copy()
    ref = AttitudeReference(ticks=tick, q=tuple(float(x) for x in q_ref))  # type: ignore[arg-type]
    assert host.send(ref).ok
    after = board.engine.state[k.S_QEST : k.S_QEST + 4].copy()
    turned = quat.multiply(after, quat.conjugate(before))
    assert math.degrees(quat.angle_between(turned, offset)) < 1e-6
    assert host.send(ref).ok  # a retry: the history turned with the estimate
    again = board.engine.state[k.S_QEST : k.S_QEST + 4]
    assert math.degrees(quat.angle_between(again, after)) < 1e-6
    assert board.references_applied == 2


def test_an_attitude_reference_for_an_unknown_sample_or_a_non_unit_quaternion_is_refused() -> None:
    host = _armed()
    board = host.board
    estimate = board.engine.state[k.S_QEST : k.S_QEST + 4].copy()
    not_a_frame_end = host.frame_ends[-1] - 200  # the sample before: not the last of a frame
    too_old = host.frame_ends[-REFERENCE_HISTORY - 1]
    for ticks, q in [
        (not_a_frame_end, (1.0, 0.0, 0.0, 0.0)),
        (too_old, (1.0, 0.0, 0.0, 0.0)),
        (host.frame_ends[-1], (1.01, 0.0, 0.0, 0.0)),
    ]:
        ack = host.send(AttitudeReference(ticks=ticks, q=q))
        assert not ack.ok and ack.reason == NackReason.OUT_OF_RANGE, (ticks, q)
    assert np.array_equal(board.engine.state[k.S_QEST : k.S_QEST + 4], estimate)
    assert board.references_applied == 0


def test_a_tilt_only_reference_levels_the_estimate_and_keeps_its_azimuth() -> None:
    host = _armed()
    board = host.board
    tick = host.frame_ends[-1]
    q_then = board._history_q[np.flatnonzero(board._history_ticks == tick)[-1]].copy()
    offset = quat.from_euler(np.radians([1.5, -1.0, 40.0]))  # tilt and a 40° heading error
    q_ref = quat.multiply(offset, q_then)
    before = board.engine.state[k.S_QEST : k.S_QEST + 4].copy()
    ref = AttitudeReference(ticks=tick, q=tuple(float(x) for x in q_ref), tilt_only=True)  # type: ignore[arg-type]
    assert host.send(ref).ok
    after = board.engine.state[k.S_QEST : k.S_QEST + 4].copy()
    # the vertical is the reference's: the same tilt as turning by the whole offset would give
    want = quat.multiply(offset, before)
    assert math.degrees(float(tilt_angle(after, want))) < 1e-6
    # and the azimuth moved by no more than the tilt's coupling, not by 40°
    moved = quat.multiply(after, quat.conjugate(before))
    assert abs(math.degrees(quat.to_euler(moved)[2])) < 0.1


def _heading_off_board(heading_error_deg: float) -> Host:
    """An armed board whose own estimate is off by a pure heading error (a full reference
    turned about Up), as its vertical gyro's drift leaves it on a base that does not turn."""
    host = _armed(gyro=DRIFT_FREE)
    board = host.board
    tick = host.frame_ends[-1]
    q_then = board._history_q[np.flatnonzero(board._history_ticks == tick)[-1]].copy()
    q_ref = quat.multiply(quat.from_euler(np.radians([0.0, 0.0, heading_error_deg])), q_then)
    assert host.send(AttitudeReference(ticks=tick, q=tuple(float(x) for x in q_ref))).ok  # type: ignore[arg-type]
    return host


def test_a_locked_lean_with_a_followed_azimuth_is_relative_to_the_base_heading() -> None:
    # docs/protocol.md §8.1, the lock frame: with the azimuth followed, pitch 10° leans the
    # table relative to the base's heading, whatever the board's heading error
    host = _heading_off_board(30.0)
    axes = (AxisSetpoint(0.0, True), AxisSetpoint(math.radians(10.0), True),
            AxisSetpoint(math.radians(25.0), False))
    assert host.send(Setpoint(SetpointMode.ANGLE, axes)).ok
    host.run(2.0)
    truth = host.board.truth()
    euler, _ = lock_frame_euler(truth["q"], truth["gimbal_rad"], False)
    assert np.allclose(np.degrees(euler[:2]), [0.0, 10.0], atol=0.05), np.degrees(euler)
    # the static base is level: the lean is the gimbals' own
    assert np.allclose(np.degrees(truth["gimbal_rad"]), [0.0, 10.0, 25.0], atol=0.1)
    # with the azimuth locked the lean is about East/North, and the board's 30° heading error
    # turns it: the true roll is off by about 10°·sin 30°
    host = _heading_off_board(30.0)
    assert host.send(_lock((0.0, 10.0, 0.0))).ok
    host.run(2.0)
    roll, pitch, _ = np.degrees(host.board.truth()["euler_rad"])
    assert abs(roll) > 4.0 and abs(pitch - 10.0) > 0.5, (roll, pitch)


def _board_tilt_after(seconds: float, calibrate: bool) -> float:
    """The board's own tilt error (deg) after ``seconds`` on the turntable (300 °/s), its
    turn-on bias removed by a DRIFT_CORRECTION and, with ``calibrate``, its true scale and
    misalignment sent as a GYRO_CALIBRATION."""
    host = Host(Board("turntable", seed=1))
    gyros = host.board.engine.gyros
    assert host.send(DriftCorrection(tuple(float(b) for b in gyros.bias))).ok  # type: ignore[arg-type]
    if calibrate:
        dm = (gyros.m - np.eye(3)).reshape(-1)
        assert host.send(GyroCalibration(tuple(float(v) for v in dm))).ok  # type: ignore[arg-type]
    host.run(seconds)
    truth = host.board.truth()
    return math.degrees(float(tilt_angle(truth["board_q"], truth["q"])))


def test_a_gyro_calibration_keeps_the_boards_vertical_on_a_fast_turntable() -> None:
    # 1 mrad of misalignment at 150 °/s tilts the board's vertical by 0.15 °/s; with the
    # unit's δM the board integrates what the gyros really measured (the Gauss-Markov drift,
    # 0.005 °/s, and the g-sensitivity remain: a few hundredths of a degree in 8 s)
    seconds = 8.0  # up the table's steps to 150 °/s
    nominal = _board_tilt_after(seconds, calibrate=False)
    calibrated = _board_tilt_after(seconds, calibrate=True)
    assert nominal > 0.15, nominal
    assert calibrated < 0.25 * nominal, (calibrated, nominal)


def test_a_gyro_calibration_out_of_range_is_refused_and_changes_nothing() -> None:
    host = _armed()
    engine = host.board.engine
    good = (0.001, 0.0, 0.0, 0.0, -0.002, 0.0005, 0.0, 0.0, 0.0)
    assert host.send(GyroCalibration(good)).ok
    expected = np.linalg.inv(np.eye(3) + np.reshape(good, (3, 3)))
    assert np.allclose(engine.gyro_correction, expected, rtol=0, atol=1e-12)
    too_big = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.031)  # the wire carries it, §8.8 not
    ack = host.send(GyroCalibration(too_big))
    assert not ack.ok and ack.reason == NackReason.OUT_OF_RANGE
    assert np.allclose(engine.gyro_correction, expected, rtol=0, atol=1e-12)
    assert host.send(GyroCalibration((0.0,) * 9)).ok  # type: ignore[arg-type]
    assert np.array_equal(engine.gyro_correction, np.eye(3))  # nominal again
