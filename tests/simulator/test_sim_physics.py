"""Physics that a wrong simulator would fail: gravity, lever arms, gyro error model, Allan."""

from __future__ import annotations

import math

import numpy as np
from scipy.signal import lfilter
from sim_helpers import overlapping_adev

from estimator import quaternion as quat
from protocol import raw
from protocol.calibration import ACC_NOMINAL_SCALE, GYRO_NOMINAL_SCALE
from simulator import AccelerometerModel, GyroModel, simulate
from simulator.models import BIAS_INSTABILITY_FLOOR, _gm_allan_shape

G = raw.STANDARD_GRAVITY_M_S2
IDEAL = {"gyro": GyroModel.ideal(), "acc": AccelerometerModel.ideal()}
# One accelerometer code is 0.27 m/s²; with 1 LSB rms ADC noise the mean of N samples of a
# pair term is good to ~ 0.27 * 1.04 / sqrt(2 N) per sensor.
ACC_LSB = ACC_NOMINAL_SCALE


def _mean_tol(n: int) -> float:
    return 5.0 * ACC_LSB * 1.1 / math.sqrt(n)


def test_at_rest_and_level_pairs_read_gravity_and_no_difference() -> None:
    run = simulate("static", 2.0, seed=11, mode="disarmed", **IDEAL)
    n = len(run)
    avg = run.acc_center.mean(axis=0)
    diff = run.pair_difference.mean(axis=0)
    assert np.allclose(avg, [0.0, 0.0, G], atol=_mean_tol(n))
    assert np.allclose(diff, 0.0, atol=2 * _mean_tol(n))
    assert np.allclose(run.truth_force, [0.0, 0.0, G], atol=1e-9)  # +g on Z at rest, level


def test_turntable_about_z_pair_differences_are_2_l_omega_squared() -> None:
    """Δa_i = a(G'_i) - a(G_i) (sensor at -L minus sensor at +L) = +2 L Ω² on X and Y."""
    rate_dps = 150.0
    run = simulate(
        "turntable", 2.0, seed=5, rates_dps=(rate_dps,), ramp_s=0.0, **IDEAL
    )
    omega = math.radians(rate_dps)
    lever = run.meta["lever_arm_m"]
    diff = run.pair_difference.mean(axis=0)
    n = len(run)
    assert abs(diff[0] - 2 * lever[0] * omega**2) < 2 * _mean_tol(n)
    assert abs(diff[1] - 2 * lever[1] * omega**2) < 2 * _mean_tol(n)
    assert abs(diff[2]) < 2 * _mean_tol(n)
    assert np.allclose(run.truth_rate[:, 2], omega, atol=1e-3)  # neutral: follows the table


def test_turntable_with_realistic_sensors_after_a_zero_rate_calibration() -> None:
    """Default errors (biases, scale, misalignment, noise): the difference between a run at
    300 °/s and one at rest on the same unit is 2 L Ω² to within the scale errors (3σ)."""
    omega = math.radians(300.0)
    spin = simulate("turntable", 1.0, seed=6, rates_dps=(300.0,), ramp_s=0.0)
    rest = simulate("turntable", 1.0, seed=6, rates_dps=(0.0,), ramp_s=0.0)
    lever = np.asarray(spin.meta["lever_arm_m"])
    delta = spin.pair_difference.mean(axis=0) - rest.pair_difference.mean(axis=0)
    expected = np.array([2 * lever[0] * omega**2, 2 * lever[1] * omega**2, 0.0])
    tol = 3 * 0.005 * 2 * lever * omega**2 + 2 * _mean_tol(len(spin))
    assert np.all(np.abs(delta - expected) < tol)


def test_pair_averages_equal_centre_force_under_any_motion() -> None:
    """Vehicle (vibration, turns, braking) and ship: the pair average is the centre specific
    force sample by sample, to within the ADC resolution (eq. 2, radial sensing)."""
    for scenario in ("vehicle", "ship"):
        run = simulate(scenario, 3.0, seed=2, **IDEAL)
        err = run.acc_center - run.truth_force
        assert np.abs(err).max() < 3.5 * ACC_LSB  # per sample: quantisation + 1 LSB noise
        assert np.abs(err.mean(axis=0)).max() < _mean_tol(len(run))
        assert np.ptp(run.truth_force, axis=0).max() > 0.5  # the motion is real


