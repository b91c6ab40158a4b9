"""The gateway's views as pure functions: what REST and Zenoh both show, from plain inputs.

Each function takes the values it shows (a batch, the board's status, the clock map, the
counters) and returns a pydantic model from ``gateway.models``; none reads a global, takes a
lock or does I/O, so the REST routes, the Zenoh publisher and the tests share one definition.
Angles leave here in degrees, wrapped to ±180° (azimuth too).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from gateway import models as m
from gateway.lockframe import lock_frame_euler
from gateway.pipeline import Batch
from gateway.timesync import ClockEstimate
from protocol import raw
from protocol.params import axis_param

__all__ = [
    "attitude",
    "axis_limits",
    "capabilities",
    "clock_info",
    "counters_dict",
    "drift",
    "f32_deg",
    "health",
    "servo",
    "stats",
    "starting_health",
    "state",
    "tracking",
    "wrap_deg",
]

_NO_CLOCK = m.ClockInfo(offset_s=0.0, drift_ppm=0.0, bins=0)


def wrap_deg(x: float) -> float:
    """An angle in degrees wrapped to [-180, 180)."""
    return (x + 180.0) % 360.0 - 180.0


def _vec(a: Any) -> tuple[float, float, float]:
    v = np.asarray(a, dtype=np.float64).reshape(-1)
    return (float(v[0]), float(v[1]), float(v[2]))


def f32_deg(rad: float) -> float:
    """A board parameter (f32 radians) in degrees, with the fewest decimals that are the
    same f32: 45.0 rather than 45.00000125223908."""
    target = np.float32(rad)
    deg = math.degrees(float(target))
    for decimals in range(10):
        candidate = round(deg, decimals)
        if np.float32(math.radians(candidate)) == target:
            return candidate
    return deg


def axis_limits(limits: Any, params: Mapping[int, float]) -> dict[str, m.AxisCapability]:
    """Per axis, the configured ``limits`` (settings.limits: roll, pitch, azimuth) narrowed by
    the board's own ANGLE_LIMIT and RATE_LIMIT parameters, where it reported them (0: none)."""
    res = 360.0 / raw.ENCODER_COUNTS_PER_REV
    out: dict[str, m.AxisCapability] = {}
    for i, name in enumerate(m.AXES):
        lim = getattr(limits, name)
        lo, hi, rate = lim.min_deg, lim.max_deg, lim.max_rate_dps
        angle = params.get(int(axis_param("ANGLE_LIMIT", i)))
        if angle:  # 0 means the axis turns freely
            lo, hi = max(lo, -f32_deg(angle)), min(hi, f32_deg(angle))
        board_rate = params.get(int(axis_param("RATE_LIMIT", i)))
        if board_rate:
            rate = min(rate, f32_deg(board_rate))
        out[name] = m.AxisCapability(
            name=name,
            min_deg=lo,
            max_deg=hi,
            max_rate_dps=rate,
            encoder_counts_per_rev=raw.ENCODER_COUNTS_PER_REV,
            encoder_resolution_deg=res,
        )
    return out


def capabilities(
    device: str, axes: Mapping[str, m.AxisCapability], sample_rate_hz: float
) -> m.Capabilities:
    """``GET /capabilities``: the axes' effective limits and what the API accepts."""
    return m.Capabilities(
        device=device,
        axes=list(axes.values()),
        modes=list(m.SetpointMode),
        frames=list(m.AxisFrame),
        actions=list(m.ModeAction),
        sample_rate_hz=sample_rate_hz,
    )


def counters_dict(counters: Any) -> dict[str, Any]:
    """The one way a counters object becomes a dict: a mapping as it is, a long-lived part's
    ``counters()`` (listeners, sinks, the recorder, the refusals), or a counters dataclass's
    public fields (pipeline, commands, decoder, link)."""
    if isinstance(counters, Mapping):
        return dict(counters)
    if hasattr(counters, "counters") and callable(counters.counters):
        return dict(counters.counters())
    if dataclasses.is_dataclass(counters) and not isinstance(counters, type):
        return {
            f.name: getattr(counters, f.name)
            for f in dataclasses.fields(counters)
            if not f.name.startswith("_")
        }
    raise TypeError(f"not a counters object: {type(counters).__name__}")


def clock_info(estimate: ClockEstimate, wall_offset_s: float) -> m.ClockInfo:
    """The tick map, its offset moved from monotonic to wall-clock (Unix) seconds."""
    # Built without validation (a float, a float and an int computed here, with every
    # published view): the same JSON as the validated model (tests/gateway/test_gateway_views).
    return m.ClockInfo.model_construct(
        offset_s=float(estimate.offset_s) + wall_offset_s,
        drift_ppm=float(estimate.drift_ppm),
        bins=int(estimate.bins),
    )


