"""The messages of the board link as value objects, with the enums and flags they carry.

Byte layouts live in `protocol.wire` and docs/protocol.md; this module only says what a message
*is*. Every message has a `seq`: on a decoded message it is the frame's sequence number; when
encoding, `protocol.Encoder` assigns its own counter and ignores it. Values are in SI units
(rad, rad/s, V, °C exception noted) and quantised to the wire resolution on encoding.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum, IntFlag
from typing import TypeAlias

import numpy as np
import numpy.typing as npt

from protocol.params import Param

__all__ = [
    "DRIFT_LIMIT_RAD_S",
    "FAULT_DEFINED_MASK",
    "GYRO_CORRECTION_LIMIT",
    "PROTOCOL_REVISION",
    "SAMPLE_DTYPE",
    "STATUS_BATCH_MASK",
    "STATUS_MODE_MASK",
    "STATUS_MODE_SHIFT",
    "STATUS_RESERVED_MASK",
    "STATUS_SAMPLE_MASK",
    "UPTIME_MAX_MS",
    "Ack",
    "AckResult",
    "AttitudeReference",
    "AxisSetpoint",
    "BoardMode",
    "BoardToHost",
    "Command",
    "DriftCorrection",
    "Fault",
    "GetParam",
    "GyroCalibration",
    "Heartbeat",
    "Message",
    "ModeAction",
    "ModeCommand",
    "MsgType",
    "NackReason",
    "ParamReport",
    "Rejected",
    "SampleStatus",
    "SetParam",
    "Setpoint",
    "SetpointMode",
    "Status",
    "Telemetry",
    "make_samples",
    "sample_mode",
]


PROTOCOL_REVISION = 2  # docs/protocol.md's revision; reported in Status.protocol_revision
UPTIME_MAX_MS = 0xFFFFFFFF  # Status.uptime_ms saturates here (49.7 days)


class MsgType(IntEnum):
    """Frame type byte. Board -> host below 0x80, host -> board from 0x80."""

    TELEMETRY = 0x01
    STATUS = 0x02
    ACK = 0x03
    PARAM_REPORT = 0x04
    SETPOINT = 0x81
    SET_PARAM = 0x82
    GET_PARAM = 0x83
    HEARTBEAT = 0x84
    DRIFT_CORRECTION = 0x85
    MODE_COMMAND = 0x86
    ATTITUDE_REFERENCE = 0x87
    GYRO_CALIBRATION = 0x88


class BoardMode(IntEnum):
    """What the servo loops are doing (Status.mode, and bits 4..6 of every sample's status)."""

    DISARMED = 0  # motors off
    STOW = 1  # gimbals driven to the stow angles
    NEUTRAL = 2  # gimbals driven to zero relative to the base (follow); also the safe mode
    ANGLE = 3  # position loop on the setpoint angles
    RATE = 4  # rate loop on the setpoint rates
    ESTOP = 5  # emergency stop latched: motors off until CLEAR_FAULTS
    IDLE = 0  # alias of DISARMED


class Fault(IntFlag):
    """Latched fault bits (Status.faults, u32). Cleared by ModeAction.CLEAR_FAULTS once gone."""

    NONE = 0
    HEARTBEAT_LOST = 1 << 0  # no heartbeat within HEARTBEAT_TIMEOUT_MS while armed -> NEUTRAL
    GYRO_SATURATED = 1 << 1
    ACC_SATURATED = 1 << 2
    LOOP_OVERRUN = 1 << 3  # a control cycle did not finish within the sample period
    TORQUE_LIMIT = 1 << 4  # a motor command was clipped at ±32767
    ANGLE_LIMIT = 1 << 5  # a gimbal reached its ANGLE_LIMIT
    SUPPLY = 1 << 6  # supply out of range
    OVERTEMP = 1 << 7
    ESTOP = 1 << 8  # emergency stop (command or hardware input)
    ENCODER = 1 << 9  # encoder read failure
    SETPOINT_EXPIRED = 1 << 10  # a setpoint's ttl ran out -> NEUTRAL


class SampleStatus(IntFlag):
    """Per-sample status word (u16) in `Telemetry.samples["status"]`.

    Bits 0..3 are per sample (sent in the spare nibble of the packed ADC codes); bits 4..15
    hold the batch status, the same for every sample of a frame. Bits 4..6 are the BoardMode
    (see `sample_mode`), not flags.
    """

    NONE = 0
    GYRO_SAT = 1 << 0  # a gyro code at 0 or 4095 in this sample
    ACC_SAT = 1 << 1  # an accelerometer code at 0 or 4095
    TORQUE_SAT = 1 << 2  # a motor command at ±32767
    LOOP_OVERRUN = 1 << 3  # this sample's control cycle overran
    ARMED = 1 << 7
    FAULT = 1 << 8  # any Fault latched
    HEARTBEAT_LOST = 1 << 9
    ESTOP = 1 << 10
    ANGLE_LIMIT = 1 << 11


STATUS_SAMPLE_MASK = 0x000F  # bits that may differ between the samples of one frame
STATUS_BATCH_MASK = 0x0FF0  # bits carried once per frame (12..15 are reserved: sent 0, ignored)
STATUS_RESERVED_MASK = 0xF000
FAULT_DEFINED_MASK = 0x07FF  # Fault bits 0..10; 11..31 are reserved (sent 0, ignored)
STATUS_MODE_SHIFT = 4
STATUS_MODE_MASK = 0x0070


def sample_mode(status: npt.ArrayLike) -> npt.NDArray[np.uint8]:
    """Sample status words (any shape) -> BoardMode values (same shape, uint8)."""
    words = np.asarray(status, dtype=np.uint16)
    return ((words & STATUS_MODE_MASK) >> STATUS_MODE_SHIFT).astype(np.uint8)


# The decoded telemetry sample. gyro and acc are adjacent so the nine ADC codes form one
# contiguous run of u16 (the decoder relies on this layout; see protocol.wire).
SAMPLE_DTYPE = np.dtype(
    [
        ("ticks", "<u4"),  # board ticks (1 MHz, wraps at 2**32)
        ("gyro", "<u2", (3,)),  # ADC codes: x, y, z
        ("acc", "<u2", (6,)),  # ADC codes: xp, xn, yp, yn, zp, zn
        ("encoder", "<u2", (3,)),  # counts: roll, pitch, azimuth
        ("motor", "<i2", (3,)),  # ±32767 = ± torque limit: roll, pitch, azimuth
        ("status", "<u2"),  # SampleStatus
    ]
)


def make_samples(n: int) -> npt.NDArray[np.void]:
    """Zeroed (n,) array of SAMPLE_DTYPE."""
    return np.zeros(n, dtype=SAMPLE_DTYPE)


@dataclass(frozen=True, slots=True, eq=False)
class Telemetry:
    """A batch of samples. `samples`: (N,) SAMPLE_DTYPE, 1 <= N <= wire.MAX_BATCH.

    To be encodable, the ticks must be evenly spaced (at most 65535 ticks apart) and the
    status bits 4..15 equal across the batch. Decoded samples are read-only views.
    """

    samples: npt.NDArray[np.void]
    seq: int = 0

    def __len__(self) -> int:
        return len(self.samples)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Telemetry):
            return NotImplemented
        return (
            self.seq == other.seq
            and self.samples.dtype == other.samples.dtype
            and np.array_equal(self.samples, other.samples)
        )

    __hash__ = None  # type: ignore[assignment]  # holds an array


