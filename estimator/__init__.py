"""Attitude and gyro-drift estimation for the stabilized platform (docs/estimator.md).

The public surface: :func:`make_estimator` (streaming, by method name), :func:`estimate_offline`
(the same object over a whole recording), :class:`Estimate`, :data:`METHODS`, the building
blocks (:mod:`estimator.quaternion`, :mod:`estimator.sixacc`, :mod:`estimator.tilt`,
:mod:`estimator.integration`) and the calibration model re-exported from
``protocol.calibration``. Importing this package must stay light: no simulator, no peers.
"""
from __future__ import annotations

from importlib import import_module
from typing import Any

from . import integration, quaternion, sixacc, tilt
from .core import Estimate, Estimator
from .errors import EstimatorError, InputError, UnknownMethodError
from .integration import integrate_blocks, integrate_per_sample
from .sixacc import pair_average, pair_difference, squared_rates
from .tilt import static_tilt, tilt_quaternion

# the filters pull in numba's kernels: loaded on first use, so that `stabplat --help` and
# the simulator's import of estimator.quaternion stay fast
_LAZY = {
    "DEFAULT_METHOD": ".api",
    "METHODS": ".api",
    "estimate_offline": ".api",
    "make_estimator": ".api",
    "GyroEstimator": ".filters",
    "PaperEstimator": ".filters",
    "SensorModel": ".filters",
    "StabplatEstimator": ".filters",
}

__all__ = [
    "DEFAULT_METHOD",
    "METHODS",
    "Calibration",
    "DEFAULT_LEVER_ARM_M",
    "Estimate",
    "Estimator",
    "EstimatorError",
    "GyroEstimator",
    "InputError",
    "PaperEstimator",
    "SensorModel",
    "StabplatEstimator",
    "UnknownMethodError",
    "estimate_offline",
    "integrate_blocks",
    "integrate_per_sample",
    "integration",
    "make_estimator",
    "pair_average",
    "pair_difference",
    "quaternion",
    "sixacc",
    "squared_rates",
    "static_tilt",
    "tilt",
    "tilt_quaternion",
]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(import_module(_LAZY[name], __name__), name)
        globals()[name] = value
        return value
    # the calibration model lives in protocol (it is the wire's meaning); re-exported lazily
    if name in ("Calibration", "DEFAULT_LEVER_ARM_M"):
        from protocol import calibration

        return getattr(calibration, name)
    raise AttributeError(f"module 'estimator' has no attribute {name!r}")
