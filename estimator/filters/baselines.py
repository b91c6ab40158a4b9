"""The paper's two schemes: ``gyro`` (alignment, then the gyros alone) and ``paper``
(eq. 3, 6-8).

Part of :mod:`estimator.filters`; see its docstring."""
from __future__ import annotations

import math
from dataclasses import fields, replace
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from .. import quaternion as quat
from ..core import Blocks, Estimator
from ..errors import InputError
from ..tilt import levelling_rotation
from .sensor_model import SensorModel, sensor_leads

FloatArray = NDArray[np.float64]


class _AlignedEstimator(Estimator):
    """Shared static alignment: level over the first ``align_s`` by averaging gravity in ENU."""

    model: SensorModel

    def _configure(self, **params: Any) -> None:
        names = {f.name for f in fields(SensorModel)}
        model_kw = {k: float(params.pop(k)) for k in list(params) if k in names}
        self.model = replace(SensorModel(), **model_kw)
        # the paper's integration as it has it: the sensors' lag is not undone unless asked
        if bool(params.pop("lag_compensation", False)):
            self._lead_gyro, self._lead_acc = sensor_leads(self.model, self.rate_hz)
        self._take_params(params)

    def _take_params(self, params: dict[str, Any]) -> None:
        if params:
            raise InputError(f"{self.method}: unknown parameter(s) {sorted(params)}")

    def _reset_filter(self) -> None:
        self._f_sum = np.zeros(3)
        self._align_count = 0
        self._t_elapsed = 0.0
        self._align_sigma = math.radians(2.0)

    def _start(self, blocks: Blocks, b: int) -> None:
        super()._start(blocks, b)
        self._reset_filter()
        self._sigma = self._open_loop_sigma(0.0)
        self._tilt_sigma = math.sqrt(2.0) * float(self._sigma[0])

    def _level(self, blocks: Blocks, b: int, q_mid: FloatArray, q_end: FloatArray) -> FloatArray:
        """During alignment: rotate ``q_end`` so the averaged gravity (ENU) is vertical (eq. 1)."""
        self._f_sum += quat.rotate(q_mid, blocks.f_mean[b]) * blocks.count[b]
        self._align_count += int(blocks.count[b])
        corr = levelling_rotation(self._f_sum)
        self._f_sum = quat.rotate(corr, self._f_sum)
        six = bool(np.isfinite(blocks.pair_mean[b, 0]))
        a_sample = self.model.acc_sigma(self.rate_hz) / (math.sqrt(2.0) if six else 1.0)
        noise = a_sample / math.sqrt(self._align_count) / self.gravity
        self._align_sigma = math.hypot(noise, self.model.acc_bias_sigma / self.gravity)
        return quat.multiply(corr, q_end)

    def _open_loop_sigma(self, since_align_s: float) -> FloatArray:
        """1-σ (roll, pitch, azimuth) rad of gyro integration ``since_align_s`` after levelling."""
        m = self.model
        t = max(since_align_s, 0.0)
        # the constant part at 1 g: turn-on bias and g-sensitivity (three terms per axis)
        drift = math.hypot(m.gyro_bias_sigma, math.sqrt(3.0) * m.gyro_g_sensitivity * 9.80665) * t
        gm = m.gyro_gm_sigma * math.sqrt(2.0 * m.gyro_gm_tau_s * t)  # GM drift integrated
        walk = m.arw(self.rate_hz) * math.sqrt(t)
        tilt = math.sqrt(self._align_sigma**2 + drift**2 + gm**2 + walk**2)
        az = math.sqrt(self.initial_azimuth_sigma**2 + drift**2 + gm**2 + walk**2)
        return np.array([tilt, tilt, az])


class GyroEstimator(_AlignedEstimator):
    """``gyro``: levelled from eq. 1 over the first ``align_s``, then the gyros alone."""

    method: ClassVar[str] = "gyro"

    def _step(self, blocks: Blocks, b: int, q_mid: FloatArray, q_end: FloatArray) -> None:
        self._t_elapsed += float(blocks.duration[b])
        if self._t_elapsed <= self.align_s:
            self._q = self._level(blocks, b, q_mid, q_end)
            self._sigma = self._open_loop_sigma(0.0)
            self._tilt_sigma = math.sqrt(2.0) * float(self._sigma[0])
        else:
            self._q = q_end
            self._sigma = self._open_loop_sigma(self._t_elapsed - self.align_s)
            self._tilt_sigma = math.sqrt(2.0) * float(self._sigma[0])


