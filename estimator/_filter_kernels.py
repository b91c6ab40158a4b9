"""Jitted Kalman algebra of the ``stabplat`` filter step: the covariance predict and the
Joseph/Schmidt update.

At 20 Hz with 54 states the filter step's numpy formulation spent most of its time in the
per-call overhead of dozens of small array operations (building ``Φ``'s rows, the products of
``P`` with thin matrices, a LAPACK solve of a k × k system). These two kernels do the same
algebra in one call each, as plain loops over the entries that are not structural zeros:

- :func:`predict_covariance_jit`: ``Φ P Φᵀ + Q`` for the ``Φ`` of
  :func:`estimator.filters.process.drift_dynamics` (its rows 0:3 built here with the same
  formulas as :func:`~estimator.filters.process.transition_rows`) and the diagonal ``Q`` of
  :func:`~estimator.filters.process.process_noise_diagonal`;
- :func:`schmidt_update_jit`: :func:`estimator.filters.kalman.schmidt_update` (Joseph form,
  expanded, consider rows of the gain zero), the gain from a Cholesky factor of ``S``.

They equal the numpy formulations to rounding (the sums are taken in another order;
tests/estimator/test_estimator_filters.py compares them side by side), keep no state and
return new arrays.
"""
from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit
from numpy.typing import NDArray

__all__ = ["predict_covariance_jit", "schmidt_update_jit"]

FloatArray = NDArray[np.float64]
# as estimator._kernels: cached, and no C-callable wrapper (nothing calls these from C; it
# would be compiled with every kernel on a first start)
_JIT: dict[str, Any] = {"cache": True, "no_cfunc_wrapper": True}

# Φ's rows 0:3 reach columns 0:30 (φ, b, m, a, vec(δM), vec(G)); see process.transition_rows
_TOP_COLS = 30


@njit(**_JIT)
def predict_covariance_jit(
    p: FloatArray,
    r: FloatArray,
    earth: FloatArray,
    dt: float,
    rate: FloatArray,
    force: FloatArray,
    gm_tau: float,
    q_diag: FloatArray,
) -> FloatArray:
    """``Φ P Φᵀ + Q`` ``(n, n)``: ``r (3, 3)`` platform → ENU at mid-block, ``earth (3,)``
    rad/s ENU, ``dt`` s, ``rate (3,)`` and ``force (3,)`` the block's corrected mean rate and
    the specific force the G states multiply, ``gm_tau`` s the Gauss-Markov time constant,
    ``q_diag (n,)`` the diagonal of Q."""
    n = p.shape[0]
    w = _TOP_COLS
    top = np.zeros((3, w))
    # F Δt of the φ rows: −[ω_ie×] Δt, −R Δt (b and m), −R kron(I, ωᵀ) Δt, −R kron(I, fᵀ) Δt
    ex, ey, ez = earth[0], earth[1], earth[2]
    top[0, 1] = -ez * -dt
    top[0, 2] = ey * -dt
    top[1, 0] = ez * -dt
    top[1, 2] = -ex * -dt
    top[2, 0] = -ey * -dt
    top[2, 1] = ex * -dt
    for i in range(3):
        for j in range(3):
            rij = r[i, j]
            top[i, 3 + j] = rij * -dt
            top[i, 6 + j] = rij * -dt
            for k in range(3):
                top[i, 12 + 3 * j + k] = rij * (rate[k] * -dt)
                top[i, 21 + 3 * j + k] = rij * (force[k] * -dt)
    gm = (-1.0 / gm_tau) * dt
    # ½ (F Δt)² of the φ rows: their φ columns times their rows, and the m columns times
    # the m diagonal
    sq = np.zeros((3, w))
    for i in range(3):
        for c in range(w):
            sq[i, c] = top[i, 0] * top[0, c] + top[i, 1] * top[1, c] + top[i, 2] * top[2, c]
        for c in range(6, 9):
            sq[i, c] += top[i, c] * gm
    for i in range(3):
        for c in range(w):
            top[i, c] += 0.5 * sq[i, c]
    d = (1.0 + gm) + 0.5 * (gm * gm)
    # M = Φ P: rows 0:3 gain top · P[0:w], rows 6:9 scale by d, the rest are P's
    m = p.copy()
    for i in range(3):
        for e in range(w):
            t = top[i, e]
            if t != 0.0:
                for c in range(n):
                    m[i, c] += t * p[e, c]
    for i in range(6, 9):
        for c in range(n):
            m[i, c] *= d
    # M Φᵀ: columns 0:3 gain M[:, 0:w] · topᵀ (from M before the scaling of columns 6:9)
    for row in range(n):
        s0 = 0.0
        s1 = 0.0
        s2 = 0.0
        for e in range(w):
            v = m[row, e]
            s0 += v * top[0, e]
            s1 += v * top[1, e]
            s2 += v * top[2, e]
        m[row, 0] += s0
        m[row, 1] += s1
        m[row, 2] += s2
        for c in range(6, 9):
            m[row, c] *= d
    for i in range(n):
        m[i, i] += q_diag[i]
    return m


