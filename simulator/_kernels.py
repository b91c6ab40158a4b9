"""The jitted inner loops of the simulator: plant, sensors and the board's servo firmware.

One call of `run_block` advances the closed loop by n samples: gimbal dynamics on the moving
base, the true platform attitude and rates, the gyro and accelerometer signals with their
errors, the F2812 ADC and encoders, then the board's double loop, whose motor torque acts on the
next sample (one sample of computation delay, as on the real board). Random numbers come in
pre-drawn per block (vectorised numpy), so the kernel holds no random state.

Conventions (docs/architecture.md): quaternions Hamilton, scalar first, platform -> reference;
Euler angles in gimbal order R = Rx(roll) Ry(pitch) Rz(azimuth). These products re-implement
`estimator.quaternion` for numba and are tested against scipy. Nothing here does I/O, allocates
per sample or knows about the wire.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt
from numba import njit

__all__ = [
    "C_ANGLE_LIMIT",
    "C_LOCK",
    "C_POS_KI",
    "C_POS_KP",
    "C_RATE_KI",
    "C_RATE_KP",
    "C_RATE_LIMIT",
    "C_STOW",
    "C_TARGET",
    "C_TORQUE_FAULT_S",
    "C_TORQUE_LIMIT",
    "FLAG_ACC_SAT",
    "FLAG_ANGLE_LIMIT",
    "FLAG_GYRO_SAT",
    "FLAG_TORQUE_FAULT",
    "FLAG_TORQUE_SAT",
    "MODE_ANGLE",
    "MODE_DISARMED",
    "MODE_ESTOP",
    "MODE_NEUTRAL",
    "MODE_RATE",
    "MODE_STOW",
    "NCTL",
    "NRANDOM",
    "NSTATE",
    "P_COULOMB",
    "P_INERTIA",
    "P_VISCOUS",
    "S_FIRST",
    "S_OM",
    "S_QEST",
    "S_TH",
    "S_THD",
    "euler_from_quat",
    "quat_from_euler",
    "quat_multiply",
    "quat_rotate",
    "run_block",
]

# --- board modes (protocol.BoardMode values) --------------------------------------------------
MODE_DISARMED = 0
MODE_STOW = 1
MODE_NEUTRAL = 2
MODE_ANGLE = 3
MODE_RATE = 4
MODE_ESTOP = 5

# --- per-sample flags (the per-sample bits of protocol.SampleStatus, plus one for the batch) --
FLAG_GYRO_SAT = 1
FLAG_ACC_SAT = 2
FLAG_TORQUE_SAT = 4
FLAG_ANGLE_LIMIT = 1 << 11
# board-internal (never on the wire): an axis's motor command has been clipped for
# C_TORQUE_FAULT_S without a break, i.e. the motor cannot do what the loop asks (a stall)
FLAG_TORQUE_FAULT = 1 << 12

# --- state vector layout ----------------------------------------------------------------------
S_TH = 0  # (3) gimbal angles roll, pitch, azimuth, rad (relative to the carrier)
S_THD = 3  # (3) gimbal rates relative to the carrier, rad/s
S_OM = 6  # (3) inertial rate of each gimbal about its own axis, rad/s
S_TAU = 9  # (3) motor torque applied now, N·m
S_GLP = 12  # (3) gyro low-pass state, rad/s
S_ALP = 15  # (6) accelerometer low-pass state, m/s²
S_GM = 21  # (3) Gauss–Markov bias state, rad/s
S_WPREV = 24  # (3) previous inertial platform rate (for the angular acceleration), rad/s
S_QEST = 27  # (4) the board's attitude estimate, platform -> reference
S_IRATE = 31  # (3) rate-loop integrators, rad
S_IPOS = 34  # (3) position-loop integrators, rad·s
S_OBS_TH = 37  # (3) encoder tracking observer angle, rad
S_OBS_W = 40  # (3) encoder tracking observer rate, rad/s
S_FIRST = 43  # 1.0 before the first sample
S_TSAT = 44  # (3) time each motor command has been clipped without a break, s
NSTATE = 47

# --- plant table rows (3 axes each) -----------------------------------------------------------
P_INERTIA = 0  # kg·m²
P_VISCOUS = 1  # N·m·s/rad
P_COULOMB = 2  # N·m
NPLANT = 3

# --- controller table rows (3 axes each) ------------------------------------------------------
C_RATE_KP = 0  # N·m/(rad/s)
C_RATE_KI = 1  # N·m/rad
C_POS_KP = 2  # 1/s
C_POS_KI = 3  # 1/s²
C_ANGLE_LIMIT = 4  # rad, 0 = none
C_RATE_LIMIT = 5  # rad/s
C_TORQUE_LIMIT = 6  # N·m
C_TARGET = 7  # rad (angle) or rad/s (rate)
C_LOCK = 8  # 1 = stabilise in the reference frame, 0 = follow the base
C_STOW = 9  # rad, stow angles
C_TORQUE_FAULT_S = 10  # s of unbroken clipping that latches the TORQUE_LIMIT fault
NCTL = 11

# --- random numbers per sample: gyro white (3), GM drive (3), acc white (6), ADC (9) ----------
R_GYRO = 0
R_GM = 3
R_ACC = 6
R_ADC = 12
NRANDOM = 21

_TWO_PI = 2.0 * math.pi

# Every kernel: cached, and with no C-callable wrapper (nothing here is a first-class function
# value); that wrapper is compiled with each kernel otherwise, a cost of every first start.
_JIT: dict[str, Any] = {"cache": True, "no_cfunc_wrapper": True}


@njit(**_JIT)
def quat_multiply(
    aw: float, ax: float, ay: float, az: float, bw: float, bx: float, by: float, bz: float
) -> tuple[float, float, float, float]:
    """Hamilton product a ⊗ b of scalar-first quaternions."""
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


@njit(**_JIT)
def quat_rotate(
    qw: float, qx: float, qy: float, qz: float, vx: float, vy: float, vz: float
) -> tuple[float, float, float]:
    """q ⊗ v ⊗ q* for a unit quaternion q (platform -> reference when v is in the platform)."""
    # v + 2 w (u × v) + 2 u × (u × v), u = vector part
    tx = 2.0 * (qy * vz - qz * vy)
    ty = 2.0 * (qz * vx - qx * vz)
    tz = 2.0 * (qx * vy - qy * vx)
    return (
        vx + qw * tx + (qy * tz - qz * ty),
        vy + qw * ty + (qz * tx - qx * tz),
        vz + qw * tz + (qx * ty - qy * tx),
    )


@njit(**_JIT)
def quat_from_euler(roll: float, pitch: float, azimuth: float) -> tuple[float, float, float, float]:
    """Quaternion of R = Rx(roll) Ry(pitch) Rz(azimuth) (gimbal order)."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    ca, sa = math.cos(0.5 * azimuth), math.sin(0.5 * azimuth)
    # qx(roll) ⊗ qy(pitch)
    w, x, y, z = cr * cp, sr * cp, cr * sp, sr * sp
    # ⊗ qz(azimuth)
    return (w * ca - z * sa, x * ca + y * sa, y * ca - x * sa, z * ca + w * sa)


