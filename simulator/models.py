"""Parameter sets of the simulated hardware: gyros, accelerometers, ADC, gimbals, servo.

Every default is a datasheet-class value or a stated engineering choice; docs/simulator.md gives
the source or reasoning of each. The dataclasses are plain values; `realise_*` draws the
per-unit random constants (scale errors, misalignments, turn-on biases) from a seeded generator
so that one seed is one physical unit. Nothing here runs the simulation.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from protocol import raw

__all__ = [
    "AccelerometerModel",
    "AdcModel",
    "GimbalModel",
    "GyroModel",
    "RealisedAccelerometers",
    "RealisedGyros",
    "ServoConfig",
    "SensorModels",
    "gm_allan_peak_factor",
    "realise_accelerometers",
    "realise_gyros",
]

FloatArray = npt.NDArray[np.float64]
_DEG = math.pi / 180.0


def _gm_allan_shape(x: float) -> float:
    """Allan variance of a unit-variance first-order Gauss–Markov process at tau = x * T,
    divided by sigma²: (1/x²) (2x - 3 + 4 e^-x - e^-2x)."""
    return (2.0 * x - 3.0 + 4.0 * math.exp(-x) - math.exp(-2.0 * x)) / (x * x)


def gm_allan_peak_factor() -> tuple[float, float]:
    """(x_peak, sqrt(shape at peak)): the GM Allan deviation peaks at tau = x_peak * T with
    value factor * sigma. Computed numerically (x_peak ≈ 1.89, factor ≈ 0.62)."""
    xs = np.linspace(0.5, 5.0, 4501)
    vals = np.array([_gm_allan_shape(float(x)) for x in xs])
    i = int(np.argmax(vals))
    return float(xs[i]), math.sqrt(float(vals[i]))


# The flicker-floor convention: a bias-instability figure B reads as an Allan deviation
# floor of 0.664 B (IEEE Std 952). We size the Gauss–Markov sigma so that its Allan peak equals
# that floor, i.e. the Allan plot of the model shows the datasheet's bias instability.
BIAS_INSTABILITY_FLOOR = 0.664


@dataclass(frozen=True, slots=True)
class GyroModel:
    """One axis of an LCG50-500 class rate gyro (all three alike). Units in the names."""

    range_dps: float = 500.0  # ±500 °/s (LCG50-500)
    scale_error_sigma: float = 0.005  # 0.5 % 1σ residual after nominal calibration
    misalignment_sigma_rad: float = 1.0e-3  # 1 mrad 1σ per off-diagonal term
    g_sensitivity_dps_per_g: float = 0.01  # each of 9 terms uniform in ±this (datasheet < 0.05)
    bias_sigma_dps: float = 0.05  # turn-on bias 1σ (random constant)
    bias_instability_dps: float = 0.005  # 18 °/h, Allan floor 0.664 B (GM process)
    bias_correlation_s: float = 10.0  # Gauss–Markov correlation time
    noise_density_dps_rthz: float = 0.01  # angle random walk 0.6 °/√h
    bandwidth_hz: float = 100.0  # first-order output filter

    def gm_sigma_rad_s(self) -> float:
        """Stationary 1σ of the Gauss–Markov bias, rad/s (sized from bias_instability)."""
        _, factor = gm_allan_peak_factor()
        return BIAS_INSTABILITY_FLOOR * self.bias_instability_dps * _DEG / factor

    @classmethod
    def ideal(cls) -> GyroModel:
        """No errors at all (only the ADC remains): for tests of the kinematics."""
        return cls(
            scale_error_sigma=0.0,
            misalignment_sigma_rad=0.0,
            g_sensitivity_dps_per_g=0.0,
            bias_sigma_dps=0.0,
            bias_instability_dps=0.0,
            noise_density_dps_rthz=0.0,
            bandwidth_hz=1.0e6,
        )


@dataclass(frozen=True, slots=True)
class AccelerometerModel:
    """One Model 11221 class accelerometer (all six alike)."""

    range_g: float = 50.0  # ±50 g
    scale_error_sigma: float = 0.005  # 0.5 % 1σ residual after nominal calibration
    misalignment_sigma_rad: float = 1.0e-3  # sensitive axis tilt, 1σ per component
    bias_sigma_mg: float = 5.0  # residual bias 1σ, random constant
    noise_density_ug_rthz: float = 300.0  # white noise
    bandwidth_hz: float = 1500.0  # first-order, Model 11221 ~1.5 kHz

    @classmethod
    def ideal(cls) -> AccelerometerModel:
        return cls(
            scale_error_sigma=0.0,
            misalignment_sigma_rad=0.0,
            bias_sigma_mg=0.0,
            noise_density_ug_rthz=0.0,
            bandwidth_hz=1.0e6,
        )


@dataclass(frozen=True, slots=True)
class AdcModel:
    """The F2812's 12-bit ADC: codes 0..4095 over 0..3 V, conversion noise in LSB rms."""

    noise_lsb_rms: float = 1.0

    @property
    def max_code(self) -> int:
        return raw.ADC_MAX_CODE


@dataclass(frozen=True, slots=True)
class GimbalModel:
    """The three gimbal axes (roll, pitch, azimuth), each a rigid body about its bearing."""

    inertia_kg_m2: tuple[float, float, float] = (0.05, 0.03, 0.02)
    viscous_nm_s_per_rad: tuple[float, float, float] = (0.005, 0.004, 0.003)
    coulomb_nm: tuple[float, float, float] = (0.05, 0.04, 0.03)


