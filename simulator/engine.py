"""The closed-loop engine shared by the offline run and the emulated board.

`Engine` holds the plant, sensor and firmware state of one simulated platform and advances it in
blocks through the jitted kernel (`simulator._kernels.run_block`). It draws the per-block random
numbers vectorised, evaluates the base motion vectorised, and exposes the board's settable
quantities (mode, targets, gains, limits, drift correction) as plain attributes that take effect
at the next block. It knows nothing of the wire or of files.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from estimator import quaternion as quat
from protocol import raw
from protocol.calibration import Calibration
from simulator import _kernels as k
from simulator.models import realise_accelerometers, realise_gyros
from simulator.scenarios import ScenarioParams

__all__ = ["EARTH_RATE_RAD_S", "GRAVITY_M_S2", "Block", "Engine", "MODE_CODES"]

EARTH_RATE_RAD_S = 7.292115e-5
GRAVITY_M_S2 = raw.STANDARD_GRAVITY_M_S2
_DEG = math.pi / 180.0
MOTION_LOOKAHEAD = 250  # samples of base motion evaluated ahead (50 ms at 5 kHz)

MODE_CODES = {
    "disarmed": k.MODE_DISARMED,
    "stow": k.MODE_STOW,
    "neutral": k.MODE_NEUTRAL,
    "angle": k.MODE_ANGLE,
    "rate": k.MODE_RATE,
    "estop": k.MODE_ESTOP,
}

FloatArray = npt.NDArray[np.float64]


@dataclass(slots=True)
class Block:
    """One block of samples. Codes as on the wire; truth never leaves the simulator.

    gyro (n, 3) u16, acc (n, 6) u16, encoder (n, 3) u16, motor (n, 3) i16, flags (n,) u16;
    q (n, 4), rate (n, 3) rad/s inertial platform frame, drift (n, 3) rad/s, gimbal (n, 6)
    angles rad and rates rad/s, force (n, 3) m/s² specific force at the centre, board_q (n, 4).
    """

    gyro: npt.NDArray[np.uint16]
    acc: npt.NDArray[np.uint16]
    encoder: npt.NDArray[np.uint16]
    motor: npt.NDArray[np.int16]
    flags: npt.NDArray[np.uint16]
    q: FloatArray
    rate: FloatArray
    drift: FloatArray
    gimbal: FloatArray
    force: FloatArray
    board_q: FloatArray

    @classmethod
    def empty(cls, n: int) -> Block:
        return cls(
            np.empty((n, 3), np.uint16), np.empty((n, 6), np.uint16),
            np.empty((n, 3), np.uint16), np.empty((n, 3), np.int16), np.empty(n, np.uint16),
            np.empty((n, 4)), np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 6)),
            np.empty((n, 3)), np.empty((n, 4)),
        )

    def view(self, start: int, stop: int) -> Block:
        return Block(*(getattr(self, f)[start:stop] for f in Block.__slots__))


def _affine(
    func: Callable[[FloatArray], FloatArray], width: int
) -> tuple[FloatArray, FloatArray]:
    """(offset, gain) of an affine map x (N, w) -> codes (N, w) such as
    Calibration.gyro_codes: codes = offset + gain @ x, read off at 0 and the unit vectors."""
    off = func(np.zeros((1, width)))[0]
    gain = (func(np.eye(width)) - off).T
    return np.ascontiguousarray(off), np.ascontiguousarray(gain)


def _earth(latitude_deg: float) -> FloatArray:
    lat = latitude_deg * _DEG
    return np.array([0.0, EARTH_RATE_RAD_S * math.cos(lat), EARTH_RATE_RAD_S * math.sin(lat)])


class Engine:
    """One simulated platform on its base, with the board's firmware state.

    params: the scenario; seed: one seed = one physical unit and one noise history;
    rate_hz: sample rate. The scenario's mode and targets apply from sample 0.
    """

    def __init__(self, params: ScenarioParams, seed: int, rate_hz: float = 5000.0) -> None:
        if not rate_hz > 0.0:
            raise ValueError(f"rate_hz must be positive, got {rate_hz}")
        self.params = params
        self.seed = int(seed)
        self.rate_hz = float(rate_hz)
        self.dt = 1.0 / self.rate_hz
        seq = np.random.SeedSequence(self.seed)
        s_unit, s_noise, s_motion = seq.spawn(3)
        unit_rng = np.random.default_rng(s_unit)
        self._noise = np.random.default_rng(s_noise)
        self.motion = params.base_motion(np.random.default_rng(s_motion))
        self.gyros = realise_gyros(params.gyro, unit_rng)
        self.accs = realise_accelerometers(params.acc, params.lever_arm_m, unit_rng)
        self.calibration = Calibration(lever_arm_m=params.lever_arm_m)
        self.sample_index = 0
        self.time_offset_s = 0.0
        # (time base, first sample index, (q_b, w_b, acc)) evaluated ahead: _base_motion
        self._motion: tuple[tuple[float, float], int, tuple[FloatArray, ...]] | None = None

        g = params.gyro
        a = params.acc
        dt = self.dt
        self._gyro_sigma = np.full(3, g.noise_density_dps_rthz * _DEG / math.sqrt(dt))
        self._gyro_alpha = math.exp(-2.0 * math.pi * g.bandwidth_hz * dt)
        phi = math.exp(-dt / self.gyros.gm_tau) if self.gyros.gm_tau > 0 else 0.0
        self._gyro_gm = np.array(
            [[phi] * 3, [self.gyros.gm_sigma * math.sqrt(max(0.0, 1.0 - phi * phi))] * 3]
        )
        self._gyro_range = g.range_dps * _DEG
        acc_noise = a.noise_density_ug_rthz * 1e-6 * GRAVITY_M_S2 / math.sqrt(dt)
        self._acc_sigma = np.full(6, acc_noise)
        self._acc_alpha = math.exp(-2.0 * math.pi * a.bandwidth_hz * dt)
        self._acc_range = a.range_g * GRAVITY_M_S2
        self._gyro_off, self._gyro_gain = _affine(self.calibration.gyro_codes, 3)
        self._fw_gyro_inv = np.ascontiguousarray(np.linalg.inv(self._gyro_gain))
        self._acc_off, self._acc_gain = _affine(self.calibration.acc_codes, 6)
        self._earth = _earth(params.latitude_deg)
        self.board_earth = _earth(params.latitude_deg)

        p = params.gimbal
        self.plant = np.array([p.inertia_kg_m2, p.viscous_nm_s_per_rad, p.coulomb_nm], float)
        s = params.servo
        self.ctl = np.zeros((k.NCTL, 3))
        self.ctl[k.C_RATE_KP] = s.rate_kp
        self.ctl[k.C_RATE_KI] = s.rate_ki
        self.ctl[k.C_POS_KP] = s.pos_kp
        self.ctl[k.C_POS_KI] = s.pos_ki
        self.ctl[k.C_ANGLE_LIMIT] = s.angle_limit_rad
        self.ctl[k.C_RATE_LIMIT] = s.rate_limit_rad_s
        self.ctl[k.C_TORQUE_LIMIT] = s.torque_limit_nm
        self.ctl[k.C_STOW] = s.stow_rad
        self.ctl[k.C_TORQUE_FAULT_S] = s.torque_fault_s
        wn = 2.0 * math.pi * s.observer_bandwidth_hz
        self._obs_k1, self._obs_k2 = 2.0 * 0.9 * wn, wn * wn
        self.drift_correction = np.zeros(3)
        # the host's (I + δM)⁻¹ (GYRO_CALIBRATION, docs/protocol.md §8.8)
        self.gyro_correction = np.eye(3)
        self.mode = k.MODE_DISARMED

        self.state = np.zeros(k.NSTATE)
        self._init_state()
        self.set_setpoint(params.mode, params.target_deg, params.lock, degrees=True)

    # ------------------------------------------------------------------------------------------
    def _init_state(self) -> None:
        p = self.params
        st = self.state
        th = np.asarray(p.gimbal0_deg, dtype=np.float64) * _DEG
        st[k.S_TH : k.S_TH + 3] = th
        q_b, w_b, _ = self.motion.sample(np.zeros(1))
        wb = w_b[0]
        # gimbals start at rest relative to the base: each one's inertial axis rate = carrier's
        c0, s0, c1, s1 = math.cos(th[0]), math.sin(th[0]), math.cos(th[1]), math.sin(th[1])
        w1 = np.array([wb[0], c0 * wb[1] + s0 * wb[2], -s0 * wb[1] + c0 * wb[2]])
        st[k.S_OM] = wb[0]
        st[k.S_OM + 1] = w1[1]
        st[k.S_OM + 2] = s1 * w1[0] + c1 * w1[2]
        st[k.S_OBS_TH : k.S_OBS_TH + 3] = [
            (v + math.pi) % (2 * math.pi) - math.pi for v in th
        ]
        st[k.S_FIRST] = 1.0
        st[k.S_GM : k.S_GM + 3] = self.gyros.gm_sigma * self._noise.standard_normal(3)
        q0 = quat.multiply(q_b[0], quat.from_euler(th))
        err = quat.from_euler(np.asarray(p.initial_error_deg) * _DEG)
        st[k.S_QEST : k.S_QEST + 4] = quat.multiply(q0, err)
        self._warm_filters()

    def probe(self) -> Block:
        """The next sample without noise, leaving the engine untouched (a one-row Block)."""
        saved = self.state.copy()
        blk = Block.empty(1)
        try:
            self._run(blk, np.zeros((1, k.NRANDOM)))
        finally:
            self.state[:] = saved
        return blk

    def _warm_filters(self) -> None:
        """Start the sensor low-pass filters at their steady value (no start-up transient)."""
        blk = self.probe()
        w, f = blk.rate[0], blk.force[0]
        self.state[k.S_GLP : k.S_GLP + 3] = self.gyros.m @ w + self.gyros.g @ f
        acc = self.accs
        centripetal = np.cross(w, np.cross(w, acc.pos))
        along = np.einsum("ij,ij->i", acc.axis, f + centripetal)
        self.state[k.S_ALP : k.S_ALP + 6] = acc.scale * along + acc.bias

    # ------------------------------------------------------------------------------------------
    def set_setpoint(
        self,
        mode: str,
        target: tuple[float, float, float] | None = None,
        lock: tuple[bool, bool, bool] = (True, True, True),
        *,
        degrees: bool = False,
    ) -> None:
        """Set mode and targets (rad or rad/s; degrees=True for deg or deg/s). A target of
        None holds the current attitude estimate (angle) or zero rate (rate)."""
        code = MODE_CODES[mode]
        if target is None:
            if code == k.MODE_ANGLE:
                q = self.state[k.S_QEST : k.S_QEST + 4]
                tgt = quat.to_euler(q)
                enc = self.state[k.S_TH : k.S_TH + 3]
                tgt = np.where(np.asarray(lock), tgt, enc)
            else:
                tgt = np.zeros(3)
        else:
            tgt = np.asarray(target, dtype=np.float64) * (_DEG if degrees else 1.0)
        if code != self.mode:
            self.state[k.S_IPOS : k.S_IPOS + 3] = 0.0
        self.ctl[k.C_TARGET] = tgt
        self.ctl[k.C_LOCK] = np.asarray(lock, dtype=np.float64)
        self.mode = code

    def __repr__(self) -> str:
        mode = {v: name for name, v in MODE_CODES.items()}[self.mode]
        return (
            f"Engine(scenario={self.params.name!r}, seed={self.seed}, rate_hz={self.rate_hz:g}, "
            f"mode={mode}, samples={self.sample_index})"
        )

    @property
    def time_s(self) -> float:
        return self.sample_index * self.dt

    def advance(self, n: int, out: Block | None = None) -> Block:
        """Run n samples; fill `out` (a Block of n rows) or a new one, and return it."""
        blk = out if out is not None else Block.empty(n)
        rnd = self._noise.standard_normal((n, k.NRANDOM))
        self._run(blk, rnd)
        self.sample_index += n
        return blk

    def _base_motion(self, n: int) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Base attitude, rate and acceleration for the next n samples.

        The base motion is closed-form in time and no command changes it, so it is evaluated
        at least ``MOTION_LOOKAHEAD`` samples ahead and small blocks (the live board steps one
        2 ms frame at a time) slice the stored rows: the vectorised motion costs about the
        same for 10 samples as for 250. Each row is the same function of its own time either
        way.
        """
        key = (self.time_offset_s, self.dt)
        cached = self._motion
        if cached is not None and cached[0] == key:
            lo = self.sample_index - cached[1]
            if lo >= 0 and lo + n <= len(cached[2][0]):
                q_b, w_b, acc = cached[2]
                return q_b[lo : lo + n], w_b[lo : lo + n], acc[lo : lo + n]
        m = max(n, MOTION_LOOKAHEAD)
        t = self.time_offset_s + (self.sample_index + np.arange(m, dtype=np.float64)) * self.dt
        rows = tuple(np.ascontiguousarray(x) for x in self.motion.sample(t))
        self._motion = (key, self.sample_index, rows)
        return rows[0][:n], rows[1][:n], rows[2][:n]

    def _run(self, blk: Block, rnd: FloatArray) -> None:
        q_b, w_b, acc = self._base_motion(len(blk.flags))
        g, a = self.gyros, self.accs
        k.run_block(
            self.dt, np.ascontiguousarray(q_b), np.ascontiguousarray(w_b),
            np.ascontiguousarray(acc), rnd, self.state, self.plant, self.ctl, self.mode,
            self._earth, self.board_earth, GRAVITY_M_S2, self.drift_correction,
            self.gyro_correction, g.m, g.g, g.bias, self._gyro_gm, self._gyro_sigma,
            self._gyro_alpha, self._gyro_range, a.pos, a.axis, a.scale, a.bias,
            self._acc_sigma, self._acc_alpha, self._acc_range, self._gyro_off, self._gyro_gain,
            self._fw_gyro_inv,
            self._acc_off, self._acc_gain, float(self.params.adc.noise_lsb_rms),
            float(raw.ADC_MAX_CODE), raw.ENCODER_RAD_PER_COUNT,
            float(raw.ENCODER_COUNTS_PER_REV), self._obs_k1, self._obs_k2,
            float(raw.MOTOR_FULL_SCALE), blk.gyro, blk.acc, blk.encoder, blk.motor, blk.flags,
            blk.q, blk.rate, blk.drift, blk.gimbal, blk.force, blk.board_q,
        )