@njit(**_JIT)
def euler_from_quat(qw: float, qx: float, qy: float, qz: float) -> tuple[float, float, float]:
    """(roll, pitch, azimuth) of R = Rx Ry Rz from a unit quaternion; pitch in [-pi/2, pi/2]."""
    r00 = 1.0 - 2.0 * (qy * qy + qz * qz)
    r01 = 2.0 * (qx * qy - qw * qz)
    r02 = 2.0 * (qx * qz + qw * qy)
    r12 = 2.0 * (qy * qz - qw * qx)
    r22 = 1.0 - 2.0 * (qx * qx + qy * qy)
    s = min(1.0, max(-1.0, r02))
    return (math.atan2(-r12, r22), math.asin(s), math.atan2(-r01, r00))


@njit(**_JIT)
def _wrap(a: float) -> float:
    """Angle into [-pi, pi)."""
    return a - _TWO_PI * math.floor((a + math.pi) / _TWO_PI)


@njit(**_JIT)
def _friction_step(
    v: float, tau: float, inertia: float, viscous: float, coulomb: float, dt: float
) -> float:
    """New relative rate after one step with viscous + Coulomb friction (implicit Coulomb:
    the gimbal sticks when the friction impulse can stop it, so there is no chatter)."""
    v_pred = v + (tau - viscous * v) * dt / inertia
    impulse = coulomb * dt / inertia
    if abs(v_pred) <= impulse:
        return 0.0
    return v_pred - math.copysign(impulse, v_pred)


