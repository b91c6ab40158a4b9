"""What the gateway feeds back to the board from its estimate, and when it trusts it.

Three commands close the paper's loop (gyro drift estimated with the accelerometers, the result
fed to the servo): DRIFT_CORRECTION, the estimated gyro drift that the board removes from its
rates; GYRO_CALIBRATION, the estimated gyro scale and misalignment that the board's rates are
turned by; and ATTITUDE_REFERENCE, the fused attitude of one past sample that re-anchors the
board's own gyro-integrated attitude (docs/protocol.md §8.5, §8.7, §8.8). All are built here,
as pure functions of one estimated block or of the estimator's calibration, and only from an
estimate that passes the gate of :class:`FeedbackGate` (docs/gateway.md, "Pointing
feedback"). Nothing here sends or blocks.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from protocol import raw
from protocol.messages import (
    DRIFT_LIMIT_RAD_S,
    GYRO_CORRECTION_LIMIT,
    Ack,
    AttitudeReference,
    DriftCorrection,
    GyroCalibration,
    NackReason,
)

__all__ = [
    "FeedbackGate",
    "attitude_reference",
    "drift_correction",
    "frame_end_ticks",
    "gyro_calibration",
    "stale_reference_renewal",
]

_DEG = math.pi / 180.0


@dataclass(frozen=True, slots=True)
class FeedbackGate:
    """When an estimate is good enough to steer the board with.

    Both commands need the estimator ``running`` (past its alignment, not diverged) and
    finite numbers. A drift component also needs its own 1-σ (``drift_sigma``, rad/s) at
    most ``max_drift_sigma_dps`` and its value within ``max_drift_dps`` (a plausibility
    bound: the gyro's turn-on bias is 0.05 °/s 1-σ) and the wire's ±0.05 rad/s; an estimator
    that reports no drift σ never has its drift sent. The attitude also needs the 1-σ of its
    tilt (the angle of the vertical, ``Estimate.tilt_sigma_deg``) at most
    ``max_tilt_sigma_deg`` (7.07°: 5° on each horizontal axis). Not the roll and pitch σ:
    on a tilted platform those gimbal-order Euler angles take in the azimuth's σ (a turn about
    the vertical changes them), which a tilt-only reference does not use; with the azimuth
    anchored too (``tilt_only=False``) they must also be within ``max_euler_sigma_deg``. An
    element of the gyro scale/misalignment estimate needs its 1-σ at most
    ``max_gyro_scale_sigma`` (against the prior's 1e-3 for a misalignment and 5e-3 for a
    scale error) and its value within ``max_gyro_scale``.
    """

    max_tilt_sigma_deg: float = 5.0 * math.sqrt(2.0)
    max_euler_sigma_deg: float = 5.0
    max_drift_sigma_dps: float = 0.01
    max_drift_dps: float = 1.0
    max_gyro_scale_sigma: float = 0.9e-3
    max_gyro_scale: float = 0.02

    def estimator_ready(self, state: str) -> bool:
        return state == "running"


def frame_end_ticks(t_board_s: float) -> int:
    """The u32 board ticks of a sample from its unwrapped board time (s)."""
    return round(t_board_s * raw.BOARD_TICK_HZ) & 0xFFFFFFFF


def drift_correction(
    estimate: Any,
    state: str,
    drift_sigma: Any,
    gate: FeedbackGate,
    previous: tuple[float, float, float] | None = None,
) -> DriftCorrection | None:
    """The drift to send from the last row of ``estimate``, or None when there is nothing new.

    Per axis: a component whose σ (``drift_sigma (3,)`` rad/s) is within the gate and whose
    value is plausible is the estimate's; any other keeps ``previous`` (the last value sent,
    i.e. the board's; zero when nothing was sent yet). So an axis whose drift the platform
    cannot observe (the vertical one at rest, docs/estimator.md) is simply not corrected, and
    an estimator reset never undoes what was learnt. None: no axis is trusted (the estimator
    not running, no σ, non-finite numbers).
    """
    if not gate.estimator_ready(state) or estimate is None or len(estimate.t) == 0:
        return None
    if drift_sigma is None:
        return None
    d = np.asarray(estimate.drift, dtype=np.float64).reshape(-1, 3)[-1]
    sigma = np.asarray(drift_sigma, dtype=np.float64).reshape(-1)
    if sigma.shape != (3,):
        return None
    bound = min(gate.max_drift_dps * _DEG, DRIFT_LIMIT_RAD_S)
    trusted = (
        np.isfinite(d) & np.isfinite(sigma) & (sigma <= gate.max_drift_sigma_dps * _DEG)
        & (np.abs(d) <= bound)
    )
    if not np.any(trusted):
        return None
    base = np.zeros(3) if previous is None else np.asarray(previous, dtype=np.float64)
    out = np.where(trusted, d, base)
    return DriftCorrection(drift=(float(out[0]), float(out[1]), float(out[2])))


def attitude_reference(
    estimate: Any, state: str, gate: FeedbackGate, *, tilt_only: bool = True
) -> AttitudeReference | None:
    """The last row's attitude as an ATTITUDE_REFERENCE for that sample, or None.

    tilt_only (the gateway's default): the board corrects its vertical and keeps its own
    azimuth; False also anchors its azimuth on the estimate's (which needs an estimator that
    knows the platform's initial azimuth: ``estimator.initial_azimuth_deg``).

    The last row must be the last sample of a telemetry frame (the pipeline's estimated blocks
    always end on one; docs/protocol.md §8.7): ``t (M,)`` s of unwrapped board time,
    ``q (M, 4)`` platform → reference, ``sigma_deg (M, 3)``, ``tilt_sigma_deg (M,)``.
    """
    if not gate.estimator_ready(state) or estimate is None or len(estimate.t) == 0:
        return None
    q = np.asarray(estimate.q, dtype=np.float64).reshape(-1, 4)[-1]
    sigma = np.asarray(estimate.sigma_deg, dtype=np.float64).reshape(-1, 3)[-1]
    # the tilt's own σ (azimuth-blind), not the Euler roll/pitch σ: at a non-zero pitch those
    # take in the azimuth's (unobservable, tens of degrees), which the reference does not touch
    tilt_sigma = float(np.asarray(estimate.tilt_sigma_deg, dtype=np.float64).reshape(-1)[-1])
    t_last = float(np.asarray(estimate.t, dtype=np.float64).reshape(-1)[-1])
    if not (np.all(np.isfinite(q)) and math.isfinite(tilt_sigma) and math.isfinite(t_last)):
        return None
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > 1e-6 or not tilt_sigma <= gate.max_tilt_sigma_deg:
        return None
    if not tilt_only and not np.all(sigma[:2] <= gate.max_euler_sigma_deg):
        return None
    q = q / norm
    return AttitudeReference(
        ticks=frame_end_ticks(t_last),
        q=(float(q[0]), float(q[1]), float(q[2]), float(q[3])),
        tilt_only=tilt_only,
    )


def stale_reference_renewal(
    newest: Callable[[], AttitudeReference | None],
) -> Callable[[Ack], AttitudeReference | None]:
    """What to send when the board refuses an ATTITUDE_REFERENCE: ``newest()`` (the reference
    of the newest trusted estimate) if the nack says OUT_OF_RANGE, else None.

    The board finds the reference's sample in a history of its last 256 frames (0.51 s at
    5 kHz, docs/protocol.md §8.7); on a loaded host the estimate a realign was built from can
    be older than that by the time it lands, and while the host's reader catches up after a
    stall the newest estimate can still be (the command sender renews within the command's
    retries). A quaternion off the unit sphere is refused with the same reason, but
    ``newest()`` only builds normalised ones, so a renewal cannot repeat that fault. Any other
    reason (NOT_ARMED, ...) is reported as it is.
    """

    def renew(ack: Ack) -> AttitudeReference | None:
        return newest() if ack.reason == NackReason.OUT_OF_RANGE else None

    return renew


def gyro_calibration(
    scale_misalignment: Any,
    sigma: Any,
    state: str,
    gate: FeedbackGate,
    previous: tuple[float, ...] | None = None,
) -> GyroCalibration | None:
    """The gyro scale/misalignment δM to send, or None when no element is trusted.

    ``scale_misalignment (3, 3)`` the estimator's δM and ``sigma (3, 3)`` its 1-σ per
    element (``estimator.gyro_scale_misalignment``, ``.gyro_scale_sigma``). As for the drift,
    per element: one whose σ is within the gate and whose value is plausible is the
    estimate's, any other keeps ``previous`` (the last sent, i.e. the board's; zero at
    first). So on a platform that never turns (δM unobservable) nothing is ever sent, and on
    a turntable only the column of the table's axis is. None: the estimator not running, no
    calibration estimate (another estimator), or nothing trusted.
    """
    if not gate.estimator_ready(state) or scale_misalignment is None or sigma is None:
        return None
    dm = np.asarray(scale_misalignment, dtype=np.float64).reshape(-1)
    sd = np.asarray(sigma, dtype=np.float64).reshape(-1)
    if dm.shape != (9,) or sd.shape != (9,):
        return None
    bound = min(gate.max_gyro_scale, GYRO_CORRECTION_LIMIT)
    trusted = (
        np.isfinite(dm) & np.isfinite(sd) & (sd <= gate.max_gyro_scale_sigma)
        & (np.abs(dm) <= bound)
    )
    if not np.any(trusted):
        return None
    base = np.zeros(9) if previous is None else np.asarray(previous, dtype=np.float64)
    out = np.where(trusted, dm, base)
    return GyroCalibration(correction=tuple(float(v) for v in out))  # type: ignore[arg-type]
