"""The streaming estimator engine shared by every method: blocks, integration, outputs.

Samples arrive in chunks of any size. They are grouped into *filter blocks* of ``K`` samples
(``K = round(rate_hz / filter_rate_hz)``, counted from the first sample ever seen), so that the
result never depends on how the input was chunked: the streaming and the offline API run this
same code (tests check that they agree). Inside a block the attitude is integrated at the full
sample rate with the coning-compensated rotation vector of :mod:`estimator.integration`; the
drift estimate only changes at block ends, which makes the block's integrals *linear* in the
drift and lets the whole chunk be integrated in one pass (the jitted loops of
:mod:`estimator._kernels`) while the filter steps once per block. The samples of the last,
incomplete block are kept as pending (as the block arrays hold them) and re-run with the next
chunk; each call outputs the rows of its own samples. A method (``gyro``, ``paper``,
``stabplat``) supplies only ``_step``: what happens at the end of a block.

Conventions: :mod:`estimator.quaternion`. Sample ``k``'s gyro rate is held over
``(t_{k−1}, t_k]`` and the attitude reported at ``t_k`` includes it. This module must never
read files or know about any transport.
"""
from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import quaternion as quat
from ._kernels import (
    ACC_NOT_FINITE,
    GYRO_NOT_FINITE,
    SAMPLES_OK,
    T_NOT_AFTER_LAST,
    T_NOT_FINITE,
    T_NOT_INCREASING,
    block_attitudes,
    check_samples,
    estimate_rows,
    stream_blocks,
)
from .errors import InputError
from .integration import earth_rate_enu
from .tilt import tilt_quaternion

__all__ = ["Estimate", "Estimator", "Blocks", "GRAVITY_M_S2", "euler_sigma"]

FloatArray = NDArray[np.float64]

GRAVITY_M_S2 = 9.80665
_NO_GSENS = np.zeros((3, 3))


@dataclass(frozen=True, slots=True)
class Estimate:
    """Estimator output, one row per input sample.

    ``t (M,)`` s; ``q (M, 4)`` platform → ENU, scalar first; ``euler_deg (M, 3)`` roll, pitch,
    azimuth (gimbal order); ``sigma_deg (M, 3)`` their 1-σ; ``rate (M, 3)`` rad/s, gyro rate
    minus the drift estimate (inertial, platform frame); ``drift (M, 3)`` rad/s, the gyro drift
    estimate (platform frame); ``tilt_sigma_deg (M,)`` the 1-σ of the tilt error (the angle
    between the true and the estimated vertical, blind to azimuth): the RMS it should have,
    ``√(σ_E² + σ_N²)`` of the horizontal attitude error.
    """

    t: FloatArray
    q: FloatArray
    euler_deg: FloatArray
    sigma_deg: FloatArray
    rate: FloatArray
    drift: FloatArray
    tilt_sigma_deg: FloatArray

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @classmethod
    def empty(cls) -> Estimate:
        z3 = np.zeros((0, 3))
        return cls(np.zeros(0), np.zeros((0, 4)), z3, z3.copy(), z3.copy(), z3.copy(), np.zeros(0))

    @classmethod
    def concatenate(cls, parts: list[Estimate]) -> Estimate:
        """Rows of ``parts`` one after the other."""
        parts = [p for p in parts if len(p)]
        if not parts:
            return cls.empty()
        return cls(*(np.concatenate([getattr(p, f) for p in parts]) for f in cls.__slots__))

    def row(self, index: int) -> Estimate:
        """A one-row Estimate (``index`` may be negative)."""
        i = index % len(self)
        return Estimate(*(getattr(self, f)[i : i + 1] for f in self.__slots__))