@njit(**_JIT)
def _resolve(
    ex: float, ey: float, ez: float, pitch: float, azimuth: float
) -> tuple[float, float, float]:
    """Platform-frame vector -> gimbal axes (roll, pitch, azimuth): the azimuth resolver (ACR)
    rotates by the azimuth angle, the secant resolver (SR) divides the roll channel by
    cos(pitch). This is the inverse of the gimbal Jacobian, see docs/simulator.md."""
    ca, sa = math.cos(azimuth), math.sin(azimuth)
    cp = math.cos(pitch)
    if abs(cp) < 0.02:
        cp = math.copysign(0.02, cp)
    roll_part = ex * ca - ey * sa
    g_roll = roll_part / cp
    g_pitch = ex * sa + ey * ca
    g_az = ez - math.sin(pitch) * g_roll
    return g_roll, g_pitch, g_az


@njit(**_JIT)
def run_block(
    dt: float,
    base_q: npt.NDArray[np.float64],
    base_w: npt.NDArray[np.float64],
    base_acc: npt.NDArray[np.float64],
    rnd: npt.NDArray[np.float64],
    state: npt.NDArray[np.float64],
    plant: npt.NDArray[np.float64],
    ctl: npt.NDArray[np.float64],
    mode: int,
    earth_enu: npt.NDArray[np.float64],
    board_earth_enu: npt.NDArray[np.float64],
    gravity: float,
    drift_correction: npt.NDArray[np.float64],
    gyro_correction: npt.NDArray[np.float64],
    gyro_m: npt.NDArray[np.float64],
    gyro_g: npt.NDArray[np.float64],
    gyro_bias: npt.NDArray[np.float64],
    gyro_gm: npt.NDArray[np.float64],
    gyro_sigma: npt.NDArray[np.float64],
    gyro_alpha: float,
    gyro_range: float,
    acc_pos: npt.NDArray[np.float64],
    acc_axis: npt.NDArray[np.float64],
    acc_scale: npt.NDArray[np.float64],
    acc_bias: npt.NDArray[np.float64],
    acc_sigma: npt.NDArray[np.float64],
    acc_alpha: float,
    acc_range: float,
    adc_gyro_off: npt.NDArray[np.float64],
    adc_gyro_gain: npt.NDArray[np.float64],
    fw_gyro_inv: npt.NDArray[np.float64],
    adc_acc_off: npt.NDArray[np.float64],
    adc_acc_gain: npt.NDArray[np.float64],
    adc_sigma: float,
    adc_max: float,
    enc_rad_per_count: float,
    enc_counts: float,
    obs_k1: float,
    obs_k2: float,
    motor_full_scale: float,
    out_gyro: npt.NDArray[np.uint16],
    out_acc: npt.NDArray[np.uint16],
    out_enc: npt.NDArray[np.uint16],
    out_motor: npt.NDArray[np.int16],
    out_flags: npt.NDArray[np.uint16],
    out_q: npt.NDArray[np.float64],
    out_rate: npt.NDArray[np.float64],
    out_drift: npt.NDArray[np.float64],
    out_gimbal: npt.NDArray[np.float64],
    out_force: npt.NDArray[np.float64],
    out_board_q: npt.NDArray[np.float64],
) -> None:
    """Advance the closed loop by n = len(base_q) samples.

    base_q (n, 4) base -> reference; base_w (n, 3) rad/s, base rate relative to the reference
    in the base frame; base_acc (n, 3) m/s², kinematic acceleration of the platform centre in
    the reference frame; rnd (n, NRANDOM) standard normals. `state` is updated in place.
    Outputs (n, ...) are written in place: raw codes as on the wire, and the truth (q (n, 4),
    inertial rate (n, 3) platform frame, drift (n, 3), gimbal angles and rates (n, 6),
    specific force at the centre (n, 3) platform frame, board attitude estimate (n, 4)).
    """
    n = base_q.shape[0]
    motors_on = mode != MODE_DISARMED and mode != MODE_ESTOP
    g_lp = np.empty(3)
    a_lp = np.empty(6)
    g_code = np.empty(3)
    a_val = np.empty(6)
    for i in range(3):
        g_lp[i] = state[S_GLP + i]
    for j in range(6):
        a_lp[j] = state[S_ALP + j]
    for k in range(n):
        # ---------------- plant: gimbals on the moving base -----------------------------------
        for i in range(3):
            state[S_TH + i] += state[S_THD + i] * dt
        th0, th1, th2 = state[S_TH], state[S_TH + 1], state[S_TH + 2]
        c0, s0 = math.cos(th0), math.sin(th0)
        c1, s1 = math.cos(th1), math.sin(th1)
        c2, s2 = math.cos(th2), math.sin(th2)
        wbx, wby, wbz = base_w[k, 0], base_w[k, 1], base_w[k, 2]
        # Each gimbal keeps its inertial rate about its own axis; the carrier's rate about that
        # axis (p) and the friction couple the base motion in (docs/simulator.md, "Gimbals").
        p = wbx
        v = _friction_step(
            state[S_OM] - p, state[S_TAU], plant[P_INERTIA, 0], plant[P_VISCOUS, 0],
            plant[P_COULOMB, 0], dt,
        )
        state[S_OM] = v + p
        state[S_THD] = v
        w1x = wbx + v
        w1y = c0 * wby + s0 * wbz
        w1z = -s0 * wby + c0 * wbz
        p = w1y
        v = _friction_step(
            state[S_OM + 1] - p, state[S_TAU + 1], plant[P_INERTIA, 1], plant[P_VISCOUS, 1],
            plant[P_COULOMB, 1], dt,
        )
        state[S_OM + 1] = v + p
        state[S_THD + 1] = v
        w2x = c1 * w1x - s1 * w1z
        w2y = w1y + v
        w2z = s1 * w1x + c1 * w1z
        p = w2z
        v = _friction_step(
            state[S_OM + 2] - p, state[S_TAU + 2], plant[P_INERTIA, 2], plant[P_VISCOUS, 2],
            plant[P_COULOMB, 2], dt,
        )
        state[S_OM + 2] = v + p
        state[S_THD + 2] = v
        wpx = c2 * w2x + s2 * w2y
        wpy = -s2 * w2x + c2 * w2y
        wpz = w2z + v
        # platform attitude: q_base ⊗ qx(roll) ⊗ qy(pitch) ⊗ qz(azimuth)
        gw, gx, gy, gz = quat_from_euler(th0, th1, th2)
        qw, qx, qy, qz = quat_multiply(
            base_q[k, 0], base_q[k, 1], base_q[k, 2], base_q[k, 3], gw, gx, gy, gz
        )
        nq = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        qw, qx, qy, qz = qw * nq, qx * nq, qy * nq, qz * nq
        # inertial rate = rate relative to the reference + Earth rate, platform frame
        ex_, ey_, ez_ = quat_rotate(qw, -qx, -qy, -qz, earth_enu[0], earth_enu[1], earth_enu[2])
        wx, wy, wz = wpx + ex_, wpy + ey_, wpz + ez_
        if state[S_FIRST] > 0.5:
            epx = 0.0
            epy = 0.0
            epz = 0.0
            state[S_FIRST] = 0.0
        else:
            epx = (wx - state[S_WPREV]) / dt
            epy = (wy - state[S_WPREV + 1]) / dt
            epz = (wz - state[S_WPREV + 2]) / dt
        state[S_WPREV], state[S_WPREV + 1], state[S_WPREV + 2] = wx, wy, wz
        # specific force at the centre, platform frame: f = R^T (a - g_vec), g_vec = (0, 0, -g)
        fx, fy, fz = quat_rotate(
            qw, -qx, -qy, -qz, base_acc[k, 0], base_acc[k, 1], base_acc[k, 2] + gravity
        )

        # ---------------- gyros ---------------------------------------------------------------
        flags = 0
        for i in range(3):
            x = (
                gyro_m[i, 0] * wx + gyro_m[i, 1] * wy + gyro_m[i, 2] * wz
                + gyro_g[i, 0] * fx + gyro_g[i, 1] * fy + gyro_g[i, 2] * fz
                + gyro_sigma[i] * rnd[k, R_GYRO + i]
            )
            b = gyro_gm[0, i] * state[S_GM + i] + gyro_gm[1, i] * rnd[k, R_GM + i]
            state[S_GM + i] = b
            drift = gyro_bias[i] + b
            out_drift[k, i] = drift
            # the filter's output at t_k has seen the rate up to t_k; the rate w of this step
            # is that of the interval after t_k, so it enters the filter after the sample
            # (docs/simulator.md, "Sample timing": a sample knows nothing of the future)
            y = g_lp[i] + drift
            g_lp[i] = gyro_alpha * g_lp[i] + (1.0 - gyro_alpha) * x
            if y > gyro_range:
                y = gyro_range
            elif y < -gyro_range:
                y = -gyro_range
            g_code[i] = y
        for i in range(3):
            c = adc_gyro_off[i] + adc_sigma * rnd[k, R_ADC + i]
            for m in range(3):
                c += adc_gyro_gain[i, m] * g_code[m]
            c = math.floor(c + 0.5)
            if c <= 0.0:
                c = 0.0
                flags |= FLAG_GYRO_SAT
            elif c >= adc_max:
                c = adc_max
                flags |= FLAG_GYRO_SAT
            out_gyro[k, i] = np.uint16(c)
            g_code[i] = c

        # ---------------- accelerometers: eq. 2, a = f + w x (w x r) + e x r ------------------
        for j in range(6):
            rx, ry, rz = acc_pos[j, 0], acc_pos[j, 1], acc_pos[j, 2]
            # w x r, then w x (w x r), and e x r
            cx = wy * rz - wz * ry
            cy = wz * rx - wx * rz
            cz = wx * ry - wy * rx
            ax = fx + (wy * cz - wz * cy) + (epy * rz - epz * ry)
            ay = fy + (wz * cx - wx * cz) + (epz * rx - epx * rz)
            az = fz + (wx * cy - wy * cx) + (epx * ry - epy * rx)
            s = acc_axis[j, 0] * ax + acc_axis[j, 1] * ay + acc_axis[j, 2] * az
            x = acc_scale[j] * s + acc_bias[j] + acc_sigma[j] * rnd[k, R_ACC + j]
            a_lp[j] = acc_alpha * a_lp[j] + (1.0 - acc_alpha) * x
            y = a_lp[j]
            if y > acc_range:
                y = acc_range
            elif y < -acc_range:
                y = -acc_range
            a_val[j] = y
        for j in range(6):
            c = adc_acc_off[j] + adc_sigma * rnd[k, R_ADC + 3 + j]
            for m in range(6):
                c += adc_acc_gain[j, m] * a_val[m]
            c = math.floor(c + 0.5)
            if c <= 0.0:
                c = 0.0
                flags |= FLAG_ACC_SAT
            elif c >= adc_max:
                c = adc_max
                flags |= FLAG_ACC_SAT
            out_acc[k, j] = np.uint16(c)

        # ---------------- encoders (16 bit absolute) ------------------------------------------
        enc0 = 0.0
        enc1 = 0.0
        enc2 = 0.0
        for i in range(3):
            cnt = math.floor(state[S_TH + i] / enc_rad_per_count + 0.5)
            cnt = cnt - enc_counts * math.floor(cnt / enc_counts)
            out_enc[k, i] = np.uint16(cnt)
            ang = _wrap(cnt * enc_rad_per_count)
            if i == 0:
                enc0 = ang
            elif i == 1:
                enc1 = ang
            else:
                enc2 = ang

        # ---------------- truth out -----------------------------------------------------------
        out_q[k, 0], out_q[k, 1], out_q[k, 2], out_q[k, 3] = qw, qx, qy, qz
        out_rate[k, 0], out_rate[k, 1], out_rate[k, 2] = wx, wy, wz
        for i in range(3):
            out_gimbal[k, i] = state[S_TH + i]
            out_gimbal[k, 3 + i] = state[S_THD + i]
        out_force[k, 0], out_force[k, 1], out_force[k, 2] = fx, fy, fz

        # ---------------- board firmware: the double loop -------------------------------------
        # gyro codes -> rad/s with the nominal calibration, minus the host's drift correction,
        # then turned by the host's scale/misalignment correction C = (I + δM)⁻¹
        # (docs/protocol.md §8.5, §8.8; the identity until the host sends one)
        nx = -drift_correction[0]
        ny = -drift_correction[1]
        nz = -drift_correction[2]
        for m in range(3):
            d = g_code[m] - adc_gyro_off[m]
            nx += fw_gyro_inv[0, m] * d
            ny += fw_gyro_inv[1, m] * d
            nz += fw_gyro_inv[2, m] * d
        mx = gyro_correction[0, 0] * nx + gyro_correction[0, 1] * ny + gyro_correction[0, 2] * nz
        my = gyro_correction[1, 0] * nx + gyro_correction[1, 1] * ny + gyro_correction[1, 2] * nz
        mz = gyro_correction[2, 0] * nx + gyro_correction[2, 1] * ny + gyro_correction[2, 2] * nz
        bw_, bx_, by_, bz_ = (
            state[S_QEST], state[S_QEST + 1], state[S_QEST + 2], state[S_QEST + 3]
        )
        # Earth rate with the board's own latitude and attitude (eq. 6 coupling terms)
        ex_, ey_, ez_ = quat_rotate(
            bw_, -bx_, -by_, -bz_, board_earth_enu[0], board_earth_enu[1], board_earth_enu[2]
        )
        mx -= ex_
        my -= ey_
        mz -= ez_
        # exact exponential map, q <- q ⊗ exp(w dt / 2)  (eq. 4-5, corrected)
        wn = math.sqrt(mx * mx + my * my + mz * mz)
        half = 0.5 * wn * dt
        sk = math.sin(half) / wn if wn > 1e-15 else 0.5 * dt
        bw_, bx_, by_, bz_ = quat_multiply(
            bw_, bx_, by_, bz_, math.cos(half), sk * mx, sk * my, sk * mz
        )
        nq = 1.0 / math.sqrt(bw_ * bw_ + bx_ * bx_ + by_ * by_ + bz_ * bz_)
        bw_, bx_, by_, bz_ = bw_ * nq, bx_ * nq, by_ * nq, bz_ * nq
        state[S_QEST], state[S_QEST + 1], state[S_QEST + 2], state[S_QEST + 3] = (
            bw_, bx_, by_, bz_
        )
        out_board_q[k, 0], out_board_q[k, 1] = bw_, bx_
        out_board_q[k, 2], out_board_q[k, 3] = by_, bz_

        # encoder tracking observer: relative gimbal rates for the follow (encoder) loops
        for i in range(3):
            enc = enc0 if i == 0 else (enc1 if i == 1 else enc2)
            err = _wrap(enc - state[S_OBS_TH + i])
            state[S_OBS_TH + i] = _wrap(
                state[S_OBS_TH + i] + (state[S_OBS_W + i] + obs_k1 * err) * dt
            )
            state[S_OBS_W + i] += obs_k2 * err * dt

        # platform-frame rates resolved onto the gimbal axes (ACR + SR)
        r0, r1, r2 = _resolve(mx, my, mz, enc1, enc2)
        if not motors_on:
            for i in range(3):
                state[S_TAU + i] = 0.0
                state[S_IRATE + i] = 0.0
                state[S_IPOS + i] = 0.0
                state[S_TSAT + i] = 0.0
                out_motor[k, i] = 0
            out_flags[k] = flags
            continue

        # outer loop: angle errors on the gimbal axes
        if mode == MODE_ANGLE:
            # the frame the locked angles are in (docs/protocol.md §8.1): the reference frame
            # when the azimuth is locked; with a followed azimuth, the reference frame turned
            # about Up by the base's heading, so a locked roll/pitch leans the table relative
            # to the base's heading and needs no heading knowledge (only the vertical)
            hw, hz = 1.0, 0.0
            if ctl[C_LOCK, 2] <= 0.5:
                gw, gx, gy, gz = quat_from_euler(enc0, enc1, enc2)
                pw, px, py, pz = quat_multiply(bw_, bx_, by_, bz_, gw, -gx, -gy, -gz)
                psi = math.atan2(2.0 * (px * py + pw * pz), 1.0 - 2.0 * (py * py + pz * pz))
                hw, hz = math.cos(0.5 * psi), math.sin(0.5 * psi)
            lw, lx, ly, lz = quat_multiply(hw, 0.0, 0.0, -hz, bw_, bx_, by_, bz_)
            er, ep, ea = euler_from_quat(lw, lx, ly, lz)
            tr = ctl[C_TARGET, 0] if ctl[C_LOCK, 0] > 0.5 else er
            tp = ctl[C_TARGET, 1] if ctl[C_LOCK, 1] > 0.5 else ep
            ta = ctl[C_TARGET, 2] if ctl[C_LOCK, 2] > 0.5 else ea
            tw, tx, ty, tz = quat_from_euler(tr, tp, ta)
            tw, tx, ty, tz = quat_multiply(hw, 0.0, 0.0, hz, tw, tx, ty, tz)
            dw, dx, dy, dz = quat_multiply(bw_, -bx_, -by_, -bz_, tw, tx, ty, tz)
            sg = 2.0 if dw >= 0.0 else -2.0
            a0, a1, a2 = _resolve(sg * dx, sg * dy, sg * dz, enc1, enc2)
        else:
            a0 = 0.0
            a1 = 0.0
            a2 = 0.0
        for i in range(3):
            enc = enc0 if i == 0 else (enc1 if i == 1 else enc2)
            lock = ctl[C_LOCK, i] > 0.5 and mode in (MODE_ANGLE, MODE_RATE)
            if mode == MODE_RATE:
                cmd = ctl[C_TARGET, i]
            else:
                if mode == MODE_ANGLE:
                    if lock:
                        err = a0 if i == 0 else (a1 if i == 1 else a2)
                    else:
                        err = _wrap(ctl[C_TARGET, i] - enc)
                elif mode == MODE_STOW:
                    err = _wrap(ctl[C_STOW, i] - enc)
                else:  # NEUTRAL: follow the base at zero
                    err = _wrap(-enc)
                state[S_IPOS + i] += err * dt
                cmd = ctl[C_POS_KP, i] * err + ctl[C_POS_KI, i] * state[S_IPOS + i]
            lim = ctl[C_RATE_LIMIT, i]
            if cmd > lim:
                cmd = lim
            elif cmd < -lim:
                cmd = -lim
            alim = ctl[C_ANGLE_LIMIT, i]
            if alim > 0.0 and abs(enc) >= alim and cmd * enc > 0.0:
                # at a mechanical limit: drive back inside instead of further out
                cmd = ctl[C_POS_KP, i] * (math.copysign(alim, enc) - enc)
                flags |= FLAG_ANGLE_LIMIT
            # inner loop: gyro rate (lock) or encoder rate (follow)
            gyro_rate = r0 if i == 0 else (r1 if i == 1 else r2)
            meas = gyro_rate if lock else state[S_OBS_W + i]
            e = cmd - meas
            tau = ctl[C_RATE_KP, i] * e + ctl[C_RATE_KI, i] * state[S_IRATE + i]
            tlim = ctl[C_TORQUE_LIMIT, i]
            saturated = False
            if tau > tlim:
                tau = tlim
                saturated = True
            elif tau < -tlim:
                tau = -tlim
                saturated = True
            if not (saturated and tau * e > 0.0):  # conditional integration (anti-windup)
                state[S_IRATE + i] += e * dt
            code = math.floor(tau / tlim * motor_full_scale + 0.5) if tlim > 0.0 else 0.0
            clipped = False
            if code >= motor_full_scale:
                code = motor_full_scale
                clipped = True
            elif code <= -motor_full_scale:
                code = -motor_full_scale
                clipped = True
            if clipped:
                # Clipping while the gimbal accelerates through a step is normal; only a
                # clip that lasts (a blocked gimbal, a load beyond the motor) is a fault.
                flags |= FLAG_TORQUE_SAT
                state[S_TSAT + i] += dt
                if state[S_TSAT + i] >= ctl[C_TORQUE_FAULT_S, i]:
                    flags |= FLAG_TORQUE_FAULT
            else:
                state[S_TSAT + i] = 0.0
            out_motor[k, i] = np.int16(code)
            state[S_TAU + i] = code / motor_full_scale * tlim
        out_flags[k] = flags
    for i in range(3):
        state[S_GLP + i] = g_lp[i]
    for j in range(6):
        state[S_ALP + j] = a_lp[j]


@njit(**_JIT)
def sum_of_sines(
    t0: float,
    dt: float,
    n: int,
    amp: npt.NDArray[np.float64],
    omega: npt.NDArray[np.float64],
    phase: npt.NDArray[np.float64],
    out: npt.NDArray[np.float64],
) -> None:
    """out (3, n) = value, first and second derivative of sum_j amp_j sin(omega_j t + phase_j)
    at t = t0 + i dt. Each phasor starts exact at t0 and is rotated by exp(i omega dt) per
    sample (relative error ~1e-12 over a block), two multiplications instead of sin and cos."""
    for i in range(n):
        out[0, i] = 0.0
        out[1, i] = 0.0
        out[2, i] = 0.0
    for j in range(amp.shape[0]):
        a, w = amp[j], omega[j]
        s = math.sin(w * t0 + phase[j])
        c = math.cos(w * t0 + phase[j])
        rs, rc = math.sin(w * dt), math.cos(w * dt)
        aw, aww = a * w, a * w * w
        for i in range(n):
            out[0, i] += a * s
            out[1, i] += aw * c
            out[2, i] -= aww * s
            s, c = s * rc + c * rs, c * rc - s * rs