@dataclass(frozen=True, slots=True)
class Status:
    """Board health, about STATUS_RATE_HZ times a second.

    supply_v: V (1 mV resolution); temperature_c: °C (0.01 °C); firmware_version:
    (major, minor, patch); heartbeat_age_ms: ms since the last heartbeat, 0xFFFF = none yet
    or longer; ticks: board tick when the status was taken; loop_overruns: since boot;
    uptime_ms: ms since the board's reset, saturating at 0xFFFFFFFF (a value lower than the
    previous STATUS's means the board restarted, docs/protocol.md §4); protocol_revision: the
    revision of docs/protocol.md the board implements.
    """

    mode: BoardMode
    faults: Fault
    armed: bool
    loop_overruns: int
    supply_v: float
    temperature_c: float
    firmware_version: tuple[int, int, int]
    sample_rate_hz: int
    batch_size: int
    heartbeat_age_ms: int = 0xFFFF
    ticks: int = 0
    uptime_ms: int = 0
    protocol_revision: int = PROTOCOL_REVISION
    seq: int = 0


class AckResult(IntEnum):
    ACK = 0
    NACK = 1


class NackReason(IntEnum):
    """Why a command was refused (Ack.reason). OK with every ACK."""

    OK = 0
    UNKNOWN_TYPE = 1  # the frame type is not a command this board knows
    BAD_LENGTH = 2  # payload length wrong for the type
    BAD_VALUE = 3  # a field holds an undefined enum value
    OUT_OF_RANGE = 4  # a value outside its limits
    NOT_ARMED = 5  # setpoint while disarmed
    ESTOP_LATCHED = 6  # anything but CLEAR_FAULTS/DISARM while in ESTOP
    BAD_MODE = 7  # command not allowed in the current mode
    UNKNOWN_PARAM = 8
    READ_ONLY = 9
    BUSY = 10  # cannot change now (e.g. sample rate while armed)
    FAULT_ACTIVE = 11  # a latched fault forbids it (e.g. ANGLE/RATE setpoint after HEARTBEAT_LOST)
    BAD_VERSION = 12  # protocol version not supported


@dataclass(frozen=True, slots=True)
class Ack:
    """The board's one answer to every command frame: `command_seq` is that frame's seq.

    command_type is a MsgType, or the raw type byte when the board did not know it.
    """

    command_type: MsgType | int
    command_seq: int
    result: AckResult = AckResult.ACK
    reason: NackReason | int = NackReason.OK
    seq: int = 0

    @property
    def ok(self) -> bool:
        return self.result == AckResult.ACK