def euler_sigma(q: ArrayLike, cov_phi: ArrayLike) -> FloatArray:
    """1-σ of (roll, pitch, azimuth) ``(3,)`` rad from the reference-frame attitude-error cov.

    A small error ``φ`` (ENU, ``R_true = (I + [φ×]) R``) maps to gimbal-angle errors through the
    gimbal axes: ``φ = [e_x, Rx(roll) e_y, Rx(roll) Ry(pitch) e_z] · δ(roll, pitch, azimuth)``.
    """
    r = quat.to_matrix1(np.asarray(q, dtype=np.float64))
    sp = min(max(float(r[0, 2]), -1.0), 1.0)
    cp = math.sqrt(1.0 - sp * sp)
    roll = math.atan2(-r[1, 2], r[2, 2])
    cr, sr = math.cos(roll), math.sin(roll)
    if abs(cp) > 1e-6:
        # the inverse of [[1, 0, sp], [0, cr, −sr cp], [0, sr, cr cp]] in closed form
        minv = np.array([[1.0, sp * sr / cp, -sp * cr / cp], [0.0, cr, sr],
                         [0.0, -sr / cp, cr / cp]])
    else:  # gimbal lock: roll and azimuth are one axis
        minv = np.linalg.pinv(np.array([[1.0, 0.0, sp], [0.0, cr, -sr * cp], [0.0, sr, cr * cp]]))
    var = ((minv @ np.asarray(cov_phi, dtype=np.float64)) * minv).sum(axis=1)  # diag(M⁻¹ C M⁻ᵀ)
    return np.sqrt(np.maximum(var, 0.0))


@dataclass
class Blocks:
    """Per-block views and summaries of one processing pass, ``nb`` blocks of ``K`` samples.

    Per sample ``(nb, K, ·)``: ``gyro`` rad/s, ``f`` centre specific force m/s², ``dt`` s,
    ``valid`` (False on padding), ``F`` (m/s, ``Σ f Δt`` from the block start, for a
    g-sensitivity), and the integrals ``S, tau, C, A, B`` that give the
    coning-compensated rotation vector for any constant drift ``β``:
    ``α'_k = S_k − β τ_k + C_k − ½ (A_k × β + β × B_k)``.
    Per block ``(nb, ·)``: ``f_mean``, ``f_std`` (m/s², RMS deviation inside the block),
    ``gyro_mean``, ``gyro_sq_mean`` (rad²/s²), ``gyro_std``, ``pair_mean`` (pair terms
    ``s_i`` rad²/s², NaN for a triad), ``count`` (valid samples), ``duration`` (s), ``f_mid``
    (the mean specific force in the axes of the mid sample, the block's own rotation undone:
    the gravity measurement's).
    """

    gyro: FloatArray
    f: FloatArray
    dt: FloatArray
    valid: NDArray[np.bool_]
    F: FloatArray
    S: FloatArray
    tau: FloatArray
    C: FloatArray
    A: FloatArray
    B: FloatArray
    f_mean: FloatArray
    f_std: FloatArray
    gyro_mean: FloatArray
    gyro_sq_mean: FloatArray
    gyro_std: FloatArray
    pair_mean: FloatArray
    count: NDArray[np.intp]
    duration: FloatArray
    f_mid: FloatArray

    def alpha(self, b: int, k: int, beta: FloatArray) -> FloatArray:
        """Rotation vector ``(3,)`` rad from block ``b``'s start to its sample ``k``, drift β."""
        return (
            self.S[b, k]
            - beta * self.tau[b, k]
            + self.C[b, k]
            - 0.5 * (quat.cross1(self.A[b, k], beta) + quat.cross1(beta, self.B[b, k]))
        )


