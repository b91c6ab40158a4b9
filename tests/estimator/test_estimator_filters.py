"""The filters against simulator truth: drift convergence, the ship comparison, honest σ."""
from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from estimator import METHODS, make_estimator
from estimator import quaternion as quat
from estimator.errors import InputError, UnknownMethodError
from estimator.tilt import tilt_angle

# named thresholds
DRIFT_NORMALISED_RMS_MAX = 1.6  # RMS of (estimate − truth)/σ over axes and seeds
DRIFT_MAX_SIGMAS = 3.0
CONVERGED_FRACTION = 0.35  # σ of an observable drift axis relative to its prior
SHIP_MARGIN = 0.8  # stabplat tilt RMS at most this fraction of gyro's and paper's
COVERAGE_MIN, COVERAGE_MAX = 0.80, 1.0


def _run(run: Any, method: str, **kw: Any) -> tuple[Any, Any]:
    est = make_estimator(
        method,
        rate_hz=run.meta["rate_hz"],
        lever_arm_m=tuple(run.meta["lever_arm_m"]),
        latitude_deg=run.meta["latitude_deg"],
        initial_azimuth_deg=math.degrees(float(quat.to_euler(run.truth_q[0])[2])),
        **kw,
    )
    return est, est.update(run.t, run.gyro, run.acc)


def _true_drift(run: Any) -> np.ndarray:
    """Truth drift as the gyro shows it at rest: the bias process plus the g-sensitivity
    times the specific force (at constant attitude it is one more constant bias)."""
    g = np.array(run.meta["sensor_models"]["gyro_realised"]["g_sensitivity_rad_s_per_m_s2"])
    tail = slice(-2000, None)
    return run.truth_drift[tail].mean(axis=0) + g @ run.truth_force[tail].mean(axis=0)


@pytest.mark.parametrize("scenario", ["static", "turntable"])
def test_drift_converges_to_the_true_drift(sim_run: Any, scenario: str) -> None:
    normalised = []
    prior = make_estimator("stabplat", rate_hz=5000.0).model.gyro_bias_sigma
    for seed in (1, 2):
        run = sim_run(scenario, 40.0, seed)
        est, _ = _run(run, "stabplat")
        err = est.drift - _true_drift(run)
        sig = est.drift_sigma
        normalised.append(err / sig)
        assert np.all(np.abs(err) < DRIFT_MAX_SIGMAS * sig)
        # the horizontal axes are observable through gravity: they must have converged
        assert np.all(sig[:2] < CONVERGED_FRACTION * prior)
    assert float(np.sqrt(np.mean(np.square(normalised)))) < DRIFT_NORMALISED_RMS_MAX


def test_stabplat_beats_gyro_and_paper_on_a_ship(sim_run: Any) -> None:
    run = sim_run("ship", 60.0)
    keep = run.t >= 1.0
    tilt = {}
    for method in ("gyro", "paper", "stabplat"):
        _, out = _run(run, method)
        err = np.degrees(tilt_angle(out.q, run.truth_q))[keep]
        tilt[method] = float(np.sqrt(np.mean(err**2)))
    assert tilt["stabplat"] < SHIP_MARGIN * tilt["gyro"]
    assert tilt["stabplat"] < SHIP_MARGIN * tilt["paper"]


def test_sigma_is_honest_on_a_slew(sim_run: Any) -> None:
    run = sim_run("slew", 40.0)
    _, out = _run(run, "stabplat")
    keep = run.t >= 1.0
    d = np.degrees(quat.to_euler(out.q) - quat.to_euler(run.truth_q))
    d = (d + 180.0) % 360.0 - 180.0
    within = np.mean(np.abs(d[keep]) < 2.0 * out.sigma_deg[keep], axis=0)
    assert np.all(within >= COVERAGE_MIN), within
    assert np.all(within <= COVERAGE_MAX)