def attitude(
    device: str, batch: Batch, clock: m.ClockInfo, estimator_state: str, row: int = -1
) -> m.Attitude | None:
    """Row ``row`` (default the newest) of an estimated block (None when it holds no
    estimate)."""
    e = batch.estimate
    if e is None or len(e.t) == 0:
        return None
    t_board = float(e.t[row])
    # Built from floats computed here, 100 times a second: no validation (the test of the
    # views checks that it is the validated model's JSON). One ``tolist`` a row gives the
    # Python floats that ``float()`` of each element would, at a fraction of the calls.
    roll, pitch, azimuth = _row(e.euler_deg, row, 3)
    rate = _row(e.rate, row, 3)
    return m.Attitude.model_construct(
        device=device,
        t_board_s=t_board,
        t_host=t_board * (1 + clock.drift_ppm * 1e-6) + clock.offset_s,
        q=tuple(_row(e.q, row, 4)),
        euler_deg=(wrap_deg(roll), wrap_deg(pitch), wrap_deg(azimuth)),
        sigma_deg=tuple(_row(e.sigma_deg, row, 3)),
        rate_dps=(math.degrees(rate[0]), math.degrees(rate[1]), math.degrees(rate[2])),
        estimator_state=estimator_state,
        clock=clock,
    )


def _row(a: Any, row: int, width: int) -> list[float]:
    """Row ``row`` of an (M, width) array as Python floats (float64 values)."""
    values: list[float] = np.asarray(a, dtype=np.float64).reshape(-1, width)[row].tolist()
    return values


def drift(device: str, batch: Batch, clock: m.ClockInfo) -> m.Drift | None:
    """The drift estimate of the newest row of an estimated block."""
    if batch.estimate is None or len(batch.estimate.t) == 0:
        return None
    d = np.degrees(np.asarray(batch.estimate.drift, dtype=np.float64).reshape(-1, 3)[-1])
    return m.Drift(
        device=device,
        t_host=time.time(),
        drift_dps=_vec(d),
        drift_dph=_vec(d * 3600.0),
        clock=clock,
    )


def servo(
    device: str, batch: Batch, board_mode: str, faults: list[str], clock: m.ClockInfo
) -> m.Servo:
    """Gimbal angles (±180°) and rates, motor commands, board mode and faults of a batch."""
    # Built without validation, as the attitude (50 times a second): floats from the
    # encoders and motors, the mode and fault names the gateway gives.
    roll, pitch, azimuth = _row(batch.gimbal, -1, 3)
    rate = _row(batch.gimbal_rate(), 0, 3)
    return m.Servo.model_construct(
        device=device,
        t_host=time.time(),
        gimbal_deg=(
            wrap_deg(math.degrees(roll)),
            wrap_deg(math.degrees(pitch)),
            wrap_deg(math.degrees(azimuth)),
        ),
        gimbal_rate_dps=(math.degrees(rate[0]), math.degrees(rate[1]), math.degrees(rate[2])),
        motor=tuple(_row(batch.motor, -1, 3)),
        board_mode=str(board_mode),
        faults=[str(f) for f in faults],
        clock=clock,
    )


def tracking(
    commanded: m.Commanded | None, attitude: m.Attitude | None, servo: m.Servo | None
) -> tuple[m.Vec3 | None, m.Vec3 | None]:
    """Per axis the measured angle (attitude for a locked axis, in the lock frame of
    :mod:`gateway.lockframe`; gimbal for a followed one, the gimbal in neutral) and commanded
    minus measured, wrapped (angle and neutral modes)."""
    if commanded is None or attitude is None or servo is None:
        return None, None
    axes = (commanded.roll, commanded.pitch, commanded.azimuth)
    locked = attitude.euler_deg
    if commanded.azimuth.frame is not m.AxisFrame.LOCK:
        # a followed azimuth: the locked angles are in the base's heading frame (lockframe)
        euler, _ = lock_frame_euler(
            np.asarray(attitude.q), np.radians(np.asarray(servo.gimbal_deg)), False
        )
        locked = tuple(math.degrees(float(v)) for v in euler)  # type: ignore[assignment]
    measured: m.Vec3 = tuple(  # type: ignore[assignment]
        locked[i] if a.frame is m.AxisFrame.LOCK else servo.gimbal_deg[i]
        for i, a in enumerate(axes)
    )
    if commanded.mode is m.SetpointMode.ANGLE:
        target = [a.angle_deg for a in axes]
    elif commanded.mode is m.SetpointMode.NEUTRAL:
        target, measured = [0.0, 0.0, 0.0], servo.gimbal_deg
    else:
        return measured, None
    error: m.Vec3 = tuple(wrap_deg(target[i] - measured[i]) for i in range(3))  # type: ignore[assignment]
    return measured, error


