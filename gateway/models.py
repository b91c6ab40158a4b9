"""Pydantic models at the gateway's edges: Zenoh JSON payloads and REST bodies.

Degrees and degrees per second here (the edge); SI inside the pipeline. Every JSON payload on
Zenoh is one of these models, and ``docs/schemas/*.json`` are generated from them
(``python -m gateway.schemas``). Angles follow docs/architecture.md: roll about X, pitch about
Y, azimuth about Z, ``R = Rx(roll) Ry(pitch) Rz(azimuth)``; quaternions are scalar first and map
platform to reference (ENU).
"""

from __future__ import annotations

import math
from enum import StrEnum
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from protocol.wire import MICRO

__all__ = [
    "AXES",
    "WIRE_MAX_TTL_S",
    "WIRE_MAX_TARGET_DEG",
    "Vec3",
    "ClockInfo",
    "Attitude",
    "Drift",
    "Servo",
    "Health",
    "BoardEvent",
    "Stats",
    "SetpointMode",
    "AxisFrame",
    "AxisTarget",
    "SetpointRequest",
    "AxisCommand",
    "Commanded",
    "State",
    "ModeAction",
    "ModeRequest",
    "CommandResult",
    "AxisCapability",
    "Capabilities",
    "ErrorBody",
]

AXES = ("roll", "pitch", "azimuth")
Vec3 = tuple[float, float, float]

# What the SETPOINT frame can carry (docs/protocol.md): ttl_ms is a u16 of milliseconds, each
# target an i32 of µrad or µrad/s. The API accepts exactly these ranges, so nothing it accepts
# can fail to encode. The target bound is rounded down to 1 mdeg to stay inside the i32.
WIRE_MAX_TTL_S = 0xFFFF / 1000.0
WIRE_MAX_TARGET_DEG = math.floor(math.degrees(0x7FFFFFFF / MICRO) * 1000.0) / 1000.0


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class ClockInfo(_Model):
    """The board-tick to host-time map in force: host = board * (1 + drift_ppm 1e-6) + offset."""

    offset_s: float = Field(description="host time (Unix s) at board time 0")
    drift_ppm: float = Field(description="board clock rate error, parts per million")
    bins: int = Field(description="one-second bins in the fit (0: first guess only)")


class Attitude(_Model):
    """Latest platform attitude (``stabplat/<device>/attitude``)."""

    device: str
    t_board_s: float = Field(description="board time of the sample, s (1 MHz ticks, unwrapped)")
    t_host: float = Field(description="the same instant in host time (Unix s), via clock")
    q: tuple[float, float, float, float] = Field(description="w, x, y, z; platform to ENU")
    euler_deg: Vec3 = Field(description="roll, pitch, azimuth, degrees")
    sigma_deg: Vec3 = Field(description="1-sigma of roll, pitch, azimuth, degrees")
    rate_dps: Vec3 = Field(description="platform rate in platform axes, deg/s (drift removed)")
    estimator_state: str
    clock: ClockInfo


class Drift(_Model):
    """Gyro drift estimate (``stabplat/<device>/drift``)."""

    device: str
    t_host: float
    drift_dps: Vec3 = Field(description="gyro drift (bias) per axis, deg/s")
    drift_dph: Vec3 = Field(description="the same in deg/h")
    clock: ClockInfo


class Servo(_Model):
    """Gimbal state (``stabplat/<device>/servo``)."""

    device: str
    t_host: float
    gimbal_deg: Vec3 = Field(description="encoder angles roll, pitch, azimuth gimbal, degrees")
    gimbal_rate_dps: Vec3 = Field(description="gimbal angle rates from the encoders, deg/s")
    motor: Vec3 = Field(description="motor commands, fraction of full scale (-1..1)")
    board_mode: str
    faults: list[str]
    clock: ClockInfo


class BoardEvent(_Model):
    """One thing the board did, said once (``stabplat/<device>/events``, ``/health``)."""

    device: str
    seq: int = Field(description="running number of the gateway's events since start (1, 2, ...)")
    t_host: float = Field(description="when the gateway saw it (Unix s)")
    kind: Literal["mode", "fault_raised", "fault_cleared", "setpoint_cleared", "audit"] = Field(
        description="mode: the board changed mode; fault_raised / fault_cleared: a fault bit "
        "appeared / went; setpoint_cleared: the setpoint is no longer in force; audit: a "
        "record of a command or access"
    )
    board_mode: str | None = Field(description="the board's mode after it (None: not known yet)")
    previous_mode: str | None = Field(description="the board's mode before it")
    fault: str | None = Field(description="the fault's name (fault events)")
    message: str = Field(description="what happened, in words")
    remedy: str | None = Field(description="what to do about it (raised faults)")
    record: dict[str, Any] | None = Field(default=None, description="the audit record (audit)")