def test_triad_mode_at_100_hz_beats_vqf(sim_run: Any) -> None:
    # an ordinary 6-axis IMU: centre triad only, 100 Hz, no truth to start, same parameters
    from evaluation.peers import run_peer

    run = sim_run("slew", 30.0, 1, 100.0)
    triad = 0.5 * (run.acc[:, 0::2] + run.acc[:, 1::2])
    est = make_estimator("stabplat", rate_hz=100.0, latitude_deg=run.meta["latitude_deg"])
    out = est.update(run.t, run.gyro, triad)
    assert est.state == "running"
    keep = run.t >= 1.0
    ours = np.sqrt(np.mean(np.degrees(tilt_angle(out.q, run.truth_q))[keep] ** 2))
    vqf = run_peer("vqf", run.t, run.gyro, triad, 100.0)
    theirs = np.sqrt(np.mean(np.degrees(tilt_angle(vqf.q, run.truth_q))[keep] ** 2))
    assert ours < theirs


def test_states_and_latest() -> None:
    est = make_estimator("stabplat", rate_hz=100.0)
    assert est.state == "idle" and len(est.latest) == 0
    t = np.arange(50) / 100.0
    g = np.zeros((50, 3))
    a = np.tile([0.0, 0.0, 9.80665], (50, 1))
    out = est.update(t, g, a)
    assert est.state == "aligning" and len(out) == 50
    est.update(t + 0.5 + 0.01, g, a)
    est.update(t + 1.0 + 0.02, g, a)
    assert est.state == "running"
    assert np.allclose(est.latest.t, [t[-1] + 1.02])
    assert "StabplatEstimator" in repr(est)
    est.reset()
    assert est.state == "idle"


def test_methods_and_parameter_errors() -> None:
    assert set(METHODS) == {"stabplat", "paper", "gyro"}
    with pytest.raises(UnknownMethodError, match="choose from"):
        make_estimator("kalman", rate_hz=100.0)
    with pytest.raises(InputError, match="unknown parameter"):
        make_estimator("stabplat", rate_hz=100.0, gain=3)
    est = make_estimator("gyro", rate_hz=100.0)
    with pytest.raises(InputError, match="sample 2: gyro is not finite"):
        g = np.zeros((4, 3))
        g[2, 1] = np.nan
        est.update(np.arange(4) / 100.0, g, np.zeros((4, 3)))
    with pytest.raises(InputError, match="sample 3: time"):
        est.update(np.array([0.0, 0.01, 0.02, 0.02]), np.zeros((4, 3)), np.zeros((4, 3)))


def test_pair_differences_improve_the_turntable_azimuth(sim_run: Any) -> None:
    # no gravity measurement sees the vertical gyro's scale error on a rate table; the squared
    # rates of the pair differences do (corrected eq. 3): a wrong sign there would ruin it
    # (how much they help depends on the unit's draw of accelerometer scale errors, which limit
    # them: two seeds, 150 s, the mean RMS)
    err = {True: 0.0, False: 0.0, "gyro": 0.0}
    for seed in (1, 2):
        run = sim_run("turntable", 150.0, seed)
        keep = run.t >= 1.0
        for flag in (True, False, "gyro"):
            if flag == "gyro":
                _, out = _run(run, "gyro")
            else:
                _, out = _run(run, "stabplat", squared_rate=flag)
            d = np.degrees(quat.to_euler(out.q)[:, 2] - quat.to_euler(run.truth_q)[:, 2])
            d = (d + 180.0) % 360.0 - 180.0
            err[flag] += float(np.sqrt(np.mean(d[keep] ** 2))) / 2.0
    assert err[True] < 0.7 * err[False]
    assert err[True] < 0.5 * err["gyro"]


