"""The 54-state error vector's layout, by name (docs/estimator.md, the state table).

Part of :mod:`estimator.filters`; see its docstring."""
from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


# The error state's layout, by name (docs/estimator.md, the state table): every use of a
# block of x, P, Φ or H goes through these
PHI = slice(0, 3)  # attitude error φ, ENU, rad
TILT = slice(0, 2)  # its horizontal part
BIAS = slice(3, 6)  # random-constant gyro drift b, platform, rad/s
GM = slice(6, 9)  # Gauss-Markov gyro drift m, rad/s
DYNAMIC = slice(0, 9)  # the rows of Φ that differ from the identity: φ, b, m
ACC_BIAS = slice(9, 12)  # centre accelerometer bias a, m/s²
GYRO_SCALE = slice(12, 21)  # vec(δM), gyro scale and misalignment, row-major
G_SENS = slice(21, 30)  # vec(G), gyro g-sensitivity, rad/s per m/s²
PAIR_BIAS = slice(30, 33)  # bias p of each pair term, rad²/s²
PAIR_SCALE = slice(33, 36)  # scale k of each pair term
ACC_SCALE = slice(36, 45)  # vec(E), accelerometer scale and misalignment
PAIR_LEAK = slice(45, 54)  # vec(D), specific-force leakage of each pair difference
NX = 54
_EYE3 = np.eye(3)
_OFF_DIAGONAL_M2 = -2.0 * (np.ones((3, 3)) - np.eye(3))  # ∂s_i/∂ω_j = 2 ω_j for j ≠ i
# the drift's states b, m and vec(G), and P's block of them
_DRIFT_INDEX = np.r_[BIAS, GM, G_SENS]
_DRIFT_STATES = np.ix_(_DRIFT_INDEX, _DRIFT_INDEX)
