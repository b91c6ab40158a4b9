"""The jitted estimator loops against the numpy formulation they replace (docs/estimator.md)."""
from __future__ import annotations

import numpy as np
import pytest

from estimator import make_estimator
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


def _numpy_first_error(tt: np.ndarray, g: np.ndarray, a: np.ndarray,
                       t_last: float | None) -> str | None:
    """The numpy validation check_samples replaces: the message for the first bad sample."""
    n = len(tt)
    for name, arr in (("t", tt), ("gyro", g), ("acc", a)):
        bad = ~np.isfinite(arr.reshape(n, -1)).all(axis=1)
        if bad.any():
            return f"sample {int(np.argmax(bad))}: {name} is not finite"
    if t_last is not None and tt[0] <= t_last:
        return f"sample 0: time {float(tt[0])!r} does not follow {t_last!r}"
    if n > 1 and not bool((tt[1:] > tt[:-1]).all()):
        i = int(np.argmax(np.diff(tt) <= 0)) + 1
        return f"sample {i}: time {float(tt[i])!r} is not after {float(tt[i - 1])!r}"
    return None


def _bad_inputs(seed: int, cols: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Up to three kinds of damage at random samples of a 40-sample chunk."""
    rng = np.random.default_rng(seed)
    n = 40
    tt = 10.0 + np.arange(n) / 5000.0
    g = rng.normal(0.0, 0.1, (n, 3))
    a = rng.normal(0.0, 9.8, (n, cols))
    for _ in range(rng.integers(0, 4)):
        which = rng.integers(0, 5)
        i = int(rng.integers(0, n))
        bad = rng.choice([np.nan, np.inf, -np.inf])
        if which == 0:
            tt[i] = bad
        elif which == 1:
            g[i, rng.integers(0, 3)] = bad
        elif which == 2:
            a[i, rng.integers(0, cols)] = bad
        elif which == 3 and i > 0:
            tt[i] = tt[i - 1] - rng.choice([0.0, 1e-4])  # repeated or backwards
        else:
            tt[0] = 9.0  # before the previous chunk's last sample
    return tt, g, a


@pytest.mark.parametrize("cols", [6, 3])
def test_validation_names_the_first_bad_sample_like_the_numpy_checks(cols: int) -> None:
    from estimator.errors import InputError

    raised = 0
    for seed in range(300):
        tt, g, a = _bad_inputs(seed, cols)
        t_last = None if seed % 3 == 0 else 9.5
        want = _numpy_first_error(tt, g, a, t_last)
        est = make_estimator("stabplat", rate_hz=5000.0)
        if t_last is not None:  # one good chunk ending at t_last
            est.update([t_last - 1e-3, t_last], np.zeros((2, 3)), np.full((2, cols), 1.0))
        if want is None:
            assert len(est.update(tt, g, a)) == len(tt)
        else:
            raised += 1
            with pytest.raises(InputError) as info:
                est.update(tt, g, a)
            assert str(info.value) == want
    assert raised > 150  # most cases are damaged


def test_validation_of_one_sample_and_of_none() -> None:
    est = make_estimator("stabplat", rate_hz=5000.0)
    assert len(est.update(np.zeros(0), np.zeros((0, 3)), np.zeros((0, 6)))) == 0
    assert len(est.update([1.0], np.zeros((1, 3)), np.ones((1, 6)))) == 1
    with pytest.raises(ValueError, match="sample 0: time 1.0 does not follow 1.0"):
        est.update([1.0], np.zeros((1, 3)), np.ones((1, 6)))


def _numpy_blocks(tt: np.ndarray, g: np.ndarray, a: np.ndarray, t_prev: float, k: int,
                  lever: np.ndarray) -> dict[str, np.ndarray]:
    """The numpy formulation stream_blocks replaces (all samples of the blocks given at once):
    dt, pair average and pair terms, zero padding to whole blocks, then the jitted integrals
    and means on the reshaped arrays."""
    from estimator._kernels import block_integrals, block_summaries
    from estimator.sixacc import pair_average, pair_terms

    n = len(tt)
    nb = -(-n // k)
    pad = nb * k - n
    dt = np.empty(n)
    dt[0] = tt[0] - t_prev
    dt[1:] = np.diff(tt)
    np.minimum(dt, 0.25, out=dt)
    six = a.shape[1] == 6
    f = pair_average(a) if six else a
    s = pair_terms(a, lever) if six else np.zeros((0, 3))
    valid = np.ones(nb * k, dtype=bool)
    valid[n:] = False

    def padded(x: np.ndarray) -> np.ndarray:
        return np.concatenate([x, np.zeros((pad,) + x.shape[1:])])

    g3 = padded(g).reshape(nb, k, 3)
    f3 = padded(f).reshape(nb, k, 3)
    d2 = padded(dt).reshape(nb, k)
    s3 = padded(s).reshape(nb, k, 3) if six else np.zeros((0, k, 3))
    S, C, A, B, F = (np.empty((nb, k, 3)) for _ in range(5))
    tau = np.empty((nb, k))
    block_integrals(g3, d2, S, tau, C, A, B)
    count = np.full(nb, k, dtype=np.int64)
    count[-1] = k - pad
    f_mean, gm, gq, pm = (np.empty((nb, 3)) for _ in range(4))
    f_std, g_std = np.empty(nb), np.empty(nb)
    block_summaries(g3, f3, d2, s3, count, F, f_mean, f_std, gm, gq, g_std, pm)
    return {"gyro": g3, "f": f3, "dt": d2, "valid": valid.reshape(nb, k), "S": S, "tau": tau,
            "C": C, "A": A, "B": B, "F": F, "f_mean": f_mean, "f_std": f_std, "gyro_mean": gm,
            "gyro_sq_mean": gq, "gyro_std": g_std, "pair_mean": pm, "count": count}


_BLOCK_FIELDS = ("gyro", "f", "dt", "valid", "S", "tau", "C", "A", "B", "F", "f_mean", "f_std",
                 "gyro_mean", "gyro_sq_mean", "gyro_std", "pair_mean", "count")


@pytest.mark.parametrize("cols", [6, 3])
def test_stream_blocks_equal_the_numpy_formulation_bit_for_bit(cols: int) -> None:
    """Chunks of every kind (inside one block, across several, ending on a block edge, one
    sample) carried over as pending: each call's blocks are those numpy gives for the pending
    and new samples together, bit for bit."""
    from estimator._kernels import block_rotated_means, stream_blocks

    k = 25
    lever = np.array([0.1, 0.12, 0.09])
    rng = np.random.default_rng(6)
    n = 400
    tt = 3.0 + np.cumsum(rng.uniform(1.5e-4, 2.5e-4, n))
    tt[200] += 0.4  # a gap: dt clipped to 0.25 s
    g = rng.normal(0.0, 2.0, (n, 3))
    a = rng.normal(0.0, 9.8, (n, cols))
    pend = (np.empty((k, 3)), np.empty((k, 3)), np.empty((k, 3)), np.empty(k))
    n_pend, start = 0, 0
    t_prev = tt[0] - 2e-4
    for size in (7, 18, 60, 25, 1, 49, 50, 13, 100, 77):
        stop = start + size
        got = stream_blocks(tt[start:stop], g[start:stop], a[start:stop],
                            tt[start - 1] if start else t_prev, lever, k, *pend, n_pend,
                            np.full((3, 3), np.nan), 0.0, 0.0)
        first = start - n_pend  # the pending samples lead the blocks
        want = _numpy_blocks(tt[first:stop], g[first:stop], a[first:stop],
                             tt[first - 1] if first else t_prev, k, lever)
        for name, value in zip(_BLOCK_FIELDS, got[:-2], strict=True):
            np.testing.assert_array_equal(value, want[name], err_msg=name)
        # the rotated means: block_rotated_means of those blocks (tested on its own below)
        np.testing.assert_array_equal(got[-1], block_rotated_means(
            want["S"], want["C"], want["f"], want["count"], k // 2 - 1))
        n_pend = got[-2]
        assert n_pend == (stop - first) % k
        start = stop
    assert start == n


@pytest.mark.parametrize("cols", [6, 3])
def test_estimate_rows_are_sample_outputs_in_degrees(cols: int) -> None:
    """estimate_rows gives sample_outputs' rows from ``first`` on, the angles and each block's
    σ in degrees exactly as np.rad2deg gives them."""
    from estimator._kernels import estimate_rows, stream_blocks

    k = 25
    rng = np.random.default_rng(8)
    n = 90
    tt = np.arange(1, n + 1) * 2e-4
    pend = (np.empty((k, 3)), np.empty((k, 3)), np.empty((k, 3)), np.empty(k))
    (g3, f3, _, _, S, tau, C, A, B, F, *_) = stream_blocks(
        tt, rng.normal(0.0, 2.0, (n, 3)), rng.normal(0.0, 9.8, (n, cols)), 0.0,
        np.array([0.1, 0.1, 0.1]), k, *pend, 0, np.full((3, 3), np.nan), 0.0, 0.0)
    nb = len(tau)
    beta = rng.normal(0.0, 1e-3, (nb, 3))
    gain = np.eye(3) + 2e-3 * rng.normal(size=(nb, 3, 3))
    gsens = 1e-4 * rng.normal(size=(nb, 3, 3))
    q_start = quat.normalize(rng.normal(size=(nb, 4)))
    sigma = rng.uniform(1e-4, 0.1, (nb, 3))
    earth = np.array([0.0, 5.2e-5, 5.1e-5])
    q, euler, rate, drift = (np.empty((n, w)) for w in (4, 3, 3, 3))
    sample_outputs(S, tau, C, A, B, g3, beta, gain, gsens, F, f3, q_start, earth, n, q, euler,
                   rate, drift)
    sigma_deg = np.rad2deg(np.repeat(sigma, k, axis=0)[:n])
    for first in (0, 1, 24, 25, 60, n - 1):
        got = estimate_rows(S, tau, C, A, B, g3, beta, gain, gsens, F, f3, q_start, sigma,
                            earth, first, n)
        want = (q, np.rad2deg(euler), sigma_deg, rate, drift)
        for value, ref in zip(got, want, strict=True):
            np.testing.assert_array_equal(value, ref[first:])


@pytest.mark.parametrize("earth", [(0.0, 0.0, 0.0), (0.0, 5.2e-5, 5.1e-5)])
@pytest.mark.parametrize("spin", [1e-3, 2.0])  # the series and the exact branch of exp_map1
def test_block_attitudes_equal_the_quaternion_module(
    earth: tuple[float, float, float], spin: float
) -> None:
    from estimator._kernels import block_attitudes

    rng = np.random.default_rng(9)
    nb, k = 3, 25
    g3 = rng.normal(0.0, spin, (nb, k, 3))
    d2 = rng.uniform(1.5e-4, 2.5e-4, (nb, k))
    S, tau, C, A, B = _numpy_integrals(g3, d2)
    F = np.cumsum(rng.normal(0.0, 5.0, (nb, k, 3)) * d2[..., None], axis=1)
    e = np.asarray(earth)
    for b in range(nb):
        beta = rng.normal(0.0, 1e-3, 3)
        gsens = 1e-4 * rng.normal(size=(3, 3))
        gain = np.eye(3) + 2e-3 * rng.normal(size=(3, 3))
        q0 = quat.normalize(rng.normal(size=4))
        got = block_attitudes(S, tau, C, A, B, F, b, 11, k - 1, beta, gsens, gain, q0, e)
        for row, j in zip(got, (11, k - 1), strict=True):
            alpha = (S[b, j] - beta * tau[b, j] + C[b, j]
                     - 0.5 * (quat.cross1(A[b, j], beta) + quat.cross1(beta, B[b, j])))
            want = quat.multiply1(q0, quat.exp_map1(gain @ (alpha - gsens @ F[b, j])))
            if np.any(e):
                want = quat.multiply1(quat.exp_map1(-e * tau[b, j]), want)
            want = want / np.sqrt(want @ want)
            np.testing.assert_allclose(row, want, rtol=0.0, atol=4e-16)  # 1-2 ulp


@pytest.mark.parametrize("cols", [6, 3])
def test_stream_blocks_undo_the_sensor_lag_as_the_differentiated_rate_would(cols: int) -> None:
    """With leads, each sample's integral is ``ω dt + τ Δω`` (the lag-free rate ``ω + τ ω̇``
    integrated): the integrals equal those of the explicitly compensated rate, streamed in
    chunks of every kind with the predecessor carried across calls; the block means are
    shifted by ``τ (y_last − y_before) / T`` and the gyro's spread is left alone (leads of 0:
    the test above)."""
    from estimator._kernels import block_rotated_means, stream_blocks

    k, lead_g, lead_a = 25, 1.6e-3, 1.1e-4
    lever = np.array([0.1, 0.12, 0.09])
    rng = np.random.default_rng(11)
    n = 400
    tt = 3.0 + np.cumsum(rng.uniform(1.5e-4, 2.5e-4, n))
    g = np.cumsum(rng.normal(0.0, 0.05, (n, 3)), axis=0)
    a = rng.normal(0.0, 9.8, (n, cols))
    t_prev = tt[0] - 2e-4
    dt = np.diff(tt, prepend=t_prev)
    # the rate whose rectangle integral is y dt + τ Δy (the first sample has no predecessor)
    g_comp = g + lead_g * np.diff(g, axis=0, prepend=g[:1]) / dt[:, None]

    def stream(gyro: np.ndarray, lg: float, la: float) -> list[tuple[int, tuple[object, ...]]]:
        pend = (np.empty((k, 3)), np.empty((k, 3)), np.empty((k, 3)), np.empty(k))
        prior = np.full((3, 3), np.nan)
        n_pend, start, out = 0, 0, []
        for size in (7, 18, 60, 25, 1, 49, 50, 13, 100, 77):
            stop = start + size
            got = stream_blocks(tt[start:stop], gyro[start:stop], a[start:stop],
                                tt[start - 1] if start else t_prev, lever, k, *pend, n_pend,
                                prior, lg, la)
            out.append((start - n_pend, got))
            n_pend = got[-2]
            start = stop
        return out

    lagged, plain, compensated = stream(g, lead_g, lead_a), stream(g, 0.0, 0.0), \
        stream(g_comp, 0.0, 0.0)
    f = 0.5 * (a[:, 0::2] + a[:, 1::2]) if cols == 6 else a
    s = (a[:, 1::2] - a[:, 0::2]) / (2.0 * lever) if cols == 6 else None
    for (first, got), (_, ref), (_, comp) in zip(lagged, plain, compensated, strict=True):
        fields = dict(zip(_BLOCK_FIELDS, got[:-2], strict=True))
        ref_f = dict(zip(_BLOCK_FIELDS, ref[:-2], strict=True))
        comp_f = dict(zip(_BLOCK_FIELDS, comp[:-2], strict=True))
        for name in ("S", "C", "A", "B"):
            np.testing.assert_allclose(fields[name], comp_f[name], rtol=0, atol=1e-12,
                                       err_msg=name)
        np.testing.assert_array_equal(fields["gyro"], ref_f["gyro"])  # outputs use y itself
        np.testing.assert_allclose(fields["gyro_std"], ref_f["gyro_std"], rtol=1e-9)
        count = fields["count"]
        rotated = block_rotated_means(fields["S"], fields["C"], fields["f"], count, k // 2 - 1)
        for b in range(len(count)):
            i0 = first + b * k
            i1 = i0 + int(count[b]) - 1
            before = max(i0 - 1, 0)
            span = tt[i1] - (tt[i0 - 1] if i0 else t_prev)
            np.testing.assert_allclose(
                fields["gyro_mean"][b], g[i0:i1 + 1].mean(axis=0)
                + lead_g * (g[i1] - g[before]) / span, rtol=0, atol=1e-12)
            np.testing.assert_allclose(
                fields["f_mean"][b], f[i0:i1 + 1].mean(axis=0)
                + lead_a * (f[i1] - f[before]) / span, rtol=0, atol=1e-12)
            # the rotated mean takes the same shift
            np.testing.assert_allclose(
                got[-1][b], rotated[b] + lead_a * (f[i1] - f[before]) / span, rtol=0,
                atol=1e-12)
            if s is not None:
                np.testing.assert_allclose(
                    fields["pair_mean"][b], s[i0:i1 + 1].mean(axis=0)
                    + lead_a * (s[i1] - s[before]) / span, rtol=0, atol=1e-9)


def test_block_rotated_means_equal_the_quaternion_module() -> None:
    """The mean specific force in the mid sample's axes, against quaternion-module rotations;
    the last block only partly filled."""
    from estimator._kernels import block_rotated_means

    g3, d2 = _blocks(7)
    nb, k = d2.shape
    rng = np.random.default_rng(8)
    f3 = rng.normal(0.0, 5.0, (nb, k, 3))
    count = np.full(nb, k, dtype=np.int64)
    count[-1] = 9
    S, tau, C, A, B = _numpy_integrals(g3, d2)
    got = block_rotated_means(S, C, f3, count, k // 2 - 1)
    for b in range(nb):
        n = int(count[b])
        q = quat.exp_map(S[b, :n] + C[b, :n])
        mean = quat.rotate(q, f3[b, :n]).mean(axis=0)
        mid = quat.exp_map((S[b] + C[b])[min(k // 2 - 1, n - 1)])
        np.testing.assert_allclose(got[b], quat.rotate(quat.conjugate(mid), mean), atol=1e-12)


def test_rotated_block_mean_keeps_the_vertical_in_a_fast_turn() -> None:
    """A 4 rad/s turn about an axis 45° from the vertical, 50 ms blocks: the plain block mean
    turned by the mid attitude tilts the vertical by (ω T)² sin 2ψ / 48 ≈ 0.05° (ψ = 45° the
    axis from the vertical); the mean with the
    block's own rotation undone keeps it to the coning rounding."""
    from estimator._kernels import block_rotated_means

    k, dt, rate = 250, 2e-4, 4.0
    axis = np.array([np.sqrt(0.5), 0.0, np.sqrt(0.5)])
    t = np.arange(k) * dt
    q = quat.exp_map(np.outer(t, axis * rate))  # platform -> reference, from the block start
    gravity = np.array([0.0, 0.0, 9.80665])
    f = quat.rotate(quat.conjugate(q), np.broadcast_to(gravity, (k, 3)))  # reads +g up
    g3 = np.broadcast_to(axis * rate, (1, k, 3)).copy()
    d2 = np.full((1, k), dt)
    d2[0, 0] = 0.0  # the block starts at the first sample
    S, tau, C, A, B = _numpy_integrals(g3, d2)
    mid = k // 2 - 1
    rotated = block_rotated_means(S, C, f[None], np.array([k]), mid)[0]
    up_rotated = quat.rotate(q[mid], rotated)
    up_plain = quat.rotate(q[mid], f.mean(axis=0))

    def tilt_deg(v: np.ndarray) -> float:
        return float(np.degrees(np.arctan2(np.hypot(v[0], v[1]), v[2])))

    assert tilt_deg(up_rotated) < 1e-6
    assert tilt_deg(up_plain) > 0.04