@dataclass(frozen=True, slots=True)
class ParamReport:
    """A parameter's value in effect (f32 on the wire), after GetParam or an ACKed SetParam."""

    param: Param | int
    value: float
    seq: int = 0


class SetpointMode(IntEnum):
    STOW = 0
    NEUTRAL = 1
    ANGLE = 2
    RATE = 3


@dataclass(frozen=True, slots=True)
class AxisSetpoint:
    """One axis of a setpoint.

    target: rad in ANGLE mode, rad/s in RATE mode (1 µrad or 1 µrad/s resolution), ignored
    in STOW and NEUTRAL. lock=True stabilises the axis in the reference frame (gyro loop);
    lock=False makes it follow the base (the target is relative to the base, encoder loop).
    """

    target: float = 0.0
    lock: bool = False


def _three_axes() -> tuple[AxisSetpoint, AxisSetpoint, AxisSetpoint]:
    return (AxisSetpoint(), AxisSetpoint(), AxisSetpoint())


@dataclass(frozen=True, slots=True)
class Setpoint:
    """Where to point. axes: (roll, pitch, azimuth). ttl_ms: 0 = no expiry, otherwise the
    board goes to NEUTRAL (and sets Fault.SETPOINT_EXPIRED) unless a new setpoint arrives
    within ttl_ms."""

    mode: SetpointMode
    axes: tuple[AxisSetpoint, AxisSetpoint, AxisSetpoint] = field(default_factory=_three_axes)
    ttl_ms: int = 0
    seq: int = 0

    def __post_init__(self) -> None:
        if len(self.axes) != 3:
            raise ValueError(f"Setpoint needs 3 axes (roll, pitch, azimuth), got {len(self.axes)}")
        object.__setattr__(self, "axes", tuple(self.axes))


@dataclass(frozen=True, slots=True)
class SetParam:
    param: Param | int
    value: float
    seq: int = 0


@dataclass(frozen=True, slots=True)
class GetParam:
    """Ask for a ParamReport; Param.ALL asks for every parameter (one report each)."""

    param: Param | int
    seq: int = 0


@dataclass(frozen=True, slots=True)
class Heartbeat:
    """Keeps the board armed. counter: u32, free-running on the host."""

    counter: int
    seq: int = 0


DRIFT_LIMIT_RAD_S = 0.05  # |drift| per axis the board accepts (docs/protocol.md §8.5)


@dataclass(frozen=True, slots=True)
class DriftCorrection:
    """The host's gyro drift estimate, (x, y, z) rad/s in the platform frame (1 nrad/s
    resolution). The board subtracts it in its rate loop; each command replaces the last.
    Telemetry keeps carrying the uncorrected gyro codes."""

    drift: tuple[float, float, float]
    seq: int = 0


@dataclass(frozen=True, slots=True)
class AttitudeReference:
    """The host's attitude estimate of one past sample: `ticks` (u32) of the last sample of a
    telemetry frame the board sent, and `q` (4,) platform -> reference, Hamilton, scalar
    first (2^-30 resolution). The board turns its own attitude estimate by the rotation that
    takes its estimate of that sample onto `q`; with `tilt_only`, by the part of it that
    moves the vertical, keeping its own azimuth (docs/protocol.md §8.7)."""

    ticks: int
    q: tuple[float, float, float, float]
    tilt_only: bool = False
    seq: int = 0


GYRO_CORRECTION_LIMIT = 0.03  # |element| of the scale/misalignment correction (§8.8)


@dataclass(frozen=True, slots=True)
class GyroCalibration:
    """The host's estimate of the gyros' residual scale and misalignment after the nominal
    calibration: ``correction`` (9,) the matrix δM row-major, dimensionless (1e-6
    resolution), with measured rate = (I + δM) · true rate + drift. The board turns its rates
    by (I + δM)⁻¹ after removing the drift; each command replaces the last, all zeros remove
    it (docs/protocol.md §8.8)."""

    correction: tuple[float, float, float, float, float, float, float, float, float]
    seq: int = 0


class ModeAction(IntEnum):
    ARM = 1
    DISARM = 2
    EMERGENCY_STOP = 3
    CLEAR_FAULTS = 4


@dataclass(frozen=True, slots=True)
class ModeCommand:
    action: ModeAction
    seq: int = 0


@dataclass(frozen=True, slots=True)
class Rejected:
    """A frame whose CRC was good but that could not become a message (unknown type, wrong
    length, undefined enum value, other protocol version). Only `Decoder(report_rejected=True)`
    returns these, so a board can NACK the command with `reason`; never encoded.
    msg_type is the raw type byte."""

    msg_type: int
    reason: NackReason
    seq: int = 0


BoardToHost: TypeAlias = Telemetry | Status | Ack | ParamReport
Command: TypeAlias = (
    Setpoint | SetParam | GetParam | Heartbeat | DriftCorrection | ModeCommand | AttitudeReference
    | GyroCalibration
)
Message: TypeAlias = BoardToHost | Command | Rejected
