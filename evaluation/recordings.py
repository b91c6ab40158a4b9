"""Scoring on real recordings: every trial folder against its optical ground truth.

A *trial* is a folder holding ``sensors.csv`` (docs/formats.md: ``t, gyro_x..z, acc_x..z`` or
the six accelerometers; ``.csv.gz`` too) and ``truth.csv`` (``t, qw, qx, qy, qz[, movement]``:
the sensor → reference orientation, scalar first, reference z up; NaN where the optical system
lost the markers; ``movement`` 1 on the samples to score). A ``meta.json`` beside them may give
``latitude_deg`` and ``lever_arm_m``. Heading is not observable without a magnetometer, so the
score is the *tilt* error (the angle between the true and the estimated vertical, both in the
sensor frame; :func:`estimator.tilt.tilt_angle`): its RMS over the ``movement`` samples (all
samples when the column is absent) with NaN truth skipped, per trial; the benchmark's 6D rule
(Laidig et al., BROAD, Data 6(7), 2021). Ours run on what the file holds (six accelerometers or
a triad), the peers on the triad (the pair average of six).
This module reads the files it is given and writes nothing.
"""
from __future__ import annotations

import json
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from estimator.api import METHODS, make_estimator
from estimator.cli import read_sensors_csv, read_text
from estimator.sixacc import pair_average
from estimator.tilt import tilt_angle

__all__ = [
    "Trial",
    "TrialResult",
    "MethodScore",
    "find_trials",
    "load_trial",
    "read_truth_csv",
    "score_trial",
    "mean_rows",
]

FloatArray = NDArray[np.float64]
_CHUNK = 100_000


@dataclass(frozen=True, slots=True)
class Trial:
    """One recording: ``t (N,)`` s, ``gyro (N, 3)`` rad/s, ``acc (N, 3 or 6)`` m/s², the truth
    ``q_true (N, 4)`` at the same instants (NaN where unknown), ``scored (N,)`` the samples to
    score (movement and finite truth), ``rate_hz`` the median sample rate."""

    name: str
    t: FloatArray
    gyro: FloatArray
    acc: FloatArray
    q_true: FloatArray
    scored: NDArray[np.bool_]
    rate_hz: float
    latitude_deg: float
    lever_arm_m: tuple[float, float, float] | None


@dataclass(frozen=True, slots=True)
class MethodScore:
    """Tilt error of one method on one trial, degrees, over the scored samples; ``error_deg``
    per sample (NaN where not scored, for the plot); ``within_2sigma`` the fraction of scored
    samples whose tilt error is within twice its 1-σ (ours only)."""

    method: str
    tilt_rms: float
    tilt_max: float
    seconds: float
    error_deg: FloatArray = field(repr=False)
    within_2sigma: float | None = None


@dataclass
class TrialResult:
    name: str
    samples: int
    scored: int
    rate_hz: float
    t: FloatArray = field(repr=False)
    scores: list[MethodScore] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {
            "trial": self.name, "samples": self.samples, "scored": self.scored,
            "rate_hz": self.rate_hz,
            "scores": [{"method": s.method, "tilt_rms": s.tilt_rms, "tilt_max": s.tilt_max,
                        "seconds": s.seconds, "within_2sigma": s.within_2sigma}
                       for s in self.scores],
        }


def _first_existing(folder: Path, stem: str) -> Path | None:
    for name in (f"{stem}.csv", f"{stem}.csv.gz"):
        if (folder / name).is_file():
            return folder / name
    return None


def find_trials(root: str | Path) -> list[Path]:
    """Every folder under ``root`` (itself included) holding a sensors and a truth file,
    sorted by path. Raises ``ValueError`` if ``root`` is not a folder or holds none."""
    base = Path(root)
    if not base.is_dir():
        raise ValueError(f"{base}: not a folder")
    out = [d for d in [base, *sorted(p for p in base.rglob("*") if p.is_dir())]
           if _first_existing(d, "sensors") and _first_existing(d, "truth")]
    if not out:
        raise ValueError(f"{base}: no trial folder (sensors.csv[.gz] with truth.csv[.gz]) in it")
    return out


def read_truth_csv(path: str | Path) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
    """``t (N,)`` s, ``q (N, 4)`` (NaN rows kept) and ``movement (N,)`` (all True when the
    column is absent) from a truth.csv(.gz). Raises ``ValueError`` naming the file line."""
    p = Path(path)
    try:
        lines = read_text(p).splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"{p}: cannot read: {exc}") from exc
    if not lines:
        raise ValueError(f"{p}: empty file (no header)")
    header = [h.strip() for h in lines[0].split(",")]
    need = ("t", "qw", "qx", "qy", "qz")
    missing = [c for c in need if c not in header]
    if missing:
        raise ValueError(f"{p} line 1: missing column(s) {', '.join(missing)}")
    cols = [header.index(c) for c in need]
    mov = header.index("movement") if "movement" in header else None
    rows = [ln for ln in lines[1:] if ln.strip()]
    data = np.empty((len(rows), 6))
    for i, ln in enumerate(rows):
        f = ln.split(",")
        try:
            data[i, :5] = [float(f[j]) for j in cols]
            data[i, 5] = float(f[mov]) if mov is not None else 1.0
        except (ValueError, IndexError):
            raise ValueError(f"{p} line {i + 2}: not {len(header)} numbers") from None
    if len(data) == 0:
        raise ValueError(f"{p}: no samples after the header")
    if not np.all(np.isfinite(data[:, 0])) or np.any(np.diff(data[:, 0]) <= 0):
        raise ValueError(f"{p}: time must be finite and strictly increasing")
    return data[:, 0], data[:, 1:5], data[:, 5] > 0.5


