"""The frame a locked setpoint's angles are in (docs/protocol.md §8.1), for the host's views.

With a locked azimuth the locked angles are Euler angles (gimbal order ``Rx·Ry·Rz``) of the
platform in the reference frame (ENU). With a followed azimuth they are Euler angles of the
platform in the reference frame turned about Up by the base's heading: a locked roll and pitch
then lean the table relative to the base's heading, which only the vertical decides, so an
error in the heading (the gyros' vertical drift, unobservable on most bases) does not tilt
the platform. The base's heading is that of its X axis, ``atan2(R_base[1,0], R_base[0,0])``
with ``q_base = q ⊗ q_gimbal*`` and ``q_gimbal = Rx(roll)·Ry(pitch)·Rz(azimuth)`` of the
gimbal angles. The simulated board (``simulator._kernels.run_block``) does the same on its
own estimate and encoders.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from numpy.typing import ArrayLike

from estimator import quaternion as quat

__all__ = ["base_heading", "lock_frame_euler", "from_lock_frame"]

FloatArray = npt.NDArray[np.float64]


def _heading_quat(psi: FloatArray, sign: float) -> FloatArray:
    half = 0.5 * np.asarray(psi, dtype=np.float64)
    q = np.zeros(half.shape + (4,))
    q[..., 0] = np.cos(half)
    q[..., 3] = sign * np.sin(half)
    return q


def base_heading(q: ArrayLike, gimbal_rad: ArrayLike) -> FloatArray:
    """Heading (rad, ENU: from East towards North) of the base's X axis, ``(M,)``, from the
    platform attitude ``q (M, 4)`` (platform → ENU) and the gimbal angles ``(M, 3)`` rad."""
    base = quat.multiply(q, quat.conjugate(quat.from_euler(gimbal_rad)))
    w, x, y, z = (base[..., i] for i in range(4))
    return np.asarray(np.arctan2(2.0 * (x * y + w * z), 1.0 - 2.0 * (y * y + z * z)))


def lock_frame_euler(
    q: ArrayLike, gimbal_rad: ArrayLike, azimuth_locked: bool
) -> tuple[FloatArray, FloatArray]:
    """``(euler (M, 3) rad, heading (M,) rad)``: the platform's Euler angles in the lock
    frame, and the heading that frame is turned by (zero with a locked azimuth)."""
    q = np.asarray(q, dtype=np.float64)
    if azimuth_locked:
        return quat.to_euler(q), np.zeros(q.shape[:-1])
    psi = base_heading(q, gimbal_rad)
    return quat.to_euler(quat.multiply(_heading_quat(psi, -1.0), q)), psi


def from_lock_frame(euler_rad: ArrayLike, heading_rad: ArrayLike) -> FloatArray:
    """The attitude ``(M, 4)`` (platform → ENU) of Euler angles in a lock frame turned by
    ``heading_rad``: ``Rz(heading) ⊗ q(euler)``."""
    return quat.multiply(_heading_quat(np.asarray(heading_rad), 1.0), quat.from_euler(euler_rad))
