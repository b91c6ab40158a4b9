"""The three estimators, selectable by name: ``gyro``, ``paper`` and ``stabplat`` (default).

- ``gyro``: static alignment (eq. 1, levelled over the first ``align_s``), then gyro
  integration alone: the paper's "without accelerometer compensation".
- ``paper``: the paper's scheme once its misprints are fixed (eq. 3, 5, 6-8): the rates from
  the six accelerometers are the prediction, the gyro rates the measurement, and a 6-state
  Kalman filter on their difference ``Z = ω' − ω`` (rate increments p, q, r and angle increments
  φ, θ, ψ) corrects the gyro rates before integration.
- ``stabplat``: an error-state Kalman filter with attitude error (ENU), gyro drift
  (random constant + first-order Gauss-Markov), accelerometer bias and scale/misalignment, gyro
  scale/misalignment, and pair-term bias, scale and specific-force leakage states, whose
  attitude dynamics are eq. 6 (Earth-rate coupling at the configured latitude); the sensors'
  output filters are undone before integration. Measurements per filter block: the
  pair-averaged gravity direction with noise adapted to how far ``|f|`` is from 1 g and to
  the unexplained innovation power, the squared-rate consistency of the pair differences
  (their biases calibrated at low rate, the gyro scale at high rate), and a zero-rate update
  at true rest. See docs/estimator.md.

The maths are pure functions (``drift_dynamics``, ``gravity_measurement``, ...); the classes
are thin state holders over :class:`estimator.core.Estimator`. One concern per module:
``state`` (the error state's layout, by name), ``sensor_model``, ``kalman`` (the algebra),
``process`` (eq. 6), ``measurements``, ``rest`` (rest detection), ``baselines`` (``gyro``,
``paper``) and ``stabplat``.
"""
from __future__ import annotations

from .baselines import GyroEstimator, PaperEstimator
from .kalman import predict_covariance, schmidt_update, skew
from .measurements import gravity_jacobian, gravity_measurement
from .process import bias_excitation_rate, drift_dynamics
from .rest import RestWindow, rest_detected
from .sensor_model import SensorModel, sensor_leads
from .stabplat import StabplatEstimator
from .state import (
    ACC_BIAS,
    ACC_SCALE,
    BIAS,
    DYNAMIC,
    G_SENS,
    GM,
    GYRO_SCALE,
    NX,
    PAIR_BIAS,
    PAIR_LEAK,
    PAIR_SCALE,
    PHI,
    TILT,
)

__all__ = [
    "SensorModel",
    "GyroEstimator",
    "PaperEstimator",
    "StabplatEstimator",
    "drift_dynamics",
    "gravity_measurement",
    "gravity_jacobian",
    "sensor_leads",
    "rest_detected",
    "RestWindow",
    "skew",
    "schmidt_update",
    "predict_covariance",
    "bias_excitation_rate",
    "NX",
    "PHI",
    "TILT",
    "BIAS",
    "GM",
    "DYNAMIC",
    "ACC_BIAS",
    "GYRO_SCALE",
    "G_SENS",
    "PAIR_BIAS",
    "PAIR_SCALE",
    "ACC_SCALE",
    "PAIR_LEAK",
]
