"""The jitted estimator loops against the numpy formulation they replace (docs/estimator.md)."""
from __future__ import annotations

import numpy as np
import pytest

from estimator import quaternion as quat
from estimator._kernels import block_integrals, sample_outputs


def _numpy_integrals(g3: np.ndarray, d2: np.ndarray) -> tuple[np.ndarray, ...]:
    theta = g3 * d2[..., None]
    S = np.cumsum(theta, axis=1)
    tau = np.cumsum(d2, axis=1)
    s_prev, tau_prev = S - theta, tau - d2
    C = np.cumsum(0.5 * np.cross(s_prev, theta), axis=1)
    A = np.cumsum(s_prev * d2[..., None], axis=1)
    B = np.cumsum(tau_prev[..., None] * theta, axis=1)
    return S, tau, C, A, B


def _blocks(seed: int, nb: int = 4, k: int = 25) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    g3 = rng.normal(0.0, 2.0, (nb, k, 3))  # up to several rad/s: coning terms matter
    d2 = rng.uniform(1.5e-4, 2.5e-4, (nb, k))  # 5 kHz with jitter
    return g3, d2


def test_block_integrals_equal_the_cumsum_formulation() -> None:
    g3, d2 = _blocks(1)
    nb, k = d2.shape
    S, C, A, B = (np.empty((nb, k, 3)) for _ in range(4))
    tau = np.empty((nb, k))
    block_integrals(g3, d2, S, tau, C, A, B)
    for got, want in zip((S, tau, C, A, B), _numpy_integrals(g3, d2), strict=True):
        np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-18)


@pytest.mark.parametrize("gain_off", [0.0, 2e-3])
@pytest.mark.parametrize("earth", [(0.0, 0.0, 0.0), (0.0, 5.2e-5, 5.1e-5)])
def test_sample_outputs_equal_the_quaternion_module(
    gain_off: float, earth: tuple[float, float, float]
) -> None:
    g3, d2 = _blocks(2)
    nb, k = d2.shape
    S, tau, C, A, B = _numpy_integrals(g3, d2)
    rng = np.random.default_rng(3)
    beta = rng.normal(0.0, 1e-3, (nb, 3))
    gain = np.eye(3) + gain_off * rng.normal(size=(nb, 3, 3))
    q_start = quat.normalize(rng.normal(size=(nb, 4)))
    e = np.asarray(earth)
    gsens = gain_off * rng.normal(size=(nb, 3, 3))  # rad/s per m/s²: none, or some
    f = rng.normal(0.0, 5.0, (nb, k, 3))
    F = np.cumsum(f * d2[..., None], axis=1)
    n = nb * k - 7  # the last block incomplete
    q, euler, rate, drift = (np.empty((n, w)) for w in (4, 3, 3, 3))
    sample_outputs(S, tau, C, A, B, g3, beta, gain, gsens, F, f, q_start, e, n, q, euler, rate,
                   drift)

    bb = beta[:, None, :]
    alpha = S - bb * tau[..., None] + C - 0.5 * (np.cross(A, bb) + np.cross(bb, B))
    alpha = alpha - np.einsum("bij,bkj->bki", gsens, F)
    removed = bb + np.einsum("bij,bkj->bki", gsens, f)
    if not np.allclose(gain, np.eye(3)):
        alpha = np.einsum("bij,bkj->bki", gain, alpha)
    want_q = quat.multiply(q_start[:, None, :], quat.exp_map(alpha))
    if np.any(e):
        e_q = np.concatenate([np.ones(tau.shape + (1,)), (-0.5 * e) * tau[..., None]], axis=-1)
        want_q = quat.multiply(e_q, want_q)
    want_q = quat.normalize(want_q.reshape(-1, 4)[:n])
    np.testing.assert_allclose(q, want_q, atol=1e-14)
    np.testing.assert_allclose(euler, quat.to_euler(want_q), atol=1e-12)
    want_rate = np.einsum("bij,bkj->bki", gain, g3 - removed).reshape(-1, 3)[:n]
    np.testing.assert_allclose(rate, want_rate, atol=1e-14)
    np.testing.assert_allclose(drift, removed.reshape(-1, 3)[:n], atol=1e-18)


@pytest.mark.parametrize("pairs", [True, False])
def test_block_summaries_equal_the_numpy_means(pairs: bool) -> None:
    from estimator._kernels import block_summaries

    g3, d2 = _blocks(4)
    nb, k = d2.shape
    rng = np.random.default_rng(5)
    f3 = rng.normal(0.0, 3.0, (nb, k, 3)) + np.array([0.0, 0.0, 9.8])
    s3 = rng.normal(0.0, 0.5, (nb, k, 3)) if pairs else np.zeros((0, k, 3))
    count = np.full(nb, k, dtype=np.int64)
    count[-1] = k - 9  # the last block padded
    valid = np.arange(k)[None, :] < count[:, None]
    for arr in (g3, f3, d2) + ((s3,) if pairs else ()):
        arr[~valid] = 0.0
    F = np.empty((nb, k, 3))
    f_mean, gm, gq, pm = (np.empty((nb, 3)) for _ in range(4))
    f_std, g_std = np.empty(nb), np.empty(nb)
    block_summaries(g3, f3, d2, s3, count, F, f_mean, f_std, gm, gq, g_std, pm)

    w = valid[..., None] / count[:, None, None]
    want_f = (f3 * w).sum(axis=1)
    np.testing.assert_allclose(f_mean, want_f, rtol=1e-13)
    np.testing.assert_allclose(
        f_std, np.sqrt(((f3 - want_f[:, None]) ** 2 * w).sum(axis=(1, 2))), rtol=1e-12)
    np.testing.assert_allclose(gm, (g3 * w).sum(axis=1), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(gq, (g3 * g3 * w).sum(axis=1), rtol=1e-12)
    np.testing.assert_allclose(
        g_std, np.sqrt(np.maximum(gq - gm**2, 0.0).sum(axis=1)), rtol=1e-12)
    np.testing.assert_allclose(F, np.cumsum(f3 * d2[..., None], axis=1), rtol=1e-12)
    if pairs:
        np.testing.assert_allclose(pm, (s3 * w).sum(axis=1), rtol=1e-12, atol=1e-15)
    else:
        assert np.isnan(pm).all()