class Health(_Model):
    """Is the gateway fit for use (``GET /health``, ``stabplat/<device>/health``)."""

    device: str
    ok: bool
    reasons: list[str] = Field(description="why not ok (empty when ok)")
    link_up: bool
    link: str
    frame_rate_hz: float
    crc_errors_per_s: float
    lost_frames_per_s: float
    last_frame_age_s: float | None
    estimator_state: str
    board_mode: str
    board_faults: list[str]
    zenoh: bool
    clock: ClockInfo
    remedy: str | None = Field(
        default=None, description="what to do about the latched board faults (None: none)"
    )
    board_events: dict[str, int] = Field(
        default_factory=dict, description="events since start, by kind (see events)"
    )
    recent_events: list[BoardEvent] = Field(
        default_factory=list, description="the newest board events, oldest first"
    )


class Stats(_Model):
    """Counters since start (``GET /stats``, ``stabplat/<device>/stats``)."""

    device: str
    uptime_s: float
    decoder: dict[str, int]
    link: dict[str, int | str | bool | None]
    pipeline: dict[str, int | float]
    publishers: dict[str, dict[str, int]]
    commands: dict[str, int]
    clock: ClockInfo


class SetpointMode(StrEnum):
    STOW = "stow"
    NEUTRAL = "neutral"
    ANGLE = "angle"
    RATE = "rate"


class AxisFrame(StrEnum):
    LOCK = "lock"  # held in the reference frame (stabilised)
    FOLLOW = "follow"  # relative to the base


class AxisTarget(_Model):
    """One axis of a setpoint; an absent field keeps the value commanded before."""

    angle_deg: float | None = Field(
        default=None,
        ge=-WIRE_MAX_TARGET_DEG,
        le=WIRE_MAX_TARGET_DEG,
        description="target angle (mode angle); the configured limits narrow it further",
    )
    rate_dps: float | None = Field(
        default=None,
        ge=-WIRE_MAX_TARGET_DEG,
        le=WIRE_MAX_TARGET_DEG,
        description="target rate (mode rate); the configured limits narrow it further",
    )
    frame: AxisFrame | None = Field(default=None, description="lock (stabilised) or follow (base)")


class SetpointRequest(_Model):
    """``PUT /setpoint`` and ``stabplat/<device>/cmd/setpoint`` (JSON)."""

    mode: SetpointMode
    roll: AxisTarget | None = None
    pitch: AxisTarget | None = None
    azimuth: AxisTarget | None = None
    ttl_s: float | None = Field(
        default=None,
        gt=0,
        le=WIRE_MAX_TTL_S,
        description="go to neutral unless refreshed within this time (the wire's u16 ms: "
        "at most 65.535 s; stream setpoints to hold one longer)",
    )


class AxisCommand(_Model):
    angle_deg: float
    rate_dps: float
    frame: AxisFrame


class Commanded(_Model):
    """The setpoint in force, every axis filled in."""

    mode: SetpointMode
    roll: AxisCommand
    pitch: AxisCommand
    azimuth: AxisCommand
    ttl_s: float | None
    acked: bool = Field(description="the board acknowledged it")
    t_host: float = Field(description="when it was sent (Unix s)")


class State(_Model):
    """``GET /state`` and the ``stabplat/<device>/state`` queryable."""

    device: str
    attitude: Attitude | None
    drift: Drift | None
    servo: Servo | None
    commanded: Commanded | None
    measured_deg: Vec3 | None = Field(
        default=None,
        description="per axis: attitude angle in the lock frame (lock; protocol §8.1) or gimbal "
        "angle (follow)",
    )
    tracking_error_deg: Vec3 | None = Field(
        default=None, description="commanded minus measured, per axis (angle mode), wrapped to ±180"
    )


class ModeAction(StrEnum):
    ARM = "arm"
    DISARM = "disarm"
    EMERGENCY_STOP = "emergency_stop"
    CLEAR_FAULTS = "clear_faults"
    REALIGN = "realign"  # re-anchor the board's attitude on the estimate now


class ModeRequest(_Model):
    action: ModeAction


class CommandResult(_Model):
    ok: bool
    command: str
    attempts: int
    detail: str | None = None


class AxisCapability(_Model):
    name: str
    min_deg: float
    max_deg: float
    max_rate_dps: float
    encoder_counts_per_rev: int
    encoder_resolution_deg: float


class Capabilities(_Model):
    device: str
    axes: list[AxisCapability]
    modes: list[SetpointMode]
    frames: list[AxisFrame]
    actions: list[ModeAction]
    sample_rate_hz: float
    max_ttl_s: float = WIRE_MAX_TTL_S


class ErrorBody(_Model):
    detail: str | list[dict[str, object]]
    error: Literal[
        "invalid", "unauthorized", "too_large", "unavailable", "conflict", "failed", "not_ready"
    ]
