"""The stabplat filter's fast algebra against the formulations it replaces, side by side: the
jitted predict and Joseph/Schmidt update (estimator._filter_kernels), the closed-form 3 × 3
inverses and the shared gravity gate; and a whole run with the numpy algebra put back."""
from __future__ import annotations

import math

import numpy as np
import pytest

from estimator import make_estimator
from estimator import quaternion as quat
from estimator._filter_kernels import predict_covariance_jit, schmidt_update_jit
from estimator.core import euler_sigma
from estimator.filters import NX, SensorModel, drift_dynamics, predict_covariance, schmidt_update
from estimator.filters import stabplat as stabplat_module
from estimator.filters.kalman import inv3
from estimator.filters.measurements import gate_and_adapt
from estimator.filters.process import process_noise_diagonal


def _spd(rng: np.random.Generator, n: int) -> np.ndarray:
    a = rng.normal(size=(n, n))
    return a @ a.T + 0.1 * np.eye(n)


@pytest.mark.parametrize("dt", [0.05, 0.0498, 0.25])
def test_jitted_predict_is_the_dense_structured_predict(dt: float) -> None:
    rng = np.random.default_rng(21)
    model = SensorModel(gyro_gm_tau_s=0.3)  # a short τ: the m block of (F Δt)² matters
    for _ in range(3):
        r = quat.to_matrix1(quat.normalize(rng.normal(size=4)))
        earth = rng.normal(0.0, 5e-5, 3)
        rate, force = rng.normal(0.0, 2.0, 3), rng.normal(0.0, 9.8, 3)
        p = _spd(rng, NX)
        phi, q = drift_dynamics(r, earth, dt, model, 5000.0, rate, force)
        want = predict_covariance(p, phi, q)
        got = predict_covariance_jit(p, r, earth, dt, rate, force, model.gyro_gm_tau_s,
                                     process_noise_diagonal(dt, model, 5000.0))
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12 * np.abs(want).max())
        assert not np.shares_memory(got, p)


def test_jitted_schmidt_update_is_the_numpy_update() -> None:
    rng = np.random.default_rng(22)
    for k in (2, 5, 8):
        p = _spd(rng, NX)
        h = rng.normal(size=(k, NX)) * (rng.uniform(size=(k, NX)) < 0.4)  # sparse, as ours
        r_diag = rng.uniform(0.5, 2.0, k)
        x, z = rng.normal(size=NX), rng.normal(size=k)
        consider = rng.uniform(size=NX) < 0.3
        for mask in (np.zeros(NX, dtype=bool), consider):
            want_x, want_p = schmidt_update(x, p, z, h, np.diag(r_diag), mask)
            got_x, got_p = schmidt_update_jit(x, p, z, h, r_diag, mask)
            np.testing.assert_allclose(got_x, want_x, rtol=1e-10, atol=1e-12)
            np.testing.assert_allclose(got_p, want_p, rtol=1e-10, atol=1e-10 * np.abs(p).max())
            np.testing.assert_array_equal(got_p, got_p.T)
            assert np.array_equal(got_x[mask], x[mask])  # consider states held


def test_jitted_schmidt_update_refuses_a_covariance_that_is_not_positive() -> None:
    h = np.zeros((2, NX))
    h[0, 0] = h[1, 1] = 1.0
    with pytest.raises(ValueError, match="positive definite"):
        schmidt_update_jit(np.zeros(NX), -np.eye(NX), np.zeros(2), h, np.zeros(2),
                           np.zeros(NX, dtype=bool))


