"""Jitted loops of the estimator engine: input checks, blocks, block attitudes, outputs.

The gateway feeds the estimator 50 samples at a time and sleeps between calls. At that size
the vectorised numpy of :mod:`estimator.core` spends most of its time in per-call overhead
(dozens of small array operations, each slower still with cold caches), so the per-sample
passes of a call run here instead, as plain loops, one jitted call each:

- :func:`check_samples`: finite values, strictly increasing time continuing after the last
  call; the verdict names the first bad sample in the order the errors are reported;
- :func:`stream_blocks`: the pending samples of the last incomplete block and the new ones
  in padded per-block arrays (dt, the pair average and pair terms of :mod:`estimator.sixacc`
  with the same operations), then :func:`block_integrals` (the running sums ``S, tau, C, A,
  B`` of docs/estimator.md, "Integration", in the same order of operations as the
  ``np.cumsum`` formulation they replace) and :func:`block_summaries` (the per-block means
  the filter's measurements use and ``F = ∫ f dt``); the incomplete last block is left in the
  caller's pending buffers. Bit-identical to the numpy formulation;
- :func:`block_attitudes`: the attitude at mid-block and at the block's end for the filter
  step, with :func:`estimator.quaternion.exp_map1`'s formulas (to 1 ulp: the 3 × 3 products
  are summed left to right);
- :func:`sample_outputs` / :func:`estimate_rows`: each sample's attitude
  ``exp(−ω_ie τ) ⊗ q_start ⊗ exp(α')`` and its gimbal angles, with the same formulas as
  :mod:`estimator.quaternion`; ``estimate_rows`` writes only the rows asked for, the angles
  and σ in degrees as ``np.rad2deg`` gives them (bit-identical).

Conventions: :mod:`estimator.quaternion` (Hamilton, scalar first, platform → ENU; gimbal
order ``R = Rx·Ry·Rz``). Tests compare every kernel with the numpy formulation it replaces
(tests/estimator/test_estimator_kernels.py). The filter's own maths (the Kalman step) stays in
numpy. These functions keep no state: the pending buffers belong to the caller.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit
from numpy.typing import NDArray

__all__ = [
    "check_samples",
    "stream_blocks",
    "block_integrals",
    "block_summaries",
    "block_attitudes",
    "sample_outputs",
    "estimate_rows",
]

FloatArray = NDArray[np.float64]

# Every kernel: cached, and with no C-callable wrapper (nothing here is a first-class function
# value); that wrapper is compiled with each kernel otherwise, a cost of every first start.
_JIT: dict[str, Any] = {"cache": True, "no_cfunc_wrapper": True}


# check_samples' verdicts: what is wrong with the first bad sample
SAMPLES_OK = 0
T_NOT_FINITE = 1
GYRO_NOT_FINITE = 2
ACC_NOT_FINITE = 3
T_NOT_AFTER_LAST = 4
T_NOT_INCREASING = 5


@njit(**_JIT)
def check_samples(
    t: FloatArray, gyro: FloatArray, acc: FloatArray, t_last: float
) -> tuple[int, int]:
    """``(verdict, sample)`` for ``t (n,)``, ``gyro (n, 3)``, ``acc (n, c)``: ``(SAMPLES_OK, 0)``
    or what is wrong and the first sample where it is, in the order the errors are reported:
    a non-finite ``t``, then ``gyro``, then ``acc`` value, then ``t[0] <= t_last`` (``t_last``
    NaN: no earlier sample), then a time not after the one before it."""
    n = t.shape[0]
    for i in range(n):
        if not math.isfinite(t[i]):
            return T_NOT_FINITE, i
    for i in range(n):
        for c in range(gyro.shape[1]):
            if not math.isfinite(gyro[i, c]):
                return GYRO_NOT_FINITE, i
    for i in range(n):
        for c in range(acc.shape[1]):
            if not math.isfinite(acc[i, c]):
                return ACC_NOT_FINITE, i
    if n and t[0] <= t_last:
        return T_NOT_AFTER_LAST, 0
    for i in range(1, n):
        if not t[i] > t[i - 1]:
            return T_NOT_INCREASING, i
    return SAMPLES_OK, 0


@njit(**_JIT)
def block_integrals(
    g3: FloatArray, d2: FloatArray, S: FloatArray, tau: FloatArray, C: FloatArray,
    A: FloatArray, B: FloatArray,
) -> None:
    """Fill the integrals of ``nb`` blocks of ``k`` samples (shapes as ``Blocks``).

    ``θ_j = ω_j dt_j``; ``S`` = Σθ; ``tau`` = Σdt; ``C`` = Σ ½ S_{j−1} × θ_j (coning);
    ``A`` = Σ S_{j−1} dt_j; ``B`` = Σ τ_{j−1} θ_j, each running over the block.
    """
    nb, k = d2.shape
    for b in range(nb):
        s0 = s1 = s2 = 0.0
        c0 = c1 = c2 = 0.0
        a0 = a1 = a2 = 0.0
        b0 = b1 = b2 = 0.0
        t = 0.0
        for j in range(k):
            d = d2[b, j]
            th0, th1, th2 = g3[b, j, 0] * d, g3[b, j, 1] * d, g3[b, j, 2] * d
            # ½ (S_{j−1} × θ_j), as np.cross then the factor
            c0 += 0.5 * (s1 * th2 - s2 * th1)
            c1 += 0.5 * (s2 * th0 - s0 * th2)
            c2 += 0.5 * (s0 * th1 - s1 * th0)
            a0 += s0 * d
            a1 += s1 * d
            a2 += s2 * d
            b0 += t * th0
            b1 += t * th1
            b2 += t * th2
            s0 += th0
            s1 += th1
            s2 += th2
            t += d
            S[b, j, 0], S[b, j, 1], S[b, j, 2] = s0, s1, s2
            C[b, j, 0], C[b, j, 1], C[b, j, 2] = c0, c1, c2
            A[b, j, 0], A[b, j, 1], A[b, j, 2] = a0, a1, a2
            B[b, j, 0], B[b, j, 1], B[b, j, 2] = b0, b1, b2
            tau[b, j] = t


@njit(**_JIT)
def block_summaries(
    g3: FloatArray, f3: FloatArray, d2: FloatArray, s3: FloatArray, count: NDArray[np.int64],
    F: FloatArray, f_mean: FloatArray, f_std: FloatArray, gyro_mean: FloatArray,
    gyro_sq_mean: FloatArray, gyro_std: FloatArray, pair_mean: FloatArray,
) -> None:
    """Per-block means of ``nb`` blocks of ``k`` samples whose first ``count[b]`` are valid
    (the rest zero padding): centre specific force mean and RMS deviation (over samples and
    axes), gyro mean, mean square and RMS deviation (root of the summed axis variances), pair
    terms mean (``s3`` with no rows: a triad, NaN), and ``F`` = running ∫ f dt per sample."""
    nb, k = d2.shape
    has_pairs = s3.shape[0] > 0
    for b in range(nb):
        w = 1.0 / max(count[b], 1)
        fm0 = fm1 = fm2 = 0.0
        gm0 = gm1 = gm2 = 0.0
        gq0 = gq1 = gq2 = 0.0
        pm0 = pm1 = pm2 = 0.0
        i0 = i1 = i2 = 0.0
        for j in range(k):
            wj = w if j < count[b] else 0.0
            f0, f1, f2 = f3[b, j, 0], f3[b, j, 1], f3[b, j, 2]
            g0, g1, g2 = g3[b, j, 0], g3[b, j, 1], g3[b, j, 2]
            fm0 += f0 * wj
            fm1 += f1 * wj
            fm2 += f2 * wj
            gm0 += g0 * wj
            gm1 += g1 * wj
            gm2 += g2 * wj
            gq0 += g0 * g0 * wj
            gq1 += g1 * g1 * wj
            gq2 += g2 * g2 * wj
            if has_pairs:
                pm0 += s3[b, j, 0] * wj
                pm1 += s3[b, j, 1] * wj
                pm2 += s3[b, j, 2] * wj
            d = d2[b, j]
            i0 += f0 * d
            i1 += f1 * d
            i2 += f2 * d
            F[b, j, 0], F[b, j, 1], F[b, j, 2] = i0, i1, i2
        var = 0.0
        for j in range(k):
            wj = w if j < count[b] else 0.0
            var += ((f3[b, j, 0] - fm0) ** 2 + (f3[b, j, 1] - fm1) ** 2
                    + (f3[b, j, 2] - fm2) ** 2) * wj
        f_mean[b, 0], f_mean[b, 1], f_mean[b, 2] = fm0, fm1, fm2
        f_std[b] = math.sqrt(max(var, 0.0))
        gyro_mean[b, 0], gyro_mean[b, 1], gyro_mean[b, 2] = gm0, gm1, gm2
        gyro_sq_mean[b, 0], gyro_sq_mean[b, 1], gyro_sq_mean[b, 2] = gq0, gq1, gq2
        gyro_std[b] = math.sqrt(max(gq0 - gm0 * gm0, 0.0) + max(gq1 - gm1 * gm1, 0.0)
                                + max(gq2 - gm2 * gm2, 0.0))
        if has_pairs:
            pair_mean[b, 0], pair_mean[b, 1], pair_mean[b, 2] = pm0, pm1, pm2
        else:
            pair_mean[b, 0] = pair_mean[b, 1] = pair_mean[b, 2] = np.nan


@njit(**_JIT)
def stream_blocks(
    t: FloatArray, gyro: FloatArray, acc: FloatArray, t_prev: float, lever_arm_m: FloatArray,
    k: int, pend_g: FloatArray, pend_f: FloatArray, pend_s: FloatArray, pend_dt: FloatArray,
    n_pend: int, prior: FloatArray, lead_g: float, lead_a: float,
) -> tuple[
    FloatArray, FloatArray, FloatArray, NDArray[np.bool_], FloatArray, FloatArray, FloatArray,
    FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray,
    FloatArray, FloatArray, NDArray[np.int64], int, FloatArray,
]:
    """The per-block arrays of ``n_pend`` pending samples followed by the new ``t (n,)`` s,
    ``gyro (n, 3)`` rad/s, ``acc (n, 6)`` or ``(n, 3)`` m/s², in blocks of ``k`` samples.

    Returns ``(gyro, f, dt, valid, S, tau, C, A, B, F, f_mean, f_std, gyro_mean, gyro_sq_mean,
    gyro_std, pair_mean, count, n_pend', f_mid)`` in the shapes of ``Blocks``. Per new sample:
    ``dt = min(t − t_before, 0.25)`` with ``t_prev`` before the first; a six-accelerometer row
    gives the centre specific force ``f = ½ (a_p + a_n)`` and the pair terms
    ``s = (a_n − a_p) / (2 L)`` (:func:`estimator.sixacc.pair_average` and
    :func:`~estimator.sixacc.pair_terms`: the same operations, bit-identical); padding is zero.
    The pending samples come in as the block arrays held them (``pend_g``, ``pend_f``,
    ``pend_s (k, 3)``, ``pend_dt (k,)``, the first ``n_pend`` rows); on return those buffers
    hold the samples of the incomplete last block, ``n_pend'`` of them, for the next call. The
    integrals and means are
    :func:`block_integrals` and :func:`block_summaries` of the result.

    Sensor lag (``lead_g``, ``lead_a`` s: the time constants of the gyros' and the
    accelerometers' first-order output filters, 0 for none). A first-order lag ``τ ẏ + y = x``
    is undone by ``x = y + τ ẏ``, whose integral over a sample is ``y dt + τ Δy``: the
    integrals take ``θ_j = ω_j dt_j + lead_g (ω_j − ω_{j−1})``, and the block means of gyro,
    specific force and pair terms are shifted by ``lead (y_last − y_prior) / T`` (``T`` the
    block's duration; the RMS deviations stay those of the samples). No sample is
    differentiated, so the sensor noise is not amplified. ``prior (3, 3)``: the gyro,
    specific force and pair terms of the sample before the first pending one (NaN before
    any sample: the first sample then stands for its own predecessor); updated in place for
    the next call. With both leads 0 the result is bit for bit that without them.

    ``f_mid (nb, 3)``: the block's mean specific force with the block's own rotation undone,
    in the platform axes of its mid sample ``k // 2 − 1`` (the filter step's attitude): each
    sample's ``f`` is turned by the coning-compensated rotation ``exp(S_j + C_j)`` from the
    block start, and the mean back by that of the mid sample. The plain mean rotated by the
    mid attitude tilts the vertical in second order of the turn inside the block,
    ``(ω T)² sin 2ψ / 48`` (ψ the angle of the turn's axis from the vertical): 0.06° RMS over
    the 50 ms blocks of the ``slew`` scenario (docs/estimator.md, "Gravity"). It takes the same
    lag shift as ``f_mean``.
    """
    n_new = t.shape[0]
    n = n_pend + n_new
    nb = (n + k - 1) // k
    six = acc.shape[1] == 6
    g3 = np.zeros((nb, k, 3))
    f3 = np.zeros((nb, k, 3))
    s3 = np.zeros((nb if six else 0, k, 3))
    d2 = np.zeros((nb, k))
    valid = np.zeros((nb, k), dtype=np.bool_)
    for j in range(n_pend):  # fewer than k: all in block 0
        for c in range(3):
            g3[0, j, c] = pend_g[j, c]
            f3[0, j, c] = pend_f[j, c]
            if six:
                s3[0, j, c] = pend_s[j, c]
        d2[0, j] = pend_dt[j]
        valid[0, j] = True
    before = t_prev
    for m in range(n_new):
        i = n_pend + m
        b = i // k
        j = i - b * k
        for c in range(3):
            g3[b, j, c] = gyro[m, c]
            if six:
                ap, an = acc[m, 2 * c], acc[m, 2 * c + 1]
                f3[b, j, c] = 0.5 * (ap + an)  # eq. 2, pair average
                s3[b, j, c] = (an - ap) / (2.0 * lever_arm_m[c])  # eq. 2, pair difference
            else:
                f3[b, j, c] = acc[m, c]
        # jitter is fine, but a gap is not integrated as if the last rate held through it
        d2[b, j] = min(t[m] - before, 0.25)
        before = t[m]
        valid[b, j] = True
    # valid samples come first in each block (padding only at the end of the last)
    count = np.full(nb, k, dtype=np.int64)
    count[nb - 1] = n - (nb - 1) * k
    n_left = n % k
    for j in range(n_left):
        for c in range(3):
            pend_g[j, c] = g3[nb - 1, j, c]
            pend_f[j, c] = f3[nb - 1, j, c]
            if six:
                pend_s[j, c] = s3[nb - 1, j, c]
        pend_dt[j] = d2[nb - 1, j]
    if math.isnan(prior[0, 0]):  # the first sample ever: its own predecessor
        for c in range(3):
            prior[0, c] = g3[0, 0, c]
            prior[1, c] = f3[0, 0, c]
            prior[2, c] = s3[0, 0, c] if six else 0.0
    # prev[b]: the gyro, specific force and pair terms before block b's first sample
    prev = np.empty((nb, 3, 3))
    for c in range(3):
        for r in range(3):
            prev[0, r, c] = prior[r, c]
        for b in range(1, nb):
            prev[b, 0, c] = g3[b - 1, k - 1, c]
            prev[b, 1, c] = f3[b - 1, k - 1, c]
            prev[b, 2, c] = s3[b - 1, k - 1, c] if six else 0.0
    g_int = g3
    if lead_g != 0.0:  # the rate whose sample integral is ω dt + τ Δω
        g_int = g3.copy()
        for b in range(nb):
            for j in range(count[b]):
                if d2[b, j] <= 0.0:  # never from Estimator.update (time strictly increases)
                    continue
                for c in range(3):
                    last = prev[b, 0, c] if j == 0 else g3[b, j - 1, c]
                    g_int[b, j, c] += lead_g * (g3[b, j, c] - last) / d2[b, j]
    S = np.empty((nb, k, 3))
    C = np.empty((nb, k, 3))
    A = np.empty((nb, k, 3))
    B = np.empty((nb, k, 3))
    tau = np.empty((nb, k))
    block_integrals(g_int, d2, S, tau, C, A, B)
    F = np.empty((nb, k, 3))
    f_mean = np.empty((nb, 3))
    gyro_mean = np.empty((nb, 3))
    gyro_sq_mean = np.empty((nb, 3))
    pair_mean = np.empty((nb, 3))
    f_std = np.empty(nb)
    gyro_std = np.empty(nb)
    block_summaries(g3, f3, d2, s3, count, F, f_mean, f_std, gyro_mean, gyro_sq_mean,
                    gyro_std, pair_mean)
    f_mid = block_rotated_means(S, C, f3, count, k // 2 - 1 if k > 1 else 0)
    if lead_g != 0.0 or lead_a != 0.0:
        for b in range(nb):
            last = count[b] - 1
            span = tau[b, last]
            if span <= 0.0:
                continue
            for c in range(3):
                gm = gyro_mean[b, c]
                shifted = gm + lead_g * (g3[b, last, c] - prev[b, 0, c]) / span
                gyro_sq_mean[b, c] += shifted * shifted - gm * gm  # the variance stays
                gyro_mean[b, c] = shifted
                f_shift = lead_a * (f3[b, last, c] - prev[b, 1, c]) / span
                f_mean[b, c] += f_shift
                f_mid[b, c] += f_shift
                if six:
                    pair_mean[b, c] += lead_a * (s3[b, last, c] - prev[b, 2, c]) / span
    # the predecessor of the next call's first pending sample
    p = n - n_left - 1
    if p >= 0:
        for c in range(3):
            prior[0, c] = g3[p // k, p % k, c]
            prior[1, c] = f3[p // k, p % k, c]
            prior[2, c] = s3[p // k, p % k, c] if six else 0.0
    return (g3, f3, d2, valid, S, tau, C, A, B, F, f_mean, f_std, gyro_mean, gyro_sq_mean,
            gyro_std, pair_mean, count, n_left, f_mid)


@njit(**_JIT)
def _rotate1(
    qw: float, qx: float, qy: float, qz: float, vx: float, vy: float, vz: float
) -> tuple[float, float, float]:
    """``q v q*`` of a unit quaternion ``q`` and ``v``: ``v + 2 w (u × v) + 2 u × (u × v)``."""
    cx = qy * vz - qz * vy
    cy = qz * vx - qx * vz
    cz = qx * vy - qy * vx
    return (vx + 2.0 * (qw * cx + qy * cz - qz * cy),
            vy + 2.0 * (qw * cy + qz * cx - qx * cz),
            vz + 2.0 * (qw * cz + qx * cy - qy * cx))


@njit(**_JIT)
def block_rotated_means(
    S: FloatArray, C: FloatArray, f3: FloatArray, count: NDArray[np.int64], mid: int
) -> FloatArray:
    """``(nb, 3)``: per block, the mean of ``exp(α_mid)* exp(α_j) f_j`` over its valid samples,
    ``α_j = S_j + C_j`` the rotation vector from the block start to sample ``j`` (the mid
    sample ``min(mid, count − 1)``): the mean specific force in the mid sample's axes."""
    nb = f3.shape[0]
    out = np.zeros((nb, 3))
    for b in range(nb):
        cnt = count[b]
        if cnt <= 0:
            continue
        m0 = m1 = m2 = 0.0
        for j in range(cnt):
            qw, qx, qy, qz = _exp_map1(S[b, j, 0] + C[b, j, 0], S[b, j, 1] + C[b, j, 1],
                                       S[b, j, 2] + C[b, j, 2])
            r0, r1, r2 = _rotate1(qw, qx, qy, qz, f3[b, j, 0], f3[b, j, 1], f3[b, j, 2])
            m0 += r0
            m1 += r1
            m2 += r2
        h = min(mid, cnt - 1)
        qw, qx, qy, qz = _exp_map1(S[b, h, 0] + C[b, h, 0], S[b, h, 1] + C[b, h, 1],
                                   S[b, h, 2] + C[b, h, 2])
        w = 1.0 / cnt
        out[b, 0], out[b, 1], out[b, 2] = _rotate1(qw, -qx, -qy, -qz, m0 * w, m1 * w, m2 * w)
    return out


@njit(**_JIT)
def _exp_map1(x: float, y: float, z: float) -> tuple[float, float, float, float]:
    """:func:`estimator.quaternion.exp_map1` of ``(x, y, z)`` rad, the same operations."""
    a = math.sqrt(x * x + y * y + z * z)
    if a < 1e-4:
        a2 = a * a
        s, c = 0.5 - a2 / 48.0, 1.0 - a2 / 8.0 + a2 * a2 / 384.0
    else:
        s, c = math.sin(0.5 * a) / a, math.cos(0.5 * a)
    return c, s * x, s * y, s * z


@njit(**_JIT)
def _multiply1(
    pw: float, px: float, py: float, pz: float, qw: float, qx: float, qy: float, qz: float
) -> tuple[float, float, float, float]:
    """:func:`estimator.quaternion.multiply1` ``p ⊗ q``, the same operations."""
    return (pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw)


@njit(**_JIT)
def block_attitudes(
    S: FloatArray, tau: FloatArray, C: FloatArray, A: FloatArray, B: FloatArray, F: FloatArray,
    b: int, j_mid: int, j_end: int, beta: FloatArray, gsens: FloatArray, gain: FloatArray,
    q0: FloatArray, earth: FloatArray,
) -> FloatArray:
    """The attitudes ``(2, 4)`` at samples ``j_mid`` and ``j_end`` of block ``b`` from ``q0``
    ``(4,)`` at its start, for the filter step: ``exp(−ω_ie τ) ⊗ q0 ⊗ exp(A (α' − G F))``,
    normalised, with ``α' = S − β τ + C − ½ (A × β + β × B)`` (``Blocks.alpha``), drift
    ``beta (3,)``, g-sensitivity ``gsens (3, 3)`` and gain ``gain (3, 3)`` always applied.
    Unlike :func:`sample_outputs` the exponentials are exact (:func:`~estimator.quaternion.
    exp_map1`'s formulas and operation order); the 3 × 3 products and the norm are summed
    left to right, where numpy's ``@`` may round differently (1 ulp).
    """
    out = np.empty((2, 4))
    be0, be1, be2 = beta[0], beta[1], beta[2]
    for r in range(2):
        j = j_mid if r == 0 else j_end
        ta = tau[b, j]
        a_0, a_1, a_2 = A[b, j, 0], A[b, j, 1], A[b, j, 2]
        b_0, b_1, b_2 = B[b, j, 0], B[b, j, 1], B[b, j, 2]
        # α' − G F, as Blocks.alpha: cross1(A, β) + cross1(β, B)
        v0 = (S[b, j, 0] - be0 * ta + C[b, j, 0]
              - 0.5 * ((a_1 * be2 - a_2 * be1) + (be1 * b_2 - be2 * b_1)))
        v1 = (S[b, j, 1] - be1 * ta + C[b, j, 1]
              - 0.5 * ((a_2 * be0 - a_0 * be2) + (be2 * b_0 - be0 * b_2)))
        v2 = (S[b, j, 2] - be2 * ta + C[b, j, 2]
              - 0.5 * ((a_0 * be1 - a_1 * be0) + (be0 * b_1 - be1 * b_0)))
        f0, f1, f2 = F[b, j, 0], F[b, j, 1], F[b, j, 2]
        v0 -= gsens[0, 0] * f0 + gsens[0, 1] * f1 + gsens[0, 2] * f2
        v1 -= gsens[1, 0] * f0 + gsens[1, 1] * f1 + gsens[1, 2] * f2
        v2 -= gsens[2, 0] * f0 + gsens[2, 1] * f1 + gsens[2, 2] * f2
        w0 = gain[0, 0] * v0 + gain[0, 1] * v1 + gain[0, 2] * v2
        w1 = gain[1, 0] * v0 + gain[1, 1] * v1 + gain[1, 2] * v2
        w2 = gain[2, 0] * v0 + gain[2, 1] * v1 + gain[2, 2] * v2
        ew, ex, ey, ez = _exp_map1(w0, w1, w2)
        qw, qx, qy, qz = _multiply1(q0[0], q0[1], q0[2], q0[3], ew, ex, ey, ez)
        if earth[0] != 0.0 or earth[1] != 0.0 or earth[2] != 0.0:
            ew, ex, ey, ez = _exp_map1(-earth[0] * ta, -earth[1] * ta, -earth[2] * ta)
            qw, qx, qy, qz = _multiply1(ew, ex, ey, ez, qw, qx, qy, qz)
        norm = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        out[r, 0], out[r, 1], out[r, 2], out[r, 3] = qw / norm, qx / norm, qy / norm, qz / norm
    return out


@njit(**_JIT)
def _gain_is_identity(gain: FloatArray) -> bool:
    """``np.allclose(gain, I)`` (rtol 1e-5, atol 1e-8) over every block."""
    for b in range(gain.shape[0]):
        for i in range(3):
            for j in range(3):
                ref = 1.0 if i == j else 0.0
                if not abs(gain[b, i, j] - ref) <= 1e-8 + 1e-5 * abs(ref):
                    return False
    return True


@njit(**_JIT)
def sample_outputs(
    S: FloatArray, tau: FloatArray, C: FloatArray, A: FloatArray, B: FloatArray,
    gyro: FloatArray, beta: FloatArray, gain: FloatArray, gsens: FloatArray, F: FloatArray,
    f: FloatArray, q_start: FloatArray, earth: FloatArray, n: int, q_out: FloatArray,
    euler_out: FloatArray, rate_out: FloatArray, drift_out: FloatArray,
) -> None:
    """Per-sample attitude ``q_out (n, 4)``, gimbal angles ``euler_out (n, 3)`` rad, corrected
    rate ``rate_out (n, 3)`` rad/s and the drift removed ``drift_out (n, 3)`` rad/s for the
    first ``n`` samples of the blocks.

    ``α' = S − β τ + C − ½ (A × β + β × B) − G F`` with block ``b``'s drift ``β = beta[b]``
    and g-sensitivity ``G = gsens[b]`` (``F`` = ∫ f dt from the block start; all zero: none);
    the gain ``A_b`` (scale and misalignment, ≈ I) acts on ``α'`` unless every block's is within
    ``allclose`` of I; ``q = exp(−ω_ie τ) ⊗ q_start[b] ⊗ exp(α')``, normalised. The drift
    removed from sample ``j`` is ``β + G f_j``; the rate is ``A_b (ω_j − β − G f_j)``.
    """
    _sample_rows(S, tau, C, A, B, gyro, beta, gain, gsens, F, f, q_start, earth, 0, n, 1.0,
                 q_out, euler_out, rate_out, drift_out)


@njit(**_JIT)
def estimate_rows(
    S: FloatArray, tau: FloatArray, C: FloatArray, A: FloatArray, B: FloatArray,
    gyro: FloatArray, beta: FloatArray, gain: FloatArray, gsens: FloatArray, F: FloatArray,
    f: FloatArray, q_start: FloatArray, sigma: FloatArray, earth: FloatArray, first: int,
    n: int,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """The output rows ``first..n−1`` of the blocks: ``(q, euler_deg, sigma_deg, rate, drift)``,
    each ``(n − first, ·)``, as :func:`sample_outputs` gives them but with the gimbal angles in
    degrees, and each sample's 1-σ ``sigma_deg`` (its block's ``sigma (nb, 3)`` rad). Degrees
    are ``rad · (180/π)``, as ``np.rad2deg``: bit-identical. The streaming ``update`` asks only
    for its new samples: the pending ones at the start were output by the calls before it.
    """
    m = n - first
    q = np.empty((m, 4))
    euler = np.empty((m, 3))
    sigma_deg = np.empty((m, 3))
    rate = np.empty((m, 3))
    drift = np.empty((m, 3))
    to_deg = 180.0 / np.pi
    _sample_rows(S, tau, C, A, B, gyro, beta, gain, gsens, F, f, q_start, earth, first, n,
                 to_deg, q, euler, rate, drift)
    k = tau.shape[1]
    for r in range(m):
        b = (first + r) // k
        sigma_deg[r, 0] = sigma[b, 0] * to_deg
        sigma_deg[r, 1] = sigma[b, 1] * to_deg
        sigma_deg[r, 2] = sigma[b, 2] * to_deg
    return q, euler, sigma_deg, rate, drift


@njit(**_JIT)
def _sample_rows(
    S: FloatArray, tau: FloatArray, C: FloatArray, A: FloatArray, B: FloatArray,
    gyro: FloatArray, beta: FloatArray, gain: FloatArray, gsens: FloatArray, F: FloatArray,
    f: FloatArray, q_start: FloatArray, earth: FloatArray, first: int, n: int, angle_scale: float,
    q_out: FloatArray, euler_out: FloatArray, rate_out: FloatArray, drift_out: FloatArray,
) -> None:
    """:func:`sample_outputs` for the samples ``first..n−1`` (written from row 0), the gimbal
    angles multiplied by ``angle_scale`` (1.0: radians, exactly)."""
    nb, k = tau.shape
    use_gain = not _gain_is_identity(gain)
    with_g = False
    for b in range(gsens.shape[0]):
        for i in range(3):
            for j in range(3):
                if gsens[b, i, j] != 0.0:
                    with_g = True
    has_earth = earth[0] != 0.0 or earth[1] != 0.0 or earth[2] != 0.0
    inv2pi = 0.5 / np.pi
    i = 0
    for b in range(nb):
        be0, be1, be2 = beta[b, 0], beta[b, 1], beta[b, 2]
        pw, px, py, pz = q_start[b, 0], q_start[b, 1], q_start[b, 2], q_start[b, 3]
        for j in range(k):
            if i >= n:
                return
            if i < first:  # a pending sample, output by an earlier call
                i += 1
                continue
            o = i - first
            ta = tau[b, j]
            a_0, a_1, a_2 = A[b, j, 0], A[b, j, 1], A[b, j, 2]
            b_0, b_1, b_2 = B[b, j, 0], B[b, j, 1], B[b, j, 2]
            # A × β + β × B
            x0 = (a_1 * be2 - a_2 * be1) + (be1 * b_2 - be2 * b_1)
            x1 = (a_2 * be0 - a_0 * be2) + (be2 * b_0 - be0 * b_2)
            x2 = (a_0 * be1 - a_1 * be0) + (be0 * b_1 - be1 * b_0)
            v0 = S[b, j, 0] - be0 * ta + C[b, j, 0] - 0.5 * x0
            v1 = S[b, j, 1] - be1 * ta + C[b, j, 1] - 0.5 * x1
            v2 = S[b, j, 2] - be2 * ta + C[b, j, 2] - 0.5 * x2
            r0, r1, r2 = be0, be1, be2  # the drift removed from this sample
            if with_g:
                gm = gsens[b]
                v0 -= gm[0, 0] * F[b, j, 0] + gm[0, 1] * F[b, j, 1] + gm[0, 2] * F[b, j, 2]
                v1 -= gm[1, 0] * F[b, j, 0] + gm[1, 1] * F[b, j, 1] + gm[1, 2] * F[b, j, 2]
                v2 -= gm[2, 0] * F[b, j, 0] + gm[2, 1] * F[b, j, 1] + gm[2, 2] * F[b, j, 2]
                r0 += gm[0, 0] * f[b, j, 0] + gm[0, 1] * f[b, j, 1] + gm[0, 2] * f[b, j, 2]
                r1 += gm[1, 0] * f[b, j, 0] + gm[1, 1] * f[b, j, 1] + gm[1, 2] * f[b, j, 2]
                r2 += gm[2, 0] * f[b, j, 0] + gm[2, 1] * f[b, j, 1] + gm[2, 2] * f[b, j, 2]
            drift_out[o, 0], drift_out[o, 1], drift_out[o, 2] = r0, r1, r2
            g0 = gyro[b, j, 0] - r0
            g1 = gyro[b, j, 1] - r1
            g2 = gyro[b, j, 2] - r2
            if use_gain:
                m = gain[b]
                v0, v1, v2 = (m[0, 0] * v0 + m[0, 1] * v1 + m[0, 2] * v2,
                              m[1, 0] * v0 + m[1, 1] * v1 + m[1, 2] * v2,
                              m[2, 0] * v0 + m[2, 1] * v1 + m[2, 2] * v2)
            m = gain[b]
            rate_out[o, 0] = m[0, 0] * g0 + m[0, 1] * g1 + m[0, 2] * g2
            rate_out[o, 1] = m[1, 0] * g0 + m[1, 1] * g1 + m[1, 2] * g2
            rate_out[o, 2] = m[2, 0] * g0 + m[2, 1] * g1 + m[2, 2] * g2
            # exp(α'/2), as quaternion.exp_map: sin(a/2)/a = ½ sinc(a / 2π)
            angle = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
            y = np.pi * (angle * inv2pi if angle != 0.0 else 1.0e-20)
            s = 0.5 * (math.sin(y) / y)
            ew, ex, ey, ez = math.cos(0.5 * angle), s * v0, s * v1, s * v2
            qw, qx, qy, qz = _multiply1(pw, px, py, pz, ew, ex, ey, ez)
            if has_earth:  # exp(−ω_ie τ) to first order (ω_ie τ < 1e-5 rad)
                hx, hy, hz = -0.5 * earth[0] * ta, -0.5 * earth[1] * ta, -0.5 * earth[2] * ta
                qw, qx, qy, qz = _multiply1(1.0, hx, hy, hz, qw, qx, qy, qz)
            norm = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
            qw, qx, qy, qz = qw / norm, qx / norm, qy / norm, qz / norm
            q_out[o, 0], q_out[o, 1], q_out[o, 2], q_out[o, 3] = qw, qx, qy, qz
            # gimbal angles (quaternion.to_euler: R = Rx·Ry·Rz)
            r02 = 2.0 * (qx * qz + qw * qy)
            r12 = 2.0 * (qy * qz - qw * qx)
            r22 = 1.0 - 2.0 * (qx * qx + qy * qy)
            r01 = 2.0 * (qx * qy - qw * qz)
            r00 = 1.0 - 2.0 * (qy * qy + qz * qz)
            euler_out[o, 0] = math.atan2(-r12, r22) * angle_scale
            euler_out[o, 1] = math.asin(min(max(r02, -1.0), 1.0)) * angle_scale
            euler_out[o, 2] = math.atan2(-r01, r00) * angle_scale
            i += 1