class Estimator(ABC):
    """Streaming attitude and drift estimator (the base of every method).

    ``update(t (N,), gyro (N, 3) rad/s, acc (N, 6) or (N, 3) m/s²) -> Estimate`` with one row per
    input sample. Six-accelerometer columns are ``xp, xn, yp, yn, zp, zn``; a triad is the centre
    specific force. ``state`` is ``"idle"`` before any sample, ``"aligning"`` during the first
    ``align_s`` seconds, then ``"running"`` (or ``"diverged"`` if the filter lost itself).
    """

    method: ClassVar[str] = "base"
    DEFAULT_FILTER_RATE_HZ: ClassVar[float] = 50.0

    def __init__(
        self,
        *,
        rate_hz: float,
        lever_arm_m: tuple[float, float, float] | None = None,
        latitude_deg: float = 0.0,
        filter_rate_hz: float | None = None,
        align_s: float = 1.0,
        initial_azimuth_deg: float = 0.0,
        initial_azimuth_sigma_deg: float = 1.0,
        gravity_m_s2: float = GRAVITY_M_S2,
        earth_rate: bool = True,
        **params: Any,
    ) -> None:
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise InputError(f"rate_hz must be a positive number, got {rate_hz!r}")
        if lever_arm_m is None:
            from protocol.calibration import DEFAULT_LEVER_ARM_M

            lever_arm_m = DEFAULT_LEVER_ARM_M
        lever = np.asarray(lever_arm_m, dtype=np.float64)
        if lever.shape != (3,) or not np.all(lever > 0):
            raise InputError(f"lever_arm_m must be three positive lengths, got {lever_arm_m!r}")
        self.rate_hz = float(rate_hz)
        self.lever_arm_m = lever
        self.latitude_deg = float(latitude_deg)
        self.filter_rate_hz = float(filter_rate_hz or self.DEFAULT_FILTER_RATE_HZ)
        self.block = max(1, int(round(self.rate_hz / self.filter_rate_hz)))
        self.align_s = float(align_s)
        self.initial_azimuth = math.radians(initial_azimuth_deg)
        self.initial_azimuth_sigma = math.radians(initial_azimuth_sigma_deg)
        self.gravity = float(gravity_m_s2)
        # contiguous float64 (3,): handed to the jitted output loop as it is
        self.earth_rate_ref = np.ascontiguousarray(
            earth_rate_enu(latitude_deg) if earth_rate else np.zeros(3), dtype=np.float64)
        # time constants (s) of the sensors' output filters that the blocks undo (0: none,
        # the baselines' integration as the paper has it); a method may set them
        self._lead_gyro = 0.0
        self._lead_acc = 0.0
        self._configure(**params)
        self.reset()

    # --- hooks for the methods ------------------------------------------------------------
    def _configure(self, **params: Any) -> None:
        """Take method parameters; unknown names are an error."""
        if params:
            raise InputError(f"{self.method}: unknown parameter(s) {sorted(params)}")

    def _start(self, blocks: Blocks, b: int) -> None:
        """First block: set ``self._q`` (attitude before the block) from its specific force."""
        self._q = tilt_quaternion(blocks.f_mean[b], self.initial_azimuth)

    @abstractmethod
    def _step(self, blocks: Blocks, b: int, q_mid: FloatArray, q_end: FloatArray) -> None:
        """End of block ``b``: set ``self._q`` (start of the next block), ``self._drift``
        (rad/s, for the next block), ``self._sigma`` (roll, pitch, azimuth 1-σ, rad) and
        ``self._tilt_sigma`` (rad)."""

    # --- public API ------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget every sample: back to ``"idle"``."""
        self._q = quat.IDENTITY.copy()
        self._drift = np.zeros(3)
        self._gain = np.eye(3)  # A: true rate ≈ A (gyro − drift), scale and misalignment
        self._sigma = np.full(3, math.pi)
        self._tilt_sigma = math.pi  # rad, 1-σ of the tilt error (Estimate.tilt_sigma_deg)
        self._t_last: float | None = None
        self._t0: float | None = None
        # the samples of the incomplete last block as the block arrays hold them (gyro, centre
        # specific force, pair terms, dt): re-run with the next chunk (_kernels.stream_blocks)
        k = self.block
        self._pending = (np.empty((k, 3)), np.empty((k, 3)), np.empty((k, 3)), np.empty(k))
        self._n_pending = 0
        # gyro, specific force, pair terms of the sample before the pending ones (lag terms)
        self._before = np.full((3, 3), np.nan)
        self._acc_cols: int | None = None
        self._last_output = Estimate.empty()  # latest: its last row, made when asked for
        self._diverged = False
        self._blocks_done = 0
        self._started = False
        self._reset_filter()

    def _drift_parts(self) -> tuple[FloatArray, FloatArray]:
        """``(β (3,) rad/s, G (3, 3) rad/s per m/s²)``: the drift removed from the next
        block's gyros is ``β + G f`` sample by sample (f the centre specific force). By default
        the estimate left by the previous block and no g-sensitivity."""
        return self._drift, _NO_GSENS

    def _reset_filter(self) -> None:  # noqa: B027 - optional hook, empty by default
        """Method state back to its initial values."""

    @property
    def state(self) -> str:
        if self._diverged:
            return "diverged"
        if self._t_last is None or self._t0 is None:
            return "idle"
        if self._t_last - self._t0 < self.align_s:
            return "aligning"
        return "running"

    @property
    def latest(self) -> Estimate:
        """The last output row (empty before the first sample)."""
        out = self._last_output
        return out.row(-1) if len(out) else out

    @property
    def drift(self) -> FloatArray:
        """Current gyro drift estimate ``(3,)`` rad/s, platform frame."""
        return self._drift.copy()

    @property
    def drift_sigma(self) -> FloatArray:
        """1-σ ``(3,)`` rad/s of :attr:`drift` (the prior for methods that do not estimate it)."""
        return np.full(3, float("nan"))

    @property
    def gyro_scale_misalignment(self) -> FloatArray:
        """Gyro scale and misalignment error δM ``(3, 3)`` (NaN for methods that do not
        estimate it: the gateway then sends the board no GYRO_CALIBRATION)."""
        return np.full((3, 3), float("nan"))

    @property
    def gyro_scale_sigma(self) -> FloatArray:
        """1-σ ``(3, 3)`` of :attr:`gyro_scale_misalignment` (NaN where not estimated)."""
        return np.full((3, 3), float("nan"))

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(method={self.method!r}, rate_hz={self.rate_hz:g}, "
            f"block={self.block}, state={self.state!r}, blocks={self._blocks_done})"
        )

    def update(self, t: ArrayLike, gyro: ArrayLike, acc: ArrayLike) -> Estimate:
        """Feed samples; returns one Estimate row per sample, in order.

        ``t (N,)`` s strictly increasing (also across calls); ``gyro (N, 3)`` rad/s platform
        frame; ``acc (N, 6)`` m/s² six accelerometers ``xp..zn`` or ``(N, 3)`` centre triad.
        Raises :class:`InputError` naming the first bad sample.
        """
        tt, g, a = self._validate(t, gyro, acc)
        if len(tt) == 0:
            return Estimate.empty()
        t_prev = self._t_last if self._t_last is not None else tt[0] - 1.0 / self.rate_hz
        if self._t0 is None:
            self._t0 = float(tt[0])
        self._t_last = float(tt[-1])
        self._last_output = self._process(tt, g, a, float(t_prev))
        return self._last_output

    # --- the engine ------------------------------------------------------------------------
    def _validate(
        self, t: ArrayLike, gyro: ArrayLike, acc: ArrayLike
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        # contiguous float64 (a copy only if not already): the jitted passes see one layout
        tt = np.asarray(t, dtype=np.float64, order="C").reshape(-1)
        g = np.asarray(gyro, dtype=np.float64, order="C")
        a = np.asarray(acc, dtype=np.float64, order="C")
        n = len(tt)
        if g.ndim != 2 or g.shape != (n, 3):
            raise InputError(f"gyro must have shape ({n}, 3), got {g.shape}")
        if a.ndim != 2 or a.shape[0] != n or a.shape[1] not in (3, 6):
            raise InputError(f"acc must have shape ({n}, 6) or ({n}, 3), got {a.shape}")
        if self._acc_cols is not None and a.shape[1] != self._acc_cols:
            raise InputError(f"acc changed from {self._acc_cols} to {a.shape[1]} columns")
        # one jitted pass over the samples (the usual case: all good); the message names the
        # first bad sample
        if n:
            t_last = math.nan if self._t_last is None else self._t_last
            verdict, i = check_samples(tt, g, a, t_last)
            if verdict != SAMPLES_OK:
                raise InputError(self._sample_error(verdict, i, tt))
            self._acc_cols = a.shape[1]
        return tt, g, a

    def _sample_error(self, verdict: int, i: int, tt: FloatArray) -> str:
        """The message for :func:`check_samples`' ``verdict`` on sample ``i``."""
        if verdict == T_NOT_AFTER_LAST:
            return f"sample 0: time {float(tt[0])!r} does not follow {self._t_last!r}"
        if verdict == T_NOT_INCREASING:
            return f"sample {i}: time {float(tt[i])!r} is not after {float(tt[i - 1])!r}"
        name = {T_NOT_FINITE: "t", GYRO_NOT_FINITE: "gyro", ACC_NOT_FINITE: "acc"}[verdict]
        return f"sample {i}: {name} is not finite"

    def _blocks(self, tt: FloatArray, g: FloatArray, a: FloatArray, t_prev: float) -> Blocks:
        """The pending samples and the new ``tt``, ``g``, ``a`` (``t_prev``: the time before
        ``tt[0]``) in blocks, with their integrals and means (one jitted pass,
        :func:`estimator._kernels.stream_blocks`); keeps the incomplete last block pending."""
        pg, pf, ps, pd = self._pending
        (g3, f3, d2, v2, S, tau, C, A, B, F, f_mean, f_std, gyro_mean, gyro_sq_mean, gyro_std,
         pair_mean, count, self._n_pending, f_mid) = stream_blocks(
            tt, g, a, t_prev, self.lever_arm_m, self.block, pg, pf, ps, pd, self._n_pending,
            self._before, self._lead_gyro, self._lead_acc)
        return Blocks(
            gyro=g3, f=f3, dt=d2, valid=v2, F=F, S=S, tau=tau, C=C, A=A, B=B,
            f_mean=f_mean, f_std=f_std, gyro_mean=gyro_mean, gyro_sq_mean=gyro_sq_mean,
            gyro_std=gyro_std, pair_mean=pair_mean, count=count, duration=tau[:, -1],
            f_mid=f_mid,
        )

    def _process(self, tt: FloatArray, g: FloatArray, a: FloatArray, t_prev: float) -> Estimate:
        """Estimate rows for the new samples ``tt``, ``g``, ``a`` (after the pending ones)."""
        first = self._n_pending  # the pending samples lead the first block
        n = first + len(tt)
        k = self.block
        blocks = self._blocks(tt, g, a, t_prev)
        nb = len(blocks.count)
        q_start = np.empty((nb, 4))
        beta = np.empty((nb, 3))
        gain = np.empty((nb, 3, 3))
        gsens = np.empty((nb, 3, 3))
        sigma = np.empty((nb, 3))
        tilt_sigma = np.empty(nb)
        earth = self.earth_rate_ref
        for b in range(nb):
            full = blocks.count[b] == k
            if not self._started:
                self._start(blocks, b)
                # a start from an incomplete first block is provisional: redone once it fills
                self._started = bool(full)
            q_start[b] = self._q
            beta[b], gsens[b] = self._drift_parts()
            gain[b] = self._gain
            sigma[b] = self._sigma
            tilt_sigma[b] = self._tilt_sigma
            if not full:
                break  # the last, incomplete block: outputs only, kept as pending
            half = k // 2 - 1 if k > 1 else 0
            # exp(−ω_ie τ) ⊗ q ⊗ exp(A (α' − G F)) at mid-block and at the block's end (eq. 4-5)
            q_mid, q_end = block_attitudes(
                blocks.S, blocks.tau, blocks.C, blocks.A, blocks.B, blocks.F, b, half, k - 1,
                beta[b], gsens[b], self._gain, self._q, earth)
            self._step(blocks, b, q_mid, q_end)
            self._q = self._q / math.sqrt(float(self._q @ self._q))
            self._blocks_done += 1
            if not np.isfinite(self._q).all() or not np.isfinite(self._drift).all():
                self._diverged = True
                self._q = q_end if np.isfinite(q_end).all() else quat.IDENTITY.copy()
                self._drift = np.zeros(3)
                self._gain = np.eye(3)
        # Per-sample outputs of every block (_kernels.estimate_rows): the rotation vector
        # α' = S − β τ + C − ½ (A × β + β × B) − G ∫f dt with the block's drift β and
        # g-sensitivity G (removed sample by sample, first order: its coning cross terms are
        # below 1e-8 rad per block), the scale/misalignment
        # correction A (≈ I) applied to it (exact to first order in A − I: the coning term
        # rotates with it), q = exp(−ω_ie τ) ⊗ q_start ⊗ exp(α'), exp(−ω_ie τ) to first order
        # (ω_ie τ < 1e-5 rad: exact to 1e-11 rad), and the gimbal angles of q.
        # (rows of the new samples only: the pending ones were output by the calls before)
        q, euler_deg, sigma_deg, rate, drift = estimate_rows(
            blocks.S, blocks.tau, blocks.C, blocks.A, blocks.B, blocks.gyro, beta, gain, gsens,
            blocks.F, blocks.f, q_start, sigma, earth, first, n)
        tilt_sigma_deg = np.degrees(np.repeat(tilt_sigma, k)[first:n])
        return Estimate(tt, q, euler_deg, sigma_deg, rate, drift, tilt_sigma_deg)
