"""The emulated F2812 board: bytes in, bytes out, through the protocol's encoder and decoder only.

`Board` wraps an `Engine` (plant, sensors and servo firmware) with the board's command handling
of docs/protocol.md §9: every host frame with a good CRC gets exactly one Ack (or Nack with a
reason) before anything it causes; modes and arming follow the mode-rules table; heartbeat loss
while armed drops the board to the safe mode NEUTRAL and latches Fault.HEARTBEAT_LOST; setpoint
ttl, parameter table, drift correction, attitude reference (§8.7), gyro calibration (§8.8).
Telemetry batches carry board ticks and the real 16-bit sequence counter; STATUS goes out at
STATUS_RATE_HZ and after every mode change.

The board's clock is its sample count: `step(n)` advances n samples and returns the frames they
produced. Pacing to the wall clock is the transports' job. The truth (`truth()`) never goes on
the wire.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt

from estimator import quaternion as quat
from protocol import (
    DRIFT_LIMIT_RAD_S,
    GYRO_CORRECTION_LIMIT,
    PARAM_SPECS,
    SAMPLE_DTYPE,
    Ack,
    AckResult,
    AttitudeReference,
    BoardMode,
    Decoder,
    DriftCorrection,
    Encoder,
    Fault,
    GetParam,
    GyroCalibration,
    Heartbeat,
    ModeAction,
    ModeCommand,
    MsgType,
    NackReason,
    Param,
    ParamReport,
    Rejected,
    SetParam,
    Setpoint,
    SetpointMode,
    Status,
    Telemetry,
    raw,
)
from protocol.messages import UPTIME_MAX_MS
from protocol.wire import BOARD_MAX_PAYLOAD
from simulator import _kernels as k
from simulator.engine import Block, Engine
from simulator.errors import ScenarioError
from simulator.scenarios import make_scenario

__all__ = ["FIRMWARE_VERSION", "REFERENCE_HISTORY", "Board"]

FIRMWARE_VERSION = (0, 1, 0)

# Board housekeeping as STATUS reports it (docs/simulator.md, "The emulated board on the wire").
# Nothing here feeds back into the plant or the sensors.
_SUPPLY_NOMINAL_V = 24.0
_SUPPLY_UNIT_SIGMA_V = 0.05  # this unit's regulator set point, drawn once per seed
_SUPPLY_DROP_V = 0.3  # sag at full torque on all three motors (source and cable resistance)
_SUPPLY_NOISE_V = 0.008  # ripple and ADC noise of the supply monitor, rms
_AMBIENT_C = 25.0
_SELF_HEATING_C = 13.5  # board temperature rise in its enclosure once warm
_WARM_UP_S = 600.0  # thermal time constant of the enclosure
_WANDER_C = 0.3  # slow ambient wander, amplitude
_WANDER_PERIODS_S = (1800.0, 700.0, 290.0)
_TEMPERATURE_NOISE_C = 0.03  # sensor noise, rms
_HOUSEKEEPING_STREAM = 0x484B  # separates these draws from the engine's random streams
# ATTITUDE_REFERENCE (docs/protocol.md §8.7): the board's estimate at the last sample of each
# of this many telemetry frames, and how far from unit length a reference may be
REFERENCE_HISTORY = 256
_REFERENCE_NORM_TOLERANCE = 1e-3

_MODE_NAMES = {
    k.MODE_DISARMED: BoardMode.DISARMED,
    k.MODE_STOW: BoardMode.STOW,
    k.MODE_NEUTRAL: BoardMode.NEUTRAL,
    k.MODE_ANGLE: BoardMode.ANGLE,
    k.MODE_RATE: BoardMode.RATE,
    k.MODE_ESTOP: BoardMode.ESTOP,
}
_SETPOINT_MODES = {
    SetpointMode.STOW: "stow",
    SetpointMode.NEUTRAL: "neutral",
    SetpointMode.ANGLE: "angle",
    SetpointMode.RATE: "rate",
}
_ARMED_MODES = (k.MODE_STOW, k.MODE_NEUTRAL, k.MODE_ANGLE, k.MODE_RATE)
_AXIS_ROWS = {
    "RATE_KP": k.C_RATE_KP,
    "RATE_KI": k.C_RATE_KI,
    "POS_KP": k.C_POS_KP,
    "POS_KI": k.C_POS_KI,
    "ANGLE_LIMIT": k.C_ANGLE_LIMIT,
    "RATE_LIMIT": k.C_RATE_LIMIT,
    "TORQUE_LIMIT": k.C_TORQUE_LIMIT,
}
_COMMAND_TYPES = {
    Setpoint: MsgType.SETPOINT,
    SetParam: MsgType.SET_PARAM,
    GetParam: MsgType.GET_PARAM,
    Heartbeat: MsgType.HEARTBEAT,
    DriftCorrection: MsgType.DRIFT_CORRECTION,
    ModeCommand: MsgType.MODE_COMMAND,
    AttitudeReference: MsgType.ATTITUDE_REFERENCE,
    GyroCalibration: MsgType.GYRO_CALIBRATION,
}
_SATURATION_FAULTS = (
    (k.FLAG_GYRO_SAT, Fault.GYRO_SATURATED),
    (k.FLAG_ACC_SAT, Fault.ACC_SATURATED),
    (k.FLAG_TORQUE_FAULT, Fault.TORQUE_LIMIT),
    (k.FLAG_ANGLE_LIMIT, Fault.ANGLE_LIMIT),
)


def _split_param(param: Param) -> tuple[str, int] | None:
    """Param.RATE_KP_PITCH -> ("RATE_KP", 1); None for non-axis parameters."""
    for group in _AXIS_ROWS:
        for axis, name in enumerate(("ROLL", "PITCH", "AZIMUTH")):
            if param.name == f"{group}_{name}":
                return group, axis
    return None


class Board:
    """The emulated board on a scenario's base.

    scenario, **params: see simulator.SCENARIOS (the scenario's `mode` is ignored: a board
    powers up DISARMED and waits for ARM); seed: the unit and its noise; rate_hz: initial
    SAMPLE_RATE_HZ; batch: initial BATCH_SIZE.
    """

    def __init__(
        self,
        scenario: str = "static",
        seed: int = 0,
        rate_hz: float = 5000.0,
        batch: int = 10,
        **params: Any,
    ) -> None:
        params.pop("mode", None)
        self.scenario = scenario
        self._params = make_scenario(scenario, mode="disarmed", **params)
        batch_spec = PARAM_SPECS[Param.BATCH_SIZE]
        if not batch_spec.accepts(batch):
            raise ScenarioError(
                f"batch must be a whole number in {batch_spec.minimum:.0f}.."
                f"{batch_spec.maximum:.0f}, got {batch!r}"
            )
        if not (math.isfinite(rate_hz) and 0 < rate_hz <= raw.BOARD_TICK_HZ):
            raise ScenarioError(f"rate_hz must be in (0, {raw.BOARD_TICK_HZ}] Hz, got {rate_hz!r}")
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise ScenarioError(f"seed must be a whole number >= 0, got {seed!r}")
        period = round(raw.BOARD_TICK_HZ / rate_hz)
        self._ticks_per_sample = period
        self.engine = Engine(self._params, seed, raw.BOARD_TICK_HZ / period)
        self.seed = seed
        self.batch = int(batch)
        self.decoder = Decoder(
            report_rejected=True, max_payload=BOARD_MAX_PAYLOAD, receiver="board"
        )
        self.encoder = Encoder()
        self.faults = Fault.NONE
        self.status_rate_hz = int(self._params.servo.status_rate_hz)
        self.heartbeat_timeout_ms = int(self._params.servo.heartbeat_timeout_ms)
        self._tick0 = 0  # ticks at sample_index 0 of the current engine
        self._index0 = 0  # board samples before the current engine (rate changes)
        self._last_command_sample: int | None = None
        self._heartbeat_watch = False  # armed by every command, disarmed by a timeout
        self._ttl_deadline: int | None = None  # board sample index
        self._next_status = 0
        self._out = bytearray()
        self._fifo = np.zeros(0, dtype=SAMPLE_DTYPE)
        self._fifo_flags = np.zeros(0, dtype=np.uint16)
        self._fifo_board_q = np.zeros((0, 4))
        # ring of (ticks, board attitude) at the last sample of each frame sent
        self._history_ticks = np.zeros(REFERENCE_HISTORY, dtype=np.int64)
        self._history_q = np.zeros((REFERENCE_HISTORY, 4))
        self._history_len = 0
        self._history_next = 0
        self.references_applied = 0
        self._last: Block | None = None
        self._truth_rows: list[tuple[npt.NDArray[np.float64], ...]] | None = None
        self.commands_received = 0
        # Housekeeping has its own generator, so sensor data stay identical for a seed.
        unit = np.random.default_rng([self.seed, _HOUSEKEEPING_STREAM])
        self._supply_set_v = _SUPPLY_NOMINAL_V + _SUPPLY_UNIT_SIGMA_V * unit.standard_normal()
        self._wander_phase = unit.uniform(0.0, 2.0 * math.pi, len(_WANDER_PERIODS_S))

    # --- clock -------------------------------------------------------------------------------
    @property
    def samples(self) -> int:
        """Samples since power-up."""
        return self._index0 + self.engine.sample_index

    @property
    def rate_hz(self) -> float:
        return self.engine.rate_hz

    @property
    def samples_to_next_frame(self) -> int:
        """Samples still to take before the next telemetry frame is full (1..batch)."""
        return self.batch - len(self._fifo)

    @property
    def ticks(self) -> int:
        """Board ticks (u32, wrapping) of the next sample."""
        return (self._tick0 + self.engine.sample_index * self._ticks_per_sample) & 0xFFFFFFFF

    @property
    def mode(self) -> BoardMode:
        return _MODE_NAMES[self.engine.mode]

    @property
    def armed(self) -> bool:
        return self.engine.mode in _ARMED_MODES

    def _ms_to_samples(self, ms: float) -> int:
        return max(1, math.ceil(ms * 1e-3 * self.rate_hz))

    def __repr__(self) -> str:
        return (
            f"Board(scenario={self.scenario!r}, seed={self.seed}, mode={self.mode.name}, "
            f"faults={self.faults!r}, samples={self.samples}, rate_hz={self.rate_hz:g}, "
            f"batch={self.batch}, tx_seq={self.encoder.next_seq})"
        )

    # --- host -> board -------------------------------------------------------------------------
    def receive(self, data: bytes) -> None:
        """Feed host->board bytes. Each complete command is handled now; its Ack (and any
        report or status it causes) is queued for the next `step` or `take_output`."""
        for msg in self.decoder.feed(data):
            self._handle(msg)

    def take_output(self) -> bytes:
        """Frames queued since the last call (acks, reports, status), without stepping."""
        out = bytes(self._out)
        self._out.clear()
        return out

    def _send(self, msg: Any) -> None:
        self._out += self.encoder.encode(msg)

    def _ack(self, msg_type: int, seq: int, reason: NackReason = NackReason.OK) -> None:
        ok = reason == NackReason.OK
        self._send(
            Ack(
                command_type=msg_type,
                command_seq=seq,
                result=AckResult.ACK if ok else AckResult.NACK,
                reason=reason,
            )
        )

    def _handle(self, msg: Any) -> None:
        self.commands_received += 1
        self._last_command_sample = self.samples  # every command frame resets the timer
        self._heartbeat_watch = True
        if isinstance(msg, Rejected):
            self._ack(msg.msg_type, msg.seq, msg.reason)
            return
        msg_type = _COMMAND_TYPES.get(type(msg))
        if msg_type is None:  # a board->host message sent to the board
            wire_type = {Telemetry: MsgType.TELEMETRY, Status: MsgType.STATUS,
                         Ack: MsgType.ACK, ParamReport: MsgType.PARAM_REPORT}[type(msg)]
            self._ack(wire_type, msg.seq, NackReason.UNKNOWN_TYPE)
            return
        mode_before = self.engine.mode
        follow_up: list[Any] = []
        if isinstance(msg, Heartbeat):
            reason = NackReason.OK
        elif isinstance(msg, ModeCommand):
            reason = self._mode_command(msg.action)
        elif isinstance(msg, Setpoint):
            reason = self._setpoint(msg)
        elif isinstance(msg, SetParam):
            reason = self._set_param(msg, follow_up)
        elif isinstance(msg, GetParam):
            reason = self._get_param(msg, follow_up)
        elif isinstance(msg, AttitudeReference):
            reason = self._reference(msg)
        elif isinstance(msg, GyroCalibration):
            reason = self._gyro_calibration(msg)
        else:  # DriftCorrection
            reason = self._drift(msg)
        self._ack(msg_type, msg.seq, reason)
        for report in follow_up:
            self._send(report)
        if self.engine.mode != mode_before:
            self._send(self.status())

    def _mode_command(self, action: ModeAction) -> NackReason:
        mode = self.engine.mode
        if action == ModeAction.ARM:
            if mode == k.MODE_ESTOP:
                return NackReason.ESTOP_LATCHED
            if mode == k.MODE_DISARMED:
                self.engine.set_setpoint("neutral")
        elif action == ModeAction.DISARM:
            if mode != k.MODE_ESTOP:
                self.engine.set_setpoint("disarmed")
            self._ttl_deadline = None
        elif action == ModeAction.EMERGENCY_STOP:
            self.engine.set_setpoint("estop")
            self.faults |= Fault.ESTOP
            self._ttl_deadline = None
        else:  # CLEAR_FAULTS: every latched fault whose condition has gone (all of them here)
            self.faults = Fault.NONE
            if mode == k.MODE_ESTOP:
                self.engine.set_setpoint("disarmed")  # the simulated ESTOP input is released
        return NackReason.OK

    def _setpoint(self, msg: Setpoint) -> NackReason:
        mode = self.engine.mode
        if mode == k.MODE_ESTOP:
            return NackReason.ESTOP_LATCHED
        if mode == k.MODE_DISARMED:
            return NackReason.NOT_ARMED
        if Fault.HEARTBEAT_LOST in self.faults and msg.mode != SetpointMode.NEUTRAL:
            return NackReason.FAULT_ACTIVE
        ctl = self.engine.ctl
        targets = [a.target for a in msg.axes]
        if msg.mode == SetpointMode.ANGLE:
            for i in range(3):
                lim = ctl[k.C_ANGLE_LIMIT, i]
                if i == 2 and lim == 0.0:
                    targets[i] = math.remainder(targets[i], 2.0 * math.pi)
                elif abs(targets[i]) > lim:
                    return NackReason.OUT_OF_RANGE
        elif msg.mode == SetpointMode.RATE and any(
            abs(targets[i]) > ctl[k.C_RATE_LIMIT, i] for i in range(3)
        ):
            return NackReason.OUT_OF_RANGE
        lock = tuple(bool(a.lock) for a in msg.axes)
        self.engine.set_setpoint(
            _SETPOINT_MODES[msg.mode], (targets[0], targets[1], targets[2]),
            (lock[0], lock[1], lock[2]),
        )
        self._ttl_deadline = (
            self.samples + self._ms_to_samples(msg.ttl_ms) if msg.ttl_ms > 0 else None
        )
        return NackReason.OK

    def param_value(self, param: Param) -> float:
        """The value in effect of a parameter."""
        axis = _split_param(param)
        if axis is not None:
            return float(self.engine.ctl[_AXIS_ROWS[axis[0]], axis[1]])
        values = {
            Param.SAMPLE_RATE_HZ: raw.BOARD_TICK_HZ / self._ticks_per_sample,
            Param.BATCH_SIZE: self.batch,
            Param.STATUS_RATE_HZ: self.status_rate_hz,
            Param.HEARTBEAT_TIMEOUT_MS: self.heartbeat_timeout_ms,
            Param.TICK_HZ: raw.BOARD_TICK_HZ,
        }
        return float(values[param])

    def _set_param(self, msg: SetParam, follow_up: list[Any]) -> NackReason:
        if self.engine.mode == k.MODE_ESTOP:
            return NackReason.ESTOP_LATCHED
        try:
            param = Param(msg.param)
        except ValueError:
            return NackReason.UNKNOWN_PARAM
        spec = PARAM_SPECS.get(param)
        if spec is None or not spec.writable:
            return NackReason.READ_ONLY
        value = float(msg.value)
        if not spec.accepts(value):
            return NackReason.OUT_OF_RANGE
        sampling = param in (Param.SAMPLE_RATE_HZ, Param.BATCH_SIZE)
        if sampling and self.engine.mode != k.MODE_DISARMED:
            return NackReason.BUSY
        axis = _split_param(param)
        if axis is not None:
            self.engine.ctl[_AXIS_ROWS[axis[0]], axis[1]] = value
        elif param == Param.SAMPLE_RATE_HZ:
            self._change_rate(value, follow_up)
        elif param == Param.BATCH_SIZE:
            self._flush_partial_batch(follow_up)
            self.batch = int(value)
        elif param == Param.STATUS_RATE_HZ:
            self.status_rate_hz = int(value)
        elif param == Param.HEARTBEAT_TIMEOUT_MS:
            self.heartbeat_timeout_ms = int(value)
        follow_up.append(ParamReport(param, self.param_value(param)))
        return NackReason.OK

    def _get_param(self, msg: GetParam, follow_up: list[Any]) -> NackReason:
        if msg.param == Param.ALL:
            follow_up.extend(ParamReport(p, self.param_value(p)) for p in PARAM_SPECS)
            return NackReason.OK
        try:
            param = Param(msg.param)
        except ValueError:
            return NackReason.UNKNOWN_PARAM
        if param not in PARAM_SPECS:
            return NackReason.UNKNOWN_PARAM
        follow_up.append(ParamReport(param, self.param_value(param)))
        return NackReason.OK

    def _drift(self, msg: DriftCorrection) -> NackReason:
        drift = [float(d) for d in msg.drift]
        if any(not math.isfinite(d) or abs(d) > DRIFT_LIMIT_RAD_S for d in drift):
            return NackReason.OUT_OF_RANGE
        self.engine.drift_correction[:] = drift
        return NackReason.OK

    def _gyro_calibration(self, msg: GyroCalibration) -> NackReason:
        """docs/protocol.md §8.8: rates from now on C · (nominal − drift), C = (I + δM)⁻¹."""
        dm = np.asarray(msg.correction, dtype=np.float64)
        if dm.shape != (9,) or not np.all(np.isfinite(dm)):
            return NackReason.OUT_OF_RANGE
        if np.any(np.abs(dm) > GYRO_CORRECTION_LIMIT):
            return NackReason.OUT_OF_RANGE
        self.engine.gyro_correction[:] = np.linalg.inv(np.eye(3) + dm.reshape(3, 3))
        return NackReason.OK

    def _reference(self, msg: AttitudeReference) -> NackReason:
        """docs/protocol.md §8.7: turn the estimate by δ = q ⊗ q_b(ticks)*, history too."""
        q = np.asarray(msg.q, dtype=np.float64)
        norm = float(np.linalg.norm(q))
        if not (np.all(np.isfinite(q)) and abs(norm - 1.0) <= _REFERENCE_NORM_TOLERANCE):
            return NackReason.OUT_OF_RANGE
        held = self._history_ticks[: self._history_len]
        found = np.flatnonzero(held == int(msg.ticks))
        if len(found) == 0:
            return NackReason.OUT_OF_RANGE
        q_then = self._history_q[found[-1]]
        delta = quat.normalize(quat.multiply(q / norm, quat.conjugate(q_then)))
        if msg.tilt_only:
            # δ = twist ⊗ swing, twist about the reference vertical: apply the swing only
            twist = np.array([delta[0], 0.0, 0.0, delta[3]])
            if float(np.linalg.norm(twist)) > 1e-12:
                delta = quat.normalize(
                    quat.multiply(quat.conjugate(quat.normalize(twist)), delta)
                )
        st = self.engine.state
        st[k.S_QEST : k.S_QEST + 4] = quat.normalize(
            quat.multiply(delta, st[k.S_QEST : k.S_QEST + 4])
        )
        n = self._history_len
        self._history_q[:n] = quat.normalize(quat.multiply(delta, self._history_q[:n]))
        if len(self._fifo_board_q):
            self._fifo_board_q = quat.normalize(quat.multiply(delta, self._fifo_board_q))
        self.references_applied += 1
        return NackReason.OK

    def _remember(self, ticks: int, board_q: npt.NDArray[np.float64]) -> None:
        """The board's attitude at the last sample of a frame just sent."""
        i = self._history_next
        self._history_ticks[i] = ticks
        self._history_q[i] = board_q
        self._history_next = (i + 1) % REFERENCE_HISTORY
        self._history_len = min(self._history_len + 1, REFERENCE_HISTORY)

    def _change_rate(self, rate_hz: float, follow_up: list[Any]) -> None:
        """A new sample period (DISARMED only): the same unit and physical state continue at
        the new rate; ticks keep counting."""
        self._flush_partial_batch(follow_up)
        old = self.engine
        period = round(raw.BOARD_TICK_HZ / rate_hz)
        new = Engine(self._params, self.seed, raw.BOARD_TICK_HZ / period)
        new.time_offset_s = old.time_s + old.time_offset_s
        new.state[:] = old.state
        new.ctl[:] = old.ctl
        new.drift_correction[:] = old.drift_correction
        new.gyro_correction[:] = old.gyro_correction
        new.mode = old.mode
        # The same unit keeps its noise history: continue the old generator instead of
        # replaying the power-up sequence of the seed.
        new._noise = old._noise
        self._tick0 = self.ticks
        self._index0 = self.samples
        self._ticks_per_sample = period
        self.engine = new
        self._next_status = self.samples

    def _flush_partial_batch(self, follow_up: list[Any]) -> None:
        """The samples taken so far as a short frame, sent after the command's ack (the
        ack comes before everything a command causes)."""
        if len(self._fifo):
            follow_up.append(self._frame(self._fifo, self._fifo_flags))
            self._remember(int(self._fifo["ticks"][-1]), self._fifo_board_q[-1])
            self._fifo = self._fifo[:0]
            self._fifo_flags = self._fifo_flags[:0]
            self._fifo_board_q = self._fifo_board_q[:0]

    # --- board -> host -----------------------------------------------------------------------
    @property
    def time_s(self) -> float:
        """Board time since power-up, s (the sample clock, across sample-rate changes)."""
        return self.engine.time_offset_s + self.engine.time_s

    def housekeeping(self) -> tuple[float, float]:
        """(supply_v, temperature_c) as the board's monitors read them now.

        A pure function of the seed, the board time and the latest motor load: asking twice
        gives the same values, and the draws never touch the engine's random streams. Supply:
        this unit's set point, minus a sag proportional to the mean motor load, plus noise.
        Temperature: warming from ambient with a 10-minute time constant towards ambient +
        13.5 °C, a slow wander of ±0.3 °C, plus sensor noise.
        """
        noise = np.random.default_rng([self.seed, _HOUSEKEEPING_STREAM, self.samples])
        supply_noise, temperature_noise = noise.standard_normal(2)
        load = 0.0
        if self._last is not None and self.armed:
            load = float(np.abs(self._last.motor[-min(len(self._last.motor), 500):]).mean())
            load /= raw.MOTOR_FULL_SCALE
        supply = self._supply_set_v - _SUPPLY_DROP_V * load + _SUPPLY_NOISE_V * supply_noise
        t = self.time_s
        wander = sum(
            math.sin(2.0 * math.pi * t / period + phase)
            for period, phase in zip(_WANDER_PERIODS_S, self._wander_phase, strict=True)
        )
        temperature = (
            _AMBIENT_C
            + _SELF_HEATING_C * (1.0 - math.exp(-t / _WARM_UP_S))
            + _WANDER_C * wander / len(_WANDER_PERIODS_S)
            + _TEMPERATURE_NOISE_C * temperature_noise
        )
        return supply, temperature

    def status(self) -> Status:
        """The STATUS the board would send now (no side effects).

        loop_overruns is always 0: every emulated control cycle is computed in simulated time,
        so none can overrun its sample period (a stalled host process makes the live pacer
        skip samples instead, see simulator.transports)."""
        if self._last_command_sample is None:
            age = 0xFFFF
        else:
            since = self.samples - self._last_command_sample
            age = min(0xFFFF, round(since / self.rate_hz * 1e3))
        supply_v, temperature_c = self.housekeeping()
        return Status(
            mode=self.mode,
            faults=self.faults,
            armed=self.armed,
            loop_overruns=0,
            supply_v=round(supply_v, 3),  # the wire carries mV and 0.01 °C
            temperature_c=round(temperature_c, 2),
            firmware_version=FIRMWARE_VERSION,
            sample_rate_hz=round(self.rate_hz),
            batch_size=self.batch,
            heartbeat_age_ms=age,
            ticks=self.ticks,
            uptime_ms=min(UPTIME_MAX_MS, int(self.time_s * 1e3)),  # docs/protocol.md §7.2
        )

    def _batch_bits(self) -> int:
        bits = (int(self.engine.mode) << 4) & 0x70
        if self.armed:
            bits |= 1 << 7
        if self.faults:
            bits |= 1 << 8
        if Fault.HEARTBEAT_LOST in self.faults:
            bits |= 1 << 9
        if self.engine.mode == k.MODE_ESTOP:
            bits |= 1 << 10
        return bits

    def _frame(self, samples: npt.NDArray[np.void], flags: npt.NDArray[np.uint16]) -> Telemetry:
        """Samples (any count <= batch) as one telemetry message, status words filled in."""
        limit = (flags & k.FLAG_ANGLE_LIMIT).any()
        bits = self._batch_bits() | (k.FLAG_ANGLE_LIMIT if limit else 0)
        samples["status"] = (flags & 0x000F) | bits
        return Telemetry(samples)

    def _deadline(self) -> int | None:
        """Board sample index of the next internal event (heartbeat timeout, ttl)."""
        out: list[int] = []
        if self.armed and self._heartbeat_watch and self._last_command_sample is not None:
            out.append(self._last_command_sample + self._ms_to_samples(self.heartbeat_timeout_ms))
        if self.armed and self._ttl_deadline is not None:
            out.append(self._ttl_deadline)
        return min(out) if out else None

    def _check_deadlines(self) -> None:
        now = self.samples
        if not self.armed:
            return
        timeout = self._ms_to_samples(self.heartbeat_timeout_ms)
        last = self._last_command_sample
        if self._heartbeat_watch and last is not None and now - last >= timeout:
            self.engine.set_setpoint("neutral")  # the safe mode (docs/protocol.md §9)
            self.faults |= Fault.HEARTBEAT_LOST
            self._ttl_deadline = None
            self._heartbeat_watch = False  # latched; no repeat until a command arrives
            self._send(self.status())
        elif self._ttl_deadline is not None and now >= self._ttl_deadline:
            self.engine.set_setpoint("neutral")
            self.faults |= Fault.SETPOINT_EXPIRED
            self._ttl_deadline = None
            self._send(self.status())

    def step(self, n_samples: int) -> bytes:
        """Advance n_samples and return every frame produced since the last call: queued
        acks first, then telemetry batches and status frames in time order."""
        remaining = int(n_samples)
        if remaining < 0:
            raise ValueError("n_samples must be >= 0")
        while remaining > 0:
            m = remaining
            deadline = self._deadline()
            if deadline is not None:
                m = min(m, max(1, deadline - self.samples))
            status_every = max(1, round(self.rate_hz / self.status_rate_hz))
            if self._next_status <= self.samples:
                self._send(self.status())
                self._next_status = self.samples + status_every
            m = min(m, self._next_status - self.samples)
            self._advance(m)
            remaining -= m
            self._check_deadlines()
        return self.take_output()

    def _advance(self, m: int) -> None:
        start_ticks = self.ticks
        blk = self.engine.advance(m)
        self._last = blk
        if self._truth_rows is not None:
            self._truth_rows.append((blk.q, blk.gimbal[:, :3], blk.board_q))
        for flag, fault in _SATURATION_FAULTS:
            if (blk.flags & flag).any():
                self.faults |= fault
        s = np.empty(m, dtype=SAMPLE_DTYPE)
        offsets = np.arange(m, dtype=np.int64) * self._ticks_per_sample
        s["ticks"] = (start_ticks + offsets) & 0xFFFFFFFF
        s["gyro"] = blk.gyro
        s["acc"] = blk.acc
        s["encoder"] = blk.encoder
        s["motor"] = blk.motor
        samples = np.concatenate([self._fifo, s]) if len(self._fifo) else s
        flags = np.concatenate([self._fifo_flags, blk.flags]) if len(self._fifo) else blk.flags
        board_q = (
            np.concatenate([self._fifo_board_q, blk.board_q]) if len(self._fifo) else blk.board_q
        )
        full = len(samples) // self.batch * self.batch
        if full:
            # every full frame at once: the bytes of one _frame + encode per frame, vectorised
            frame_flags = flags[:full].reshape(-1, self.batch)
            limit = (frame_flags & k.FLAG_ANGLE_LIMIT).any(axis=1)
            status = (frame_flags & 0x000F) | self._batch_bits()
            status |= np.where(limit, k.FLAG_ANGLE_LIMIT, 0)[:, None].astype(np.uint16)
            frames = samples[:full].copy()
            frames["status"] = status.reshape(-1)
            self._out += self.encoder.encode_telemetry(frames, self.batch)
            for last in range(self.batch - 1, full, self.batch):
                self._remember(int(samples["ticks"][last]), board_q[last])
        self._fifo = samples[full:].copy()
        self._fifo_flags = flags[full:].copy()
        self._fifo_board_q = board_q[full:].copy()

    # --- truth -------------------------------------------------------------------------------
    def record_truth(self, on: bool = True) -> None:
        """Keep the truth of every sample from now on, for :meth:`take_truth` (scoring)."""
        self._truth_rows = [] if on else None

    def take_truth(self) -> dict[str, npt.NDArray[np.float64]]:
        """The truth of every sample since the last call (needs :meth:`record_truth`):
        q (n, 4) platform -> reference, gimbal_rad (n, 3), board_q (n, 4) the board's own
        attitude estimate. Never on the wire."""
        if self._truth_rows is None:
            raise RuntimeError("record_truth() first")
        rows, self._truth_rows = self._truth_rows, []
        if not rows:
            return {"q": np.zeros((0, 4)), "gimbal_rad": np.zeros((0, 3)),
                    "board_q": np.zeros((0, 4))}
        q, gimbal, board_q = (np.concatenate(parts) for parts in zip(*rows, strict=True))
        return {"q": q, "gimbal_rad": gimbal, "board_q": board_q}

    def truth(self) -> dict[str, Any]:
        """The true state at the latest sample (never on the wire): q (4,) platform ->
        reference, euler_rad (roll, pitch, azimuth) in gimbal order, rate (3,) rad/s inertial
        platform frame, drift (3,) rad/s, gimbal_rad and gimbal_rate_rad_s (3,), force (3,)
        m/s², board_q (4,), mode, faults, time_s, samples."""
        blk = self._last if self._last is not None else self.engine.probe()
        q = blk.q[-1].copy()
        return {
            "q": q,
            "euler_rad": quat.to_euler(q),
            "rate": blk.rate[-1].copy(),
            "drift": blk.drift[-1].copy(),
            "gimbal_rad": blk.gimbal[-1, :3].copy(),
            "gimbal_rate_rad_s": blk.gimbal[-1, 3:].copy(),
            "force": blk.force[-1].copy(),
            "board_q": blk.board_q[-1].copy(),
            "mode": self.mode.name,
            "faults": self.faults,
            "time_s": self.time_s,
            "samples": self.samples,
        }