@njit(**_JIT)
def schmidt_update_jit(
    x: FloatArray,
    p: FloatArray,
    z: FloatArray,
    h: FloatArray,
    r_diag: FloatArray,
    consider: NDArray[np.bool_],
) -> tuple[FloatArray, FloatArray]:
    """:func:`estimator.filters.kalman.schmidt_update` with a diagonal ``R`` (``r_diag
    (k,)``): ``(x (n,), P (n, n))``, ``P`` symmetric. ``H P`` is summed over the non-zero
    entries of ``H``; the gain ``Kᵀ = S⁻¹ H P`` from the Cholesky factor of ``S``."""
    n = p.shape[0]
    k = h.shape[0]
    hp = np.zeros((k, n))  # H P = (P Hᵀ)ᵀ, P symmetric
    for a in range(k):
        for e in range(n):
            v = h[a, e]
            if v != 0.0:
                for c in range(n):
                    hp[a, c] += v * p[e, c]
    s = np.empty((k, k))
    for a in range(k):
        for b in range(k):
            acc = 0.0
            for e in range(n):
                acc += hp[a, e] * h[b, e]
            s[a, b] = acc
    for a in range(k):  # symmetric to rounding: use its mean, plus R
        for b in range(a + 1, k):
            v = 0.5 * (s[a, b] + s[b, a])
            s[a, b] = v
            s[b, a] = v
        s[a, a] += r_diag[a]
    # S = L Lᵀ
    low = np.zeros((k, k))
    for a in range(k):
        for b in range(a + 1):
            acc = s[a, b]
            for c in range(b):
                acc -= low[a, c] * low[b, c]
            if a == b:
                if acc <= 0.0:
                    raise ValueError("innovation covariance is not positive definite")
                low[a, a] = np.sqrt(acc)
            else:
                low[a, b] = acc / low[b, b]
    # Kᵀ = S⁻¹ H P: forward then back substitution, all n columns at once
    kt = hp.copy()
    for a in range(k):
        for c in range(a):
            f = low[a, c]
            for col in range(n):
                kt[a, col] -= f * kt[c, col]
        inv = 1.0 / low[a, a]
        for col in range(n):
            kt[a, col] *= inv
    for a in range(k - 1, -1, -1):
        for c in range(a + 1, k):
            f = low[c, a]
            for col in range(n):
                kt[a, col] -= f * kt[c, col]
        inv = 1.0 / low[a, a]
        for col in range(n):
            kt[a, col] *= inv
    for col in range(n):
        if consider[col]:
            for a in range(k):
                kt[a, col] = 0.0
    # x + K (z − H x)
    innov = np.empty(k)
    for a in range(k):
        acc = z[a]
        for e in range(n):
            acc -= h[a, e] * x[e]
        innov[a] = acc
    x_new = x.copy()
    for a in range(k):
        for col in range(n):
            x_new[col] += kt[a, col] * innov[a]
    # P − K (H P) − (H P)ᵀ Kᵀ + K S Kᵀ, then its symmetric part
    kst = np.zeros((k, n))  # (K S)ᵀ = S Kᵀ
    for a in range(k):
        for b in range(k):
            v = s[a, b]
            for col in range(n):
                kst[a, col] += v * kt[b, col]
    out = p.copy()
    for i in range(n):
        for a in range(k):
            c1 = kt[a, i]
            c2 = hp[a, i]
            c3 = kst[a, i]
            for j in range(n):
                out[i, j] += c3 * kt[a, j] - c1 * hp[a, j] - c2 * kt[a, j]
    for i in range(n):
        for j in range(i + 1, n):
            v = 0.5 * (out[i, j] + out[j, i])
            out[i, j] = v
            out[j, i] = v
    return x_new, out