def test_closed_form_inverses_equal_the_lapack_ones() -> None:
    rng = np.random.default_rng(23)
    for _ in range(20):
        m = np.eye(3) + rng.normal(0.0, 0.3, (3, 3))
        np.testing.assert_allclose(inv3(m), np.linalg.inv(m), rtol=1e-12, atol=1e-13)
    with pytest.raises(np.linalg.LinAlgError):
        inv3(np.zeros((3, 3)))
    # euler_sigma's closed-form gimbal inverse against the dense formula
    for _ in range(10):
        q = quat.normalize(rng.normal(size=4))
        cov = _spd(rng, 3) * 1e-6
        r = quat.to_matrix1(q)
        sp = float(r[0, 2])
        cp = math.sqrt(1.0 - sp * sp)
        roll = math.atan2(-r[1, 2], r[2, 2])
        cr, sr = math.cos(roll), math.sin(roll)
        minv = np.linalg.inv(np.array([[1.0, 0.0, sp], [0.0, cr, -sr * cp], [0.0, sr, cr * cp]]))
        want = np.sqrt(np.diag(minv @ cov @ minv.T))
        np.testing.assert_allclose(euler_sigma(q, cov), want, rtol=1e-10)


def test_gravity_gate_deweights_outliers_and_adapts_to_unexplained_power() -> None:
    hph = np.array([[2e-6, 1e-7], [1e-7, 3e-6]])
    sig2, noise2, g = 1e-6, 1e-4, 9.80665
    s = hph + sig2 * np.eye(2)
    small = np.array([1e-3, -5e-4])
    d2 = float(small @ np.linalg.solve(s, small))
    assert d2 < 9.0
    out, var = gate_and_adapt(small, hph, sig2, noise2, g, 0.0, 0.1, 3.0)
    assert out == sig2  # inside the gate: trusted as it is
    excess = 0.5 * float(small @ small) - 0.5 * float(np.trace(hph)) - noise2 / g**2
    assert var == pytest.approx(0.1 * min(max(excess, 0.0), 25.0 * sig2), rel=1e-12)
    big = np.array([0.05, 0.02])
    d2 = float(big @ np.linalg.solve(s, big))
    out, var = gate_and_adapt(big, hph, sig2, noise2, g, 0.0, 1.0, 3.0)
    assert out == pytest.approx(sig2 * (d2 / 9.0) ** 2, rel=1e-12)  # de-weighted, not dropped
    assert var == pytest.approx(25.0 * sig2, rel=1e-12)  # one outlier's share is clipped


def _numpy_predict(p: np.ndarray, r: np.ndarray, earth: np.ndarray, dt: float, rate: np.ndarray,
                   force: np.ndarray, gm_tau: float, q_diag: np.ndarray) -> np.ndarray:
    model = SensorModel(gyro_gm_tau_s=gm_tau)
    phi, _ = drift_dynamics(r, earth, dt, model, 5000.0, rate, force)
    return predict_covariance(p, phi, np.diag(q_diag))


def _numpy_update(x: np.ndarray, p: np.ndarray, z: np.ndarray, h: np.ndarray,
                  r_diag: np.ndarray, consider: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return schmidt_update(x, p, z, h, np.diag(r_diag), consider)


def test_the_filter_with_the_jitted_algebra_is_the_filter_with_the_numpy_algebra(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A 12 s ship run (six accelerometers, 2 kHz, fed in 500-sample chunks): the attitude, σ
    and drift of the filter as it runs agree to 1e-9 with the same filter whose predict and
    update are the numpy formulations (drift_dynamics, predict_covariance, schmidt_update)."""
    from simulator.offline import simulate

    run = simulate("ship", 12.0, seed=4, rate_hz=2000.0)
    lever = tuple(run.meta["lever_arm_m"])

    def estimate() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        est = make_estimator("stabplat", rate_hz=2000.0, lever_arm_m=lever,
                             latitude_deg=float(run.meta["latitude_deg"]))
        parts = [est.update(run.t[i:i + 500], run.gyro[i:i + 500], run.acc[i:i + 500])
                 for i in range(0, len(run.t), 500)]
        assert est.state == "running"
        return tuple(np.concatenate([getattr(p, f) for p in parts])  # type: ignore[return-value]
                     for f in ("q", "sigma_deg", "drift"))

    fast = estimate()
    monkeypatch.setattr(stabplat_module, "predict_covariance_jit", _numpy_predict)
    monkeypatch.setattr(stabplat_module, "schmidt_update_jit", _numpy_update)
    slow = estimate()
    for a, b in zip(fast, slow, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9 * np.abs(b).max())
    assert np.abs(fast[2]).max() > 0.0  # the drift was estimated, not left at zero