def state(
    device: str,
    attitude: m.Attitude | None,
    drift: m.Drift | None,
    servo: m.Servo | None,
    commanded: m.Commanded | None,
) -> m.State:
    """``GET /state``: the views together, with the tracking error against the setpoint in
    force (None when there is none)."""
    measured, error = tracking(commanded, attitude, servo)
    return m.State(
        device=device,
        attitude=attitude,
        drift=drift,
        servo=servo,
        commanded=commanded,
        measured_deg=measured,
        tracking_error_deg=error,
    )


def health(
    device: str,
    *,
    link_up: bool,
    link_name: str,
    link_error: str | None,
    rates: Mapping[str, float],
    last_frame_age_s: float | None,
    board_mode: str,
    board_faults: list[str],
    estimator_state: str,
    limits: Any,
    zenoh: bool,
    clock: m.ClockInfo,
    remedy: str | None = None,
    board_events: Mapping[str, int] | None = None,
    recent_events: list[m.BoardEvent] | None = None,
    extra_reasons: list[str] | None = None,
) -> m.Health:
    """Is the gateway fit for use: ``ok`` unless a reason says otherwise. ``limits`` are the
    health settings (max_frame_age_s, max_crc_errors_per_s, max_lost_frames_per_s)."""
    reasons: list[str] = []
    if not link_up:
        reasons.append(f"link down: {link_error or 'not connected'}")
    if last_frame_age_s is None:
        reasons.append("no telemetry yet")
    elif last_frame_age_s > limits.max_frame_age_s:
        reasons.append(f"last frame {last_frame_age_s:.2f} s ago")
    crc = rates.get("crc_errors", 0.0)
    lost = rates.get("frames_lost", 0.0)
    if crc > limits.max_crc_errors_per_s:
        reasons.append(f"{crc:.0f} CRC errors/s")
    if lost > limits.max_lost_frames_per_s:
        reasons.append(f"{lost:.0f} lost frames/s")
    if board_mode == "estop":
        reasons.append("board in emergency stop")
    if estimator_state.lower() in ("failed", "diverged"):
        reasons.append(f"estimator {estimator_state}")
    reasons.extend(extra_reasons or ())
    return m.Health(
        device=device,
        ok=not reasons,
        reasons=reasons,
        link_up=link_up,
        link=link_name,
        frame_rate_hz=rates.get("frames_ok", 0.0),
        crc_errors_per_s=crc,
        lost_frames_per_s=lost,
        last_frame_age_s=last_frame_age_s,
        estimator_state=estimator_state,
        board_mode=board_mode,
        board_faults=board_faults,
        zenoh=zenoh,
        clock=clock,
        remedy=remedy,
        board_events=dict(board_events or {}),
        recent_events=list(recent_events or []),
    )


def stats(
    device: str,
    *,
    uptime_s: float,
    decoder: Any,
    link: Any,
    pipeline: Any,
    publishers: Mapping[str, Mapping[str, int]],
    commands: Any,
    clock: m.ClockInfo,
) -> m.Stats:
    """Counters since start; each counters object goes through :func:`counters_dict`."""
    return m.Stats(
        device=device,
        uptime_s=uptime_s,
        decoder={k: int(v) for k, v in counters_dict(decoder).items()},
        link=counters_dict(link),
        pipeline=counters_dict(pipeline),
        publishers={k: dict(v) for k, v in publishers.items()},
        commands=counters_dict(commands),
        clock=clock,
    )


def starting_health(device: str, source: str, reason: str) -> m.Health:
    """``/health`` while the gateway is still being built (503): ``reason`` says what for."""
    return m.Health(
        device=device,
        ok=False,
        reasons=[reason],
        link_up=False,
        link=source,
        frame_rate_hz=0.0,
        crc_errors_per_s=0.0,
        lost_frames_per_s=0.0,
        last_frame_age_s=None,
        estimator_state="starting",
        board_mode="unknown",
        board_faults=[],
        zenoh=False,
        clock=_NO_CLOCK,
    )