def test_schmidt_update_is_the_kalman_update_and_holds_consider_states() -> None:
    from filterpy.kalman import KalmanFilter

    from estimator.filters import schmidt_update

    rng = np.random.default_rng(3)
    n, k = 6, 3
    a = rng.standard_normal((n, n))
    p = a @ a.T + np.eye(n)
    h = rng.standard_normal((k, n))
    r = np.diag(rng.uniform(0.5, 2.0, k))
    x = rng.standard_normal(n)
    z = rng.standard_normal(k)
    kf = KalmanFilter(dim_x=n, dim_z=k)
    kf.x, kf.P = x.reshape(-1, 1).copy(), p.copy()
    kf.update(z.reshape(-1, 1), R=r, H=h)
    x1, p1 = schmidt_update(x, p, z, h, r)
    assert np.allclose(x1, kf.x.reshape(-1)) and np.allclose(p1, kf.P)
    consider = np.zeros(n, dtype=bool)
    consider[3:5] = True
    x2, p2 = schmidt_update(x, p, z, h, r, consider)
    assert np.array_equal(x2[consider], x[consider])  # the estimate is held ...
    held = np.ix_(consider, consider)
    assert np.allclose(p2[held], p[held])  # ... and so is its σ
    # a suboptimal gain never claims more than the optimal one
    assert np.all(np.linalg.eigvalsh(p2 - p1) > -1e-12)
    assert np.trace(p2) > np.trace(p1)