class PaperEstimator(_AlignedEstimator):
    """``paper``: accelerometer rates as prediction, gyro rates as measurement (eq. 3, 6-8).

    After the static alignment (eq. 1), a 6-state Kalman filter on ``X = [p, q, r, φ, θ, ψ]``
    (rate increments and the angle increments they integrate to) takes ``Z = ω' − ω``
    (eq. 7: accelerometer rate minus gyro rate, per axis) and its rate increments are fed back
    into the gyro rates before the quaternion integration (eq. 4-5). Parameters:
    ``rate_sigma`` rad/s (the floor of the noise on Z; default the paper's σ1..σ3 read as °/s),
    ``rate_tau_s`` (correlation time of p, q, r), ``min_significance`` (how many σ a squared rate
    must clear before its square root is used: below that, eq. 3 carries no information).
    """

    method: ClassVar[str] = "paper"
    PAPER_SIGMA_DPS: ClassVar[tuple[float, ...]] = (0.1511, 0.1328, 0.1102, 0.0827, 0.2664, 0.0698)

    def _take_params(self, params: dict[str, Any]) -> None:
        self.rate_tau_s = float(params.pop("rate_tau_s", 100.0))
        self.min_significance = float(params.pop("min_significance", 4.0))
        sig = params.pop("rate_sigma", None)
        self.rate_sigma = (
            np.radians(self.PAPER_SIGMA_DPS[:3]) if sig is None else np.full(3, float(sig))
        )
        super()._take_params(params)

    def _reset_filter(self) -> None:
        super()._reset_filter()
        # imported here: filterpy.kalman imports scipy.stats (seconds of cold start), which
        # only the paper scheme needs (docs/decisions.md)
        from filterpy.kalman import KalmanFilter

        self.kf = KalmanFilter(dim_x=6, dim_z=3)
        self.kf.H = np.hstack([np.eye(3), np.zeros((3, 3))])
        self.kf.P = np.diag([self.model.gyro_bias_sigma**2] * 3 + [1e-8] * 3)

    def _step(self, blocks: Blocks, b: int, q_mid: FloatArray, q_end: FloatArray) -> None:
        dt = float(blocks.duration[b])
        self._t_elapsed += dt
        m = self.model
        if self._t_elapsed <= self.align_s:
            self._q = self._level(blocks, b, q_mid, q_end)
            self._sigma = self._open_loop_sigma(0.0)
            self._tilt_sigma = math.sqrt(2.0) * float(self._sigma[0])
            return
        a = math.exp(-dt / self.rate_tau_s)
        phi = np.eye(6)
        phi[0:3, 0:3] *= a
        phi[3:6, 0:3] = np.eye(3) * dt  # the angle increments integrate the rate increments
        qd = np.zeros((6, 6))
        qd[0:3, 0:3] = np.eye(3) * m.gyro_bias_sigma**2 * (1.0 - a * a)
        qd[3:6, 3:6] = np.eye(3) * m.arw(self.rate_hz) ** 2 * dt
        self.kf.predict(F=phi, Q=qd)  # eq. 8, X_k = Φ X_{k−1} + W_{k−1}
        pair = blocks.pair_mean[b]
        if np.all(np.isfinite(pair)):
            gyro = blocks.gyro_mean[b] - self._drift
            sq = 0.5 * pair.sum() - pair  # corrected eq. 3: ω_i² = ½ Σ s − s_i
            n = max(int(blocks.count[b]), 1)
            # σ of the block-mean squared rates: three pair terms, each Δa/(2L)
            s_sigma = math.sqrt(2.0) * m.acc_sigma(self.rate_hz) / (2.0 * self.lever_arm_m)
            sq_sigma = float(np.sqrt(0.75 * np.sum(s_sigma**2) / n))
            usable = sq > self.min_significance * sq_sigma
            if np.any(usable):
                mag = np.sqrt(np.maximum(sq, 0.0))
                acc_rate = np.sign(gyro) * mag  # the sign is not observable: take the gyro's
                z = acc_rate - gyro  # eq. 7: Z = ω' − ω
                # noise of a square root: d√x = dx / (2√x)
                r_diag = self.rate_sigma**2 + (sq_sigma / (2.0 * np.maximum(mag, 1e-9))) ** 2
                idx = np.flatnonzero(usable)
                self.kf.update(z[idx].reshape(-1, 1), R=np.diag(r_diag[idx]), H=self.kf.H[idx])
        x = self.kf.x.reshape(-1)
        # the rate increments correct the gyros (the paper's feedback to the gyros)
        self._drift = self._drift - x[0:3]
        self.kf.x[0:3] = 0.0
        self._q = q_end
        self._sigma = self._open_loop_sigma(self._t_elapsed - self.align_s)
        self._tilt_sigma = math.sqrt(2.0) * float(self._sigma[0])