def test_pair_differences_give_the_squared_rates() -> None:
    """Δa_i / (2 L_i) = sum of the squares of the other two rates (the corrected eq. 3)."""
    run = simulate("turntable", 2.0, seed=8, axis=(1.0, 1.0, 1.0), rates_dps=(200.0,),
                   ramp_s=0.0, **IDEAL)
    w2 = run.truth_rate**2
    lever = np.asarray(run.meta["lever_arm_m"])
    pair = run.pair_difference / (2 * lever)
    expected = np.stack([w2[:, 1] + w2[:, 2], w2[:, 0] + w2[:, 2], w2[:, 0] + w2[:, 1]], axis=1)
    assert np.allclose(pair.mean(axis=0), expected.mean(axis=0), rtol=0.02)
    # each squared rate: half the sum of the other two pair terms minus its own
    recovered = 0.5 * (pair.sum(axis=1, keepdims=True) - 2 * pair)
    assert np.allclose(recovered.mean(axis=0), w2.mean(axis=0), rtol=0.05)


def test_gyro_outputs_are_truth_plus_the_modelled_errors() -> None:
    rate_hz = 5000.0
    run = simulate("ship", 4.0, seed=21, sea_state=5)
    model = GyroModel()
    real = run.meta["sensor_models"]["gyro_realised"]
    m = np.asarray(real["scale_misalignment"])
    g = np.asarray(real["g_sensitivity_rad_s_per_m_s2"])
    x = run.truth_rate @ m.T + run.truth_force @ g.T
    alpha = math.exp(-2 * math.pi * model.bandwidth_hz / rate_hz)
    filtered = lfilter([1 - alpha], [1, -alpha], x, axis=0, zi=alpha * x[:1])[0]
    # causal: the sample at t_k is the filter's output having seen the rates up to t_k, and
    # truth_rate[k] is the rate of the interval after t_k, so it shows from sample k + 1 on
    residual = run.gyro[1:] - (filtered[:-1] + run.truth_drift[1:])
    sigma_w = math.radians(model.noise_density_dps_rthz) * math.sqrt(rate_hz)
    analog = sigma_w**2 * (1 - alpha) / (1 + alpha)
    adc = GYRO_NOMINAL_SCALE**2 * (1.0 + 1.0 / 12.0)  # 1 LSB rms noise + quantisation
    expected_sigma = math.sqrt(analog + adc)
    assert np.allclose(residual.std(axis=0), expected_sigma, rtol=0.1)
    # the filtered noise is correlated over a few samples: a quarter of N are independent
    assert np.abs(residual.mean(axis=0)).max() < 5 * expected_sigma / math.sqrt(len(run) / 4)


def test_a_gyro_sample_knows_the_rate_up_to_its_instant_and_no_further() -> None:
    """Causality at fast rate changes: the sample at t_k is the filter's output after the
    rates up to t_k (truth_rate[k - 1] the last of them), so among the alignments of the
    filtered truth one sample late fits best; the same alignment or two samples late leave
    the rate change of one sample in the residual."""
    run = simulate("slew", 8.0, seed=3)
    real = run.meta["sensor_models"]["gyro_realised"]
    x = (run.truth_rate @ np.asarray(real["scale_misalignment"]).T
         + run.truth_force @ np.asarray(real["g_sensitivity_rad_s_per_m_s2"]).T)
    alpha = math.exp(-2 * math.pi * GyroModel().bandwidth_hz / 5000.0)
    filtered = lfilter([1 - alpha], [1, -alpha], x, axis=0, zi=alpha * x[:1])[0]
    assert np.degrees(np.abs(run.truth_rate).max()) > 150.0  # fast enough to tell
    spread = {}
    for late in (0, 1, 2):
        fit = filtered[2 - late : len(filtered) - late] + run.truth_drift[2:]
        spread[late] = float(np.sum((run.gyro[2:] - fit).std(axis=0) ** 2))
    assert spread[1] < 0.97 * min(spread[0], spread[2])


