"""The jitted quaternion products against scipy and estimator.quaternion (the project's one
convention module), and the gimbal resolver against the gimbal Jacobian."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from estimator import quaternion as quat
from simulator import _kernels as k

angles = st.floats(-math.pi, math.pi, allow_nan=False)
small = st.floats(-1.4, 1.4, allow_nan=False)


def _scipy(q: tuple[float, ...]) -> Rotation:
    w, x, y, z = q
    return Rotation.from_quat([x, y, z, w])  # scipy is scalar-last


@given(angles, small, angles)
@settings(max_examples=200, deadline=None)
def test_quat_from_euler_is_rx_ry_rz(roll: float, pitch: float, az: float) -> None:
    q = k.quat_from_euler(roll, pitch, az)
    expected = Rotation.from_euler("XYZ", [roll, pitch, az])  # intrinsic X-Y'-Z''
    assert np.allclose(_scipy(q).as_matrix(), expected.as_matrix(), atol=1e-12)
    back = k.euler_from_quat(*q)
    # roll and azimuth come back in (-pi, pi]: -pi and pi are the same angle
    wrapped = np.angle(np.exp(1j * (np.asarray(back) - (roll, pitch, az))))
    assert np.allclose(wrapped, 0.0, atol=1e-9)
    assert np.allclose(quat.from_euler([roll, pitch, az]), q, atol=1e-15)
    # the two implementations agree, modulo 2π (at ±π one rounding may give π, the other -π)
    apart = np.angle(np.exp(1j * (quat.to_euler(q) - np.asarray(back))))
    assert np.allclose(apart, 0.0, atol=1e-12)


@given(angles, small, angles, angles, small, angles, st.tuples(*[st.floats(-2, 2)] * 3))
@settings(max_examples=200, deadline=None)
def test_product_and_rotation_match_scipy(
    r1: float, p1: float, a1: float, r2: float, p2: float, a2: float, v: tuple[float, ...]
) -> None:
    qa, qb = k.quat_from_euler(r1, p1, a1), k.quat_from_euler(r2, p2, a2)
    prod = k.quat_multiply(*qa, *qb)
    assert np.allclose(_scipy(prod).as_matrix(), (_scipy(qa) * _scipy(qb)).as_matrix(), atol=1e-12)
    assert np.allclose(k.quat_rotate(*qa, *v), _scipy(qa).apply(v), atol=1e-12)
    assert np.allclose(quat.multiply(qa, qb), prod, atol=1e-15)
    assert np.allclose(quat.rotate(qa, v), k.quat_rotate(*qa, *v), atol=1e-14)


@given(small, small, angles, st.tuples(*[st.floats(-3, 3)] * 3))
@settings(max_examples=200, deadline=None)
def test_resolver_inverts_the_gimbal_jacobian(
    roll: float, pitch: float, az: float, rates: tuple[float, float, float]
) -> None:
    """Platform rate from gimbal rates (the chain roll -> pitch -> azimuth), then the
    azimuth and secant resolvers must give the gimbal rates back."""
    d1, d2, d3 = rates
    ry = Rotation.from_euler("Y", pitch).as_matrix()
    rz = Rotation.from_euler("Z", az).as_matrix()
    w = rz.T @ (ry.T @ np.array([d1, 0.0, 0.0]) + np.array([0.0, d2, 0.0])) + np.array([0, 0, d3])
    assert np.allclose(k._resolve(w[0], w[1], w[2], pitch, az), rates, atol=1e-9)
