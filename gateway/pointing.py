"""Pointing in lock, scored against the simulator's truth: the feedback loop run in-process.

:func:`run_pointing` joins an emulated board (``simulator.Board``, real encoded bytes both
ways) to the estimator and to the feedback of ``gateway.feedback`` (DRIFT_CORRECTION and
ATTITUDE_REFERENCE through the same gate the gateway uses), with no threads and no wall
clock, so a 15-minute run takes well under a minute. Commands reach the board one host step
(``host_step_s``) after the samples they come from, as over a real link. Every host step it
scores the commanded attitude against the TRUE platform attitude and the estimator against
the same truth. ``stabplat bench pointing`` and the pointing tests use it; the live gateway
runs the same gate and the same commands from its drift listener (gateway.service).

It never opens a port or a Zenoh session.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from estimator import make_estimator
from estimator import quaternion as quat
from estimator.tilt import tilt_angle
from gateway._kernels import FrameCalibrator
from gateway.feedback import FeedbackGate, attitude_reference, drift_correction, gyro_calibration
from gateway.lockframe import from_lock_frame, lock_frame_euler
from gateway.timesync import TickUnwrapper
from protocol import (
    Ack,
    AxisSetpoint,
    Decoder,
    Encoder,
    Heartbeat,
    ModeAction,
    ModeCommand,
    MsgType,
    Setpoint,
    SetpointMode,
    Telemetry,
    raw,
)
from protocol.calibration import Calibration
from protocol.messages import Command

__all__ = ["PointingRun", "PointingSummary", "run_pointing", "SCENARIO_LOCKS"]

FloatArray = npt.NDArray[np.float64]

# The lock setpoint held per scenario: every axis locked, except the azimuth on the turntable,
# whose table turns at up to 300 °/s, beyond the 3 rad/s RATE_LIMIT (it follows the table).
SCENARIO_LOCKS: dict[str, tuple[bool, bool, bool]] = {
    "static": (True, True, True),
    "ship": (True, True, True),
    "vehicle": (True, True, True),
    "turntable": (True, True, False),
    "slew": (True, True, True),
}
SETTLE_S = 1.0  # after a setpoint change, samples are not scored until the slew has settled


@dataclass(frozen=True, slots=True)
class PointingSummary:
    """Scores from ``from_s`` on (degrees; growth: least-squares slope of the tilt error,
    deg/h; the estimator's, of its own tilt error on the same run and window)."""

    tilt_rms_deg: float
    tilt_max_deg: float
    azimuth_rms_deg: float
    growth_deg_per_h: float
    estimator_tilt_rms_deg: float
    estimator_azimuth_rms_deg: float
    estimator_growth_deg_per_h: float = float("nan")


@dataclass(slots=True)
class PointingRun:
    """One run, one row per host step.

    The tilt columns score **every sample** of the step (the RMS over the step; tilt_max_deg
    its maximum), so the board's cycle between two attitude references is sampled uniformly,
    not only at its end; the azimuth columns and the σ are those of the step's last sample.
    t_s (M,) board time of the last sample; tilt_deg (M,) tilt between commanded and true
    platform attitude; azimuth_deg (M,) commanded minus true azimuth (locked: reference-frame
    azimuth; followed: gimbal angle); estimator_tilt_deg, estimator_azimuth_deg (M,) the
    estimator against the same truth; tilt_sigma_deg, azimuth_sigma_deg (M,) its 1-σ (tilt:
    the estimator's tilt σ, azimuth-blind like the tilt error); scored (M,) bool, False
    while a slew settles;
    board_tilt_deg (M,) the board's own attitude estimate against the truth, so tilt_deg
    splits into the board's error and the servo's. drift_sent: (board time, drift rad/s) of
    each DRIFT_CORRECTION sent; board_drift_correction, board_gyro_correction (3, 3): the
    board's at the end.
    """

    scenario: str
    feedback: bool
    t_s: FloatArray
    tilt_deg: FloatArray
    azimuth_deg: FloatArray
    estimator_tilt_deg: FloatArray
    estimator_azimuth_deg: FloatArray
    tilt_sigma_deg: FloatArray
    azimuth_sigma_deg: FloatArray
    scored: npt.NDArray[np.bool_]
    board_tilt_deg: FloatArray = field(default_factory=lambda: np.zeros(0))
    tilt_max_deg: FloatArray = field(default_factory=lambda: np.zeros(0))
    counters: dict[str, int] = field(default_factory=dict)
    faults: int = 0
    drift_sent: list[tuple[float, tuple[float, float, float]]] = field(default_factory=list)
    board_drift_correction: tuple[float, ...] = ()
    board_gyro_correction: FloatArray = field(default_factory=lambda: np.eye(3))

    def window(self, from_s: float, to_s: float = math.inf) -> npt.NDArray[np.bool_]:
        return self.scored & (self.t_s >= from_s) & (self.t_s < to_s)

    def summary(self, from_s: float = 60.0) -> PointingSummary:
        w = self.window(from_s)
        if not np.any(w):
            raise ValueError(f"no scored sample after {from_s} s (run of {self.t_s[-1]:.1f} s)")
        tilt, az = self.tilt_deg[w], self.azimuth_deg[w]
        t = self.t_s[w]

        def slope(y: FloatArray) -> float:
            ok = np.isfinite(y)
            return float(np.polyfit(t[ok], y[ok], 1)[0]) if np.sum(ok) > 2 else float("nan")

        def rms(x: FloatArray) -> float:
            finite = x[np.isfinite(x)]
            return float(np.sqrt(np.mean(finite**2))) if len(finite) else float("nan")

        return PointingSummary(
            tilt_rms_deg=rms(tilt),
            tilt_max_deg=float(np.max(self.tilt_max_deg[w])),
            azimuth_rms_deg=rms(az),
            growth_deg_per_h=slope(tilt) * 3600.0,
            estimator_tilt_rms_deg=rms(self.estimator_tilt_deg[w]),
            estimator_azimuth_rms_deg=rms(self.estimator_azimuth_deg[w]),
            estimator_growth_deg_per_h=slope(self.estimator_tilt_deg[w]) * 3600.0,
        )


def _rms(x: FloatArray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if len(x) else float("nan")


def _wrap_deg(x: FloatArray | float) -> Any:
    return (np.asarray(x) + 180.0) % 360.0 - 180.0


def _angle_setpoint(target_deg: tuple[float, float, float], lock: tuple[bool, ...]) -> Setpoint:
    axes = tuple(
        AxisSetpoint(math.radians(float(t)), bool(lk))
        for t, lk in zip(target_deg, lock, strict=True)
    )
    return Setpoint(SetpointMode.ANGLE, axes)  # type: ignore[arg-type]


def run_pointing(
    scenario: str = "static",
    *,
    seed: int = 1,
    duration_s: float = 120.0,
    feedback: bool = True,
    send_drift: bool | None = None,
    send_reference: bool | None = None,
    send_calibration: bool | None = None,
    target_deg: tuple[float, float, float] = (0.0, 0.0, 0.0),
    lock: tuple[bool, bool, bool] | None = None,
    rate_hz: float = 5000.0,
    host_step_s: float = 0.2,
    reference_hz: float = 5.0,
    drift_hz: float = 1.0,
    realign_at_s: tuple[float, ...] = (),
    reference_azimuth: bool = False,
    estimator_reset_at_s: float | None = None,
    estimate: bool = True,
    gate: FeedbackGate | None = None,
    estimator_params: dict[str, Any] | None = None,
    **scenario_params: Any,
) -> PointingRun:
    """Hold a lock setpoint on ``scenario`` for ``duration_s`` and score it every host step.

    feedback: send DRIFT_CORRECTION and GYRO_CALIBRATION (at ``drift_hz``) and
    ATTITUDE_REFERENCE (at ``reference_hz``) from trusted estimates;
    ``send_drift``/``send_calibration``/``send_reference`` switch one of them alone.
    realign_at_s: board times at which one ATTITUDE_REFERENCE is sent whatever the schedule
    (the realign action). reference_azimuth: the references anchor the azimuth too
    (the estimator here knows the true initial azimuth); by default they are tilt only, as
    the gateway sends them. estimator_reset_at_s: the estimator is replaced by a fresh one
    then (as the pipeline does on a reconfiguration). The board is armed and the setpoint
    (``target_deg`` reference-frame Euler angles, ``lock`` per axis, default
    :data:`SCENARIO_LOCKS`) sent at t = 0; the slew scenario's own setpoints follow at their
    times. estimate=False runs no estimator (open loop only; the estimator columns are NaN).
    """
    from simulator import Board
    from simulator.scenarios import make_scenario

    send_drift = feedback if send_drift is None else send_drift
    send_reference = feedback if send_reference is None else send_reference
    send_calibration = feedback if send_calibration is None else send_calibration
    if (send_drift or send_reference or send_calibration or realign_at_s) and not estimate:
        raise ValueError("feedback needs the estimator (estimate=True)")
    lock = SCENARIO_LOCKS.get(scenario, (True, True, True)) if lock is None else lock
    gate = gate or FeedbackGate()
    board = Board(scenario, seed=seed, rate_hz=rate_hz, batch=10, **scenario_params)
    board.record_truth()
    rate = board.rate_hz
    step_n = max(board.batch, round(host_step_s * rate / board.batch) * board.batch)
    n_steps = max(1, math.ceil(duration_s * rate / step_n))
    # a command due within half a host step goes now (board times are not exact multiples)
    slack = 0.5 * step_n / rate
    events = make_scenario(scenario, **scenario_params).events(duration_s)
    calibrate = FrameCalibrator(Calibration.nominal())
    unwrap = TickUnwrapper()
    decoder = Decoder()
    host = Encoder()
    truth0 = board.truth()
    est = None
    if estimate:
        params = {"initial_azimuth_deg": math.degrees(float(truth0["euler_rad"][2]))}
        params.update(estimator_params or {})

        def fresh() -> Any:
            return make_estimator(
                "stabplat",
                rate_hz=rate,
                lever_arm_m=tuple(float(x) for x in Calibration.nominal().lever_arm_m),
                latitude_deg=float(board.engine.params.latitude_deg),
                **params,
            )

        est = fresh()
    reset_at = estimator_reset_at_s
    counters = {
        "references_sent": 0, "drift_sent": 0, "calibration_sent": 0, "nacks": 0, "acks": 0,
        "realigns": 0,
    }
    pending: list[Command] = [ModeCommand(ModeAction.ARM), _angle_setpoint(target_deg, lock)]
    commanded = np.asarray(target_deg, dtype=np.float64)
    changed_at = 0.0
    next_event = 0
    next_reference = 0.0
    next_drift = 0.0
    next_calibration = 0.0
    realigns = sorted(realign_at_s)
    rows: dict[str, list[float]] = {
        k: []
        for k in ("t", "tilt", "tmax", "az", "etilt", "eaz", "stilt", "saz", "scored", "btilt")
    }
    last_drift: tuple[float, float, float] | None = None
    last_calibration: tuple[float, ...] | None = None
    drift_log: list[tuple[float, tuple[float, float, float]]] = []
    for heartbeat in range(n_steps):
        t_now = board.time_s
        while next_event < len(events) and events[next_event].t_s <= t_now:
            ev = events[next_event]
            next_event += 1
            if ev.mode == "angle" and ev.target_deg is not None:
                commanded = np.asarray(ev.target_deg, dtype=np.float64)
                pending.append(_angle_setpoint(ev.target_deg, ev.lock))
                changed_at = t_now
        pending.append(Heartbeat(heartbeat))
        for command in pending:
            board.receive(host.encode(command))
        pending = []
        out = board.step(step_n)
        frames: list[Telemetry] = []
        for msg in decoder.feed(out):
            if isinstance(msg, Telemetry):
                frames.append(msg)
            elif isinstance(msg, Ack) and msg.command_type != MsgType.HEARTBEAT:
                counters["acks" if msg.ok else "nacks"] += 1
        truth = board.take_truth()  # every sample of the step
        q_true = truth["q"]
        t_board = float("nan")
        result = None
        if frames:
            samples = np.concatenate([f.samples for f in frames])
            t = unwrap.unwrap(samples["ticks"]) / raw.BOARD_TICK_HZ
            t_board = float(t[-1])
            if est is not None:
                if reset_at is not None and t_board >= reset_at:
                    est, reset_at = fresh(), None
                    counters["drift_before_reset"] = len(drift_log)
                gyro, acc, _, _ = calibrate(samples)
                result = est.update(t, gyro, acc)
        # commanded attitude: locked axes in the lock frame (gateway.lockframe: ENU, or with a
        # followed azimuth ENU turned by the true base heading), the followed azimuth at the
        # true platform's (so the tilt compares like with like); every sample is scored
        euler_true = quat.to_euler(q_true)
        euler_lock, heading = lock_frame_euler(q_true, truth["gimbal_rad"], lock[2])
        cmd = np.broadcast_to(np.radians(commanded), euler_true.shape).copy()
        if not lock[2]:
            cmd[:, 2] = euler_lock[:, 2]
        tilt = np.degrees(tilt_angle(from_lock_frame(cmd, heading), q_true))
        rows["t"].append(t_board)
        rows["tilt"].append(_rms(tilt))
        rows["tmax"].append(float(np.max(tilt)))
        rows["btilt"].append(_rms(np.degrees(tilt_angle(truth["board_q"], q_true))))
        if lock[2]:
            az_err = float(_wrap_deg(commanded[2] - math.degrees(euler_true[-1, 2])))
        else:
            az_err = float(_wrap_deg(commanded[2] - math.degrees(truth["gimbal_rad"][-1, 2])))
        rows["az"].append(az_err)
        rows["scored"].append(float(t_now - changed_at >= SETTLE_S or changed_at == 0.0))
        if result is not None and len(result.t):
            q_est = result.q[-1]
            sig = result.sigma_deg[-1]
            n = min(len(result.t), len(q_true))  # the rows of the step's last samples
            rows["etilt"].append(_rms(np.degrees(tilt_angle(result.q[-n:], q_true[-n:]))))
            rows["eaz"].append(
                float(_wrap_deg(math.degrees(quat.to_euler(q_est)[2] - euler_true[-1, 2])))
            )
            rows["stilt"].append(float(result.tilt_sigma_deg[-1]))  # azimuth-blind, as tilt
            rows["saz"].append(float(sig[2]))
            assert est is not None
            state = str(est.state)
            now = t_board
            if send_drift and now >= next_drift - slack:
                d = drift_correction(result, state, est.drift_sigma, gate, last_drift)
                if d is not None:
                    last_drift = d.drift
                    drift_log.append((now, d.drift))
                    pending.append(d)
                    counters["drift_sent"] += 1
                    next_drift = now + 1.0 / drift_hz
            if send_calibration and now >= next_calibration - slack:
                cal = gyro_calibration(
                    est.gyro_scale_misalignment, est.gyro_scale_sigma, state, gate,
                    last_calibration,
                )
                if cal is not None:
                    last_calibration = cal.correction
                    pending.append(cal)
                    counters["calibration_sent"] += 1
                    next_calibration = now + 1.0 / drift_hz
            realign = bool(realigns) and now >= realigns[0]
            if (send_reference and now >= next_reference - slack) or realign:
                ref = attitude_reference(result, state, gate, tilt_only=not reference_azimuth)
                if ref is not None:
                    pending.append(ref)
                    counters["references_sent"] += 1
                    next_reference = now + 1.0 / reference_hz
                    if realign:
                        realigns.pop(0)
                        counters["realigns"] += 1
        else:
            for key in ("etilt", "eaz", "stilt", "saz"):
                rows[key].append(float("nan"))
    counters["references_applied"] = board.references_applied
    return PointingRun(
        scenario=scenario,
        feedback=bool(send_drift or send_reference or send_calibration),
        t_s=np.asarray(rows["t"]),
        tilt_deg=np.asarray(rows["tilt"]),
        azimuth_deg=np.asarray(rows["az"]),
        estimator_tilt_deg=np.asarray(rows["etilt"]),
        estimator_azimuth_deg=np.asarray(rows["eaz"]),
        tilt_sigma_deg=np.asarray(rows["stilt"]),
        azimuth_sigma_deg=np.asarray(rows["saz"]),
        scored=np.asarray(rows["scored"]) > 0.5,
        board_tilt_deg=np.asarray(rows["btilt"]),
        tilt_max_deg=np.asarray(rows["tmax"]),
        counters=counters,
        faults=int(board.faults),
        drift_sent=drift_log,
        board_drift_correction=tuple(float(x) for x in board.engine.drift_correction),
        board_gyro_correction=board.engine.gyro_correction.copy(),
    )