def test_allan_deviation_shows_the_modelled_arw_and_bias_instability() -> None:
    """A long static run (motors off, so the platform is still): the Allan deviation must show
    the modelled angle random walk (analog noise and the ADC's share at this sample rate)
    and the Gauss–Markov bias instability, each within 20 %."""
    rate_hz, duration = 1000.0, 1500.0
    model = GyroModel()
    run = simulate("static", duration, seed=4, rate_hz=rate_hz, mode="disarmed")
    dt = 1.0 / rate_hz
    x = run.gyro[:, 0]
    n_model = math.radians(model.noise_density_dps_rthz)
    n_adc2 = GYRO_NOMINAL_SCALE**2 * (1.0 + 1.0 / 12.0) * dt
    arw_model = math.sqrt(n_model**2 + n_adc2)  # rad/s/sqrt(Hz) = rad/sqrt(s)
    sigma_gm = run.meta["sensor_models"]["gyro_realised"]["gm_sigma_rad_s"]
    t_c = model.bias_correlation_s

    def adev_model(tau: np.ndarray) -> np.ndarray:
        gm = np.array([_gm_allan_shape(float(t / t_c)) for t in tau]) * sigma_gm**2
        return np.sqrt(arw_model**2 / tau + gm)

    short = np.array([0.05, 0.1, 0.2, 0.5])
    arw_measured = np.mean(overlapping_adev(x, dt, short) * np.sqrt(short))
    gm_part = adev_model(short) ** 2 - arw_model**2 / short
    arw_corrected = math.sqrt(arw_measured**2 - np.mean(gm_part * short))
    assert abs(arw_corrected / arw_model - 1) < 0.2

    tau_peak = 1.89 * t_c
    measured = overlapping_adev(x, dt, np.array([tau_peak]))[0]
    gm_adev = math.sqrt(max(0.0, measured**2 - arw_model**2 / tau_peak))
    bi_measured = gm_adev / BIAS_INSTABILITY_FLOOR
    assert abs(bi_measured / math.radians(model.bias_instability_dps) - 1) < 0.2

    taus = np.array([0.01, 0.1, 1.0, 5.0, 20.0, 50.0])
    assert np.allclose(overlapping_adev(x, dt, taus), adev_model(taus), rtol=0.2)


def test_base_motion_rates_and_accelerations_are_consistent() -> None:
    """The analytic base rate and angular acceleration against numerical derivatives of the
    base attitude (q' = q ⊗ w / 2) and of the rate itself."""
    from simulator.scenarios import make_scenario

    rng = np.random.default_rng(0)
    for name in ("ship", "vehicle", "turntable"):
        motion = make_scenario(name).base_motion(rng)
        t = np.linspace(3.0, 40.0, 97)
        h = 1e-5
        q, w, _ = motion.sample(t)
        qp, wp, _ = motion.sample(t + h)
        qm, wm, _ = motion.sample(t - h)
        dq = (qp - qm) / (2 * h)
        w_num = 2.0 * quat.multiply(quat.conjugate(q), dq)[:, 1:]
        assert np.allclose(w, w_num, atol=1e-6), name
    # the lever-arm part of the mount acceleration is d²(R_b r)/dt² (checks the analytic ε)
    r = np.array([1.5, -0.5, 2.0])
    for name in ("ship", "vehicle"):
        with_arm = make_scenario(name, mount_m=tuple(r)).base_motion(np.random.default_rng(1))
        no_arm = make_scenario(name, mount_m=(0.0, 0.0, 0.0)).base_motion(np.random.default_rng(1))
        t = np.linspace(3.0, 40.0, 41)
        h = 1e-4
        arm = np.tile(r, (len(t), 1))
        pos = [quat.rotate(with_arm.sample(t + d)[0], arm) for d in (-h, 0.0, h)]
        numeric = (pos[0] - 2 * pos[1] + pos[2]) / h**2
        analytic = with_arm.sample(t)[2] - no_arm.sample(t)[2]
        assert np.allclose(analytic, numeric, atol=2e-3 * max(1.0, np.abs(numeric).max())), name