@dataclass(frozen=True, slots=True)
class ServoConfig:
    """The board's servo parameters (the protocol's Param table), roll, pitch, azimuth.

    Tuned for the default GimbalModel at 5 kHz: rate-loop crossover ≈ 200 rad/s
    (kp / inertia), PI zero at 25 rad/s, position loop 20 1/s (docs/simulator.md). These are
    the defaults of protocol.PARAM_SPECS too (a test keeps them equal).
    """

    rate_kp: tuple[float, float, float] = (10.0, 6.0, 4.0)  # N·m/(rad/s)
    rate_ki: tuple[float, float, float] = (250.0, 150.0, 100.0)  # N·m/rad
    pos_kp: tuple[float, float, float] = (20.0, 20.0, 20.0)  # 1/s
    pos_ki: tuple[float, float, float] = (0.0, 0.0, 0.0)  # 1/s²
    angle_limit_rad: tuple[float, float, float] = (math.radians(45.0), math.radians(45.0), 0.0)
    rate_limit_rad_s: tuple[float, float, float] = (3.0, 3.0, 3.0)
    torque_limit_nm: tuple[float, float, float] = (2.0, 2.0, 2.0)
    stow_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)  # docs/protocol.md: zero here
    # unbroken clipping of a motor command that latches TORQUE_LIMIT (a firmware constant):
    # longer than any step's acceleration, far shorter than a stall (docs/simulator.md)
    torque_fault_s: float = 0.5
    heartbeat_timeout_ms: int = 500
    status_rate_hz: int = 10
    observer_bandwidth_hz: float = 40.0  # encoder tracking observer (follow loops)


@dataclass(frozen=True, slots=True)
class SensorModels:
    gyro: GyroModel = field(default_factory=GyroModel)
    acc: AccelerometerModel = field(default_factory=AccelerometerModel)
    adc: AdcModel = field(default_factory=AdcModel)

    def to_dict(self) -> dict[str, Any]:
        return {"gyro": asdict(self.gyro), "acc": asdict(self.acc), "adc": asdict(self.adc)}


@dataclass(frozen=True, slots=True)
class RealisedGyros:
    """The drawn constants of one gyro triad.

    m (3, 3): scale and misalignment, output = m @ omega; g (3, 3) rad/s per m/s²;
    bias (3,) rad/s turn-on bias; gm_sigma, gm_tau: the Gauss–Markov process.
    """

    m: FloatArray
    g: FloatArray
    bias: FloatArray
    gm_sigma: float
    gm_tau: float

    def to_dict(self) -> dict[str, Any]:
        return {
            "scale_misalignment": self.m.tolist(),
            "g_sensitivity_rad_s_per_m_s2": self.g.tolist(),
            "bias_rad_s": self.bias.tolist(),
            "gm_sigma_rad_s": self.gm_sigma,
            "gm_tau_s": self.gm_tau,
        }


@dataclass(frozen=True, slots=True)
class RealisedAccelerometers:
    """The drawn constants of the six accelerometers (order xp, xn, yp, yn, zp, zn).

    pos (6, 3) m and axis (6, 3) unit sensitive direction, platform frame; scale (6,)
    = 1 + scale error; bias (6,) m/s².
    """

    pos: FloatArray
    axis: FloatArray
    scale: FloatArray
    bias: FloatArray

    def to_dict(self) -> dict[str, Any]:
        return {
            "position_m": self.pos.tolist(),
            "sensitive_axis": self.axis.tolist(),
            "scale": self.scale.tolist(),
            "bias_m_s2": self.bias.tolist(),
        }


def realise_gyros(model: GyroModel, rng: np.random.Generator) -> RealisedGyros:
    """Draw one unit's constants. Always draws the same count, so the stream does not depend
    on which errors are zero."""
    scale = 1.0 + model.scale_error_sigma * rng.standard_normal(3)
    mis = model.misalignment_sigma_rad * rng.standard_normal((3, 3))
    np.fill_diagonal(mis, 0.0)
    m = np.diag(scale) @ (np.eye(3) + mis)
    g_bound = model.g_sensitivity_dps_per_g * _DEG / raw.STANDARD_GRAVITY_M_S2
    g = rng.uniform(-1.0, 1.0, (3, 3)) * g_bound
    bias = model.bias_sigma_dps * _DEG * rng.standard_normal(3)
    return RealisedGyros(m, g, bias, model.gm_sigma_rad_s(), model.bias_correlation_s)


def realise_accelerometers(
    model: AccelerometerModel, lever_arm_m: tuple[float, float, float], rng: np.random.Generator
) -> RealisedAccelerometers:
    pos = np.zeros((6, 3))
    axis = np.zeros((6, 3))
    for a in range(3):
        pos[2 * a, a] = lever_arm_m[a]  # G_i at +L_i
        pos[2 * a + 1, a] = -lever_arm_m[a]  # G'_i at -L_i
        axis[2 * a, a] = 1.0  # both sense along +axis
        axis[2 * a + 1, a] = 1.0
    tilt = model.misalignment_sigma_rad * rng.standard_normal((6, 3))
    for j in range(6):
        tilt[j, j // 2] = 0.0
    axis = axis + tilt
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    scale = 1.0 + model.scale_error_sigma * rng.standard_normal(6)
    bias = model.bias_sigma_mg * 1e-3 * raw.STANDARD_GRAVITY_M_S2 * rng.standard_normal(6)
    return RealisedAccelerometers(pos, axis, scale, bias)