def _dense_drift_dynamics(r: np.ndarray, earth: np.ndarray, dt: float, model: Any, rate_hz: float,
                          rate: np.ndarray, force: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """drift_dynamics as the dense formulation: F, Φ = I + F Δt + ½ (F Δt)², Q block by block."""
    from estimator.filters import NX, skew

    f = np.zeros((NX, NX))
    f[0:3, 0:3] = -skew(earth)
    f[0:3, 3:6] = -r
    f[0:3, 6:9] = -r
    f[6:9, 6:9] = -np.eye(3) / model.gyro_gm_tau_s
    f[0:3, 12:21] = -(r[:, :, None] * rate[None, None, :]).reshape(3, 9)
    f[0:3, 21:30] = -(r[:, :, None] * force[None, None, :]).reshape(3, 9)
    fd = f * dt
    phi = np.eye(NX) + fd + 0.5 * fd @ fd
    q = np.zeros((NX, NX))
    q_b = model.gyro_bias_walk**2 * dt
    q_m = model.gyro_gm_sigma**2 * (1.0 - math.exp(-2.0 * dt / model.gyro_gm_tau_s))
    q[0:3, 0:3] = np.eye(3) * (model.arw(rate_hz) ** 2 * dt + (q_b + q_m) * dt * dt / 3.0)
    q[3:6, 3:6] = np.eye(3) * q_b
    q[6:9, 6:9] = np.eye(3) * q_m
    q[9:12, 9:12] = np.eye(3) * (1e-5**2) * dt
    q[30:33, 30:33] = np.eye(3) * model.pair_bias_walk**2 * dt
    return phi, q


@pytest.mark.parametrize("dt", [0.05, 0.0498, 0.25])
def test_drift_dynamics_and_prediction_equal_the_dense_products(dt: float) -> None:
    """The structured Φ, Q and Φ P Φᵀ + Q against the dense formulation: Q exactly, Φ and the
    prediction to rounding (only the order of the sums differs)."""
    from estimator.filters import SensorModel, drift_dynamics, predict_covariance

    rng = np.random.default_rng(11)
    model = SensorModel(gyro_gm_tau_s=0.3)  # a short τ: the m block of (F Δt)² matters
    r = quat.to_matrix(quat.normalize(rng.normal(size=4)))
    earth = np.array([0.0, 5.2e-5, 5.1e-5])
    rate, force = rng.normal(0.0, 2.0, 3), rng.normal(0.0, 9.8, 3)
    phi, q = drift_dynamics(r, earth, dt, model, 5000.0, rate, force)
    want_phi, want_q = _dense_drift_dynamics(r, earth, dt, model, 5000.0, rate, force)
    np.testing.assert_array_equal(q, want_q)
    np.testing.assert_allclose(phi, want_phi, rtol=1e-15, atol=1e-16)
    # Φ differs from I only in rows 0:9, which predict_covariance relies on
    np.testing.assert_array_equal(phi[9:], np.eye(len(phi))[9:])
    a = rng.normal(size=phi.shape)
    p = a @ a.T
    np.testing.assert_allclose(predict_covariance(p, phi, q), phi @ p @ phi.T + q,
                               rtol=1e-13, atol=1e-13)
    phi0, _ = drift_dynamics(r, earth, dt, model, 5000.0)  # no rate, no force: blocks zero
    assert not phi0[0:3, 12:30].any()


def _relative_attitude_error_deg(t: np.ndarray, q: np.ndarray, truth: np.ndarray,
                                 t0: float) -> np.ndarray:
    """Angle (°) between the estimated and the true rotation since ``t0``: blind to the
    alignment, so only what the integration adds is left."""
    i0 = int(np.searchsorted(t, t0))
    est = quat.multiply(q[i0:], quat.conjugate(q[i0]))
    ref = quat.multiply(truth[i0:], quat.conjugate(truth[i0]))
    d = quat.multiply(quat.conjugate(ref), est)
    return np.degrees(2.0 * np.arccos(np.clip(np.abs(d[:, 0]), 0.0, 1.0)))


def test_lag_compensation_undoes_the_gyros_output_filter() -> None:
    """Ideal sensors except the gyros' 100 Hz first-order output filter, slews of 240 °/s: the
    integrated attitude lags by ω τ (0.4° at 240 °/s) unless the lag is undone; undone, the
    error is what the same run without any filter gives. Undoing it with the wrong sign
    would double the lag instead."""
    from dataclasses import replace

    from simulator.models import AccelerometerModel, GyroModel
    from simulator.offline import simulate

    errors = {}
    for bandwidth in (100.0, 1e6):
        run = simulate("slew", 40.0, 3, gyro=replace(GyroModel.ideal(), bandwidth_hz=bandwidth),
                       acc=AccelerometerModel.ideal())
        for lag in (False, True):
            _, out = _run(run, "gyro", lag_compensation=lag)
            err = _relative_attitude_error_deg(run.t, out.q, run.truth_q, 1.0)
            errors[bandwidth, lag] = float(np.percentile(err, 99))
    assert errors[100.0, False] > 0.3  # the lag is there
    assert errors[100.0, True] < 0.6 * errors[100.0, False]
    assert errors[100.0, True] < 1.3 * errors[1e6, False]  # as if there were no filter


def test_gravity_jacobian_matches_the_measurement_to_first_order() -> None:
    """The gravity direction of accelerometers reading ``(I + E) f + a`` on an attitude off
    by φ: ``H x`` gives the horizontal components to first order in (φ, a, E), with the
    columns where the state vector keeps them (a wrong sign or a transposed E fails)."""
    from estimator.filters import NX, gravity_jacobian

    rng = np.random.default_rng(12)
    g = 9.80665
    for _ in range(5):
        r_true = quat.to_matrix1(quat.normalize(rng.normal(size=4)))
        f = r_true.T @ np.array([0.0, 0.0, g])  # at rest: gravity up, in platform axes
        x = np.zeros(NX)
        x[0:3] = rng.normal(0.0, 2e-3, 3)
        x[9:12] = rng.normal(0.0, 0.03, 3)
        x[36:45] = rng.normal(0.0, 3e-3, 9)
        e_mat = x[36:45].reshape(3, 3)
        measured = (np.eye(3) + e_mat) @ f + x[9:12]
        # the estimate's attitude: R_true = (I + [φ×]) R, i.e. R = exp(−φ) R_true
        r_est = quat.to_matrix1(quat.exp_map1(-x[0:3])) @ r_true
        f_ref = r_est @ measured
        z = f_ref[:2] / np.linalg.norm(f_ref)
        h = gravity_jacobian(r_est, measured, g)
        assert np.all(h[:, 12:36] == 0.0) and np.all(h[:, 45:] == 0.0)
        np.testing.assert_allclose(h @ x, z, rtol=0.0, atol=0.03 * np.abs(z).max())
        # and each part alone has its share
        for part in (slice(0, 3), slice(9, 12), slice(36, 45)):
            assert np.abs(h[:, part] @ x[part]).max() > 0.0


def test_lag_term_integrates_point_samples_by_the_trapezoid() -> None:
    """A rate ramp about Z, ``ω = α t``, sampled at 100 Hz with no output filter: each sample
    is the rate at its instant, so the trapezoid is exact, while the plain rectangle (each
    interval at the rate of its end) runs ahead by half a sample, ``½ α t dt`` of angle."""
    rate, alpha, dur = 100.0, 0.5, 4.0
    t = np.arange(1, int(rate * dur) + 1) / rate
    gyro = np.zeros((len(t), 3))
    gyro[:, 2] = alpha * np.clip(t - 1.5, 0.0, None)  # at rest through the alignment
    acc = np.tile([0.0, 0.0, 9.80665], (len(t), 1))
    truth = 0.5 * alpha * (t[-1] - 1.5) ** 2
    err = {}
    for lag in (False, True):
        est = make_estimator("gyro", rate_hz=rate, earth_rate=False, lag_compensation=lag,
                             gyro_bandwidth_hz=math.inf)
        out = est.update(t, gyro, acc)
        err[lag] = abs(float(quat.to_euler(out.q[-1])[2]) - truth)
    rectangle = 0.5 * alpha * (t[-1] - 1.5) / rate  # what the rectangle runs ahead by
    assert err[False] > 0.8 * rectangle
    assert err[True] < 1e-3 * rectangle


def test_gravity_measurement_undoes_the_turn_inside_each_block() -> None:
    """A perfect triad turning at 4 rad/s about an axis 45° off the vertical, 20 s at 5 kHz:
    gravity seen in the block's mid-sample axes keeps the filter level to a few thousandths
    of a degree. The plain block mean turned by the mid attitude would hold it 0.05° off
    ((ω T)² sin 2ψ / 48 for 50 ms blocks) for the whole run."""
    rate, hz = 4.0, 5000.0
    axis = np.array([math.sqrt(0.5), 0.0, math.sqrt(0.5)])
    t = np.arange(int(20.0 * hz)) / hz
    q = quat.exp_map(np.outer(t, axis * rate))  # platform -> reference
    f = quat.rotate(quat.conjugate(q), np.broadcast_to([0.0, 0.0, 9.80665], (len(t), 3)))
    gyro = np.broadcast_to(axis * rate, (len(t), 3)).copy()
    est = make_estimator("stabplat", rate_hz=hz, earth_rate=False, lag_compensation=False)
    tilt = np.degrees(tilt_angle(est.update(t, gyro, f).q, q))[t > 2.0]
    assert float(np.sqrt(np.mean(tilt**2))) < 0.01


def test_importing_the_filters_loads_neither_filterpy_nor_scipy_stats() -> None:
    """filterpy.kalman imports scipy.stats (seconds of cold start): only the paper scheme may
    load it, when it builds its filter (docs/decisions.md)."""
    import subprocess
    import sys

    probe = (
        "import sys, estimator.filters, estimator.api\n"
        "from estimator import make_estimator\n"
        "make_estimator('stabplat', rate_hz=100.0)\n"
        "print(sorted(m for m in ('filterpy', 'scipy.stats') if m in sys.modules))\n"
        "make_estimator('paper', rate_hz=100.0)\n"
        "print('filterpy' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                         check=True, timeout=120).stdout.split("\n")
    assert out[0] == "[]"
    assert out[1] == "True"  # the probe would see it: the paper scheme does load it