def load_trial(folder: str | Path) -> Trial:
    """Read one trial folder (:func:`find_trials`); the truth is matched to each sensor sample
    by time (nearest truth sample within half a sample interval, NaN otherwise)."""
    d = Path(folder)
    sensors, truth = _first_existing(d, "sensors"), _first_existing(d, "truth")
    if sensors is None or truth is None:
        raise ValueError(f"{d}: needs sensors.csv[.gz] and truth.csv[.gz]")
    t, gyro, acc = read_sensors_csv(sensors)
    tt, qt, mov = read_truth_csv(truth)
    rate = 1.0 / float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    idx = np.clip(np.searchsorted(tt, t), 1, max(len(tt) - 1, 1))
    idx = np.where(np.abs(tt[idx - 1] - t) < np.abs(tt[idx] - t), idx - 1, idx)
    idx = np.minimum(idx, len(tt) - 1)
    close = np.abs(tt[idx] - t) <= 0.5 / rate
    q_true = np.where(close[:, None], qt[idx], np.nan)
    scored = close & mov[idx] & np.all(np.isfinite(q_true), axis=1)
    lat, lever = 0.0, None
    meta = d / "meta.json"
    if meta.is_file():
        try:
            m = json.loads(meta.read_text(encoding="utf-8"))
            lat = float(m.get("latitude_deg", 0.0))
            if "lever_arm_m" in m:
                lv = [float(v) for v in m["lever_arm_m"]]
                lever = (lv[0], lv[1], lv[2])
        except (ValueError, TypeError, KeyError, IndexError):
            pass  # a meta.json we cannot use is not an error: both have defaults
    return Trial(d.name, t, gyro, acc, q_true, scored, rate, lat, lever)


def _method_score(method: str, q: FloatArray, trial: Trial, seconds: float,
                  tilt_sigma_deg: FloatArray | None = None) -> MethodScore:
    err = np.full(len(trial.t), np.nan)
    m = trial.scored
    err[m] = np.degrees(tilt_angle(q[m], trial.q_true[m]))
    e = err[m]
    rms = float(np.sqrt(np.mean(e**2))) if e.size else math.nan
    mx = float(np.max(e)) if e.size else math.nan
    within = None
    if tilt_sigma_deg is not None and e.size:
        within = float(np.mean(e <= 2.0 * tilt_sigma_deg[m]))
    if not np.isfinite(rms):  # a method that lost itself scores as lost, not as missing
        rms, mx = 180.0, 180.0
    return MethodScore(method, rms, mx, seconds, err, within)


def score_trial(
    trial: Trial,
    methods: Sequence[str] = METHODS,
    peers: Sequence[str] = (),
    params: dict[str, Any] | None = None,
) -> TrialResult:
    """Run ``methods`` (ours, streamed in chunks as the gateway feeds them, with ``params``
    for ``stabplat``) and ``peers`` (:mod:`evaluation.peers`, on the triad) over ``trial``."""
    from .peers import run_peer

    res = TrialResult(trial.name, len(trial.t), int(trial.scored.sum()), trial.rate_hz, trial.t)
    kw: dict[str, Any] = {"latitude_deg": trial.latitude_deg}
    if trial.lever_arm_m is not None:
        kw["lever_arm_m"] = trial.lever_arm_m
    n = len(trial.t)
    for method in methods:
        extra = dict(params or {}) if method == "stabplat" else {}
        est = make_estimator(method, rate_hz=trial.rate_hz, **kw, **extra)
        start = time.perf_counter()
        q = np.empty((n, 4))
        sig = np.empty(n)
        for i in range(0, n, _CHUNK):
            out = est.update(trial.t[i:i + _CHUNK], trial.gyro[i:i + _CHUNK],
                             trial.acc[i:i + _CHUNK])
            q[i:i + len(out)] = out.q
            sig[i:i + len(out)] = out.tilt_sigma_deg
        res.scores.append(_method_score(method, q, trial, time.perf_counter() - start, sig))
    triad = pair_average(trial.acc) if trial.acc.shape[1] == 6 else trial.acc
    for name in peers:
        pr = run_peer(name, trial.t, trial.gyro, triad, trial.rate_hz)
        idx = np.minimum(np.searchsorted(trial.t, pr.t), n - 1)
        q = np.full((n, 4), np.nan)
        q[idx] = pr.q
        # a peer run on block means has one row per block: hold it over the block's samples
        known = np.zeros(n, dtype=bool)
        known[idx] = True
        last = np.maximum.accumulate(np.where(known, np.arange(n), 0))
        q = q[last]
        res.scores.append(_method_score(name, q, trial, pr.seconds))
    return res


def mean_rows(results: Sequence[TrialResult]) -> dict[str, float]:
    """Per method, the mean over ``results`` of each trial's tilt RMS."""
    acc: dict[str, list[float]] = {}
    for r in results:
        for s in r.scores:
            acc.setdefault(s.method, []).append(s.tilt_rms)
    return {m: float(np.mean(v)) for m, v in acc.items()}
