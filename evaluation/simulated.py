"""Scoring against simulator truth, and the comparison table in the shape of the paper's Table 1.

:func:`evaluate` runs the simulator once and every method on the same samples: ours on the six
accelerometers, the peers (:mod:`evaluation.peers`) on the pair-averaged triad. Errors are the
gimbal-angle differences (roll, pitch, azimuth, wrapped to ±180°) and the *tilt* error, the angle
between the true and the estimated vertical (blind to azimuth, the honest measure of levelling).
Scores skip the first ``skip_s`` (the 1 s alignment every method is allowed). Our methods are
given the true initial azimuth (the gimbal encoders know it on a real platform); a peer gets
its heading aligned to the truth once, at ``peer_heading_s`` = 5 s, after Fusion's start-up
phase (:func:`evaluation.peers.align_heading`).
This module runs no I/O beyond what the simulator does.
"""
from __future__ import annotations

import math
import time
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from estimator import quaternion as quat
from estimator.api import METHODS, make_estimator
from estimator.core import Estimate
from estimator.sixacc import pair_average
from estimator.tilt import tilt_angle

__all__ = [
    "Score",
    "EvalResult",
    "score",
    "evaluate",
    "format_table",
    "markdown_table",
    "aggregate",
    "SCENARIO_NAMES",
]

FloatArray = NDArray[np.float64]
SCENARIO_NAMES = ("static", "ship", "vehicle", "turntable", "slew")
_CHUNK = 100_000


@dataclass(frozen=True, slots=True)
class Score:
    """Errors of one method on one run, degrees; ``us_per_sample`` µs of wall time per input
    sample; ``within_2sigma`` fraction of samples with |error| < 2σ per angle and
    ``normalised_error`` the mean of (error/σ)² per angle (ours only: 1 for an honest σ,
    below for a σ wider than the errors, above for a narrower one)."""

    method: str
    roll_rms: float
    roll_max: float
    pitch_rms: float
    pitch_max: float
    azimuth_rms: float
    azimuth_max: float
    tilt_rms: float
    tilt_max: float
    us_per_sample: float
    within_2sigma: tuple[float, float, float] | None = None
    drift_error: tuple[float, float, float] | None = None
    normalised_error: tuple[float, float, float] | None = None


@dataclass
class EvalResult:
    scenario: str
    seed: int
    duration_s: float
    rate_hz: float
    scores: list[Score] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {
            "scenario": self.scenario, "seed": self.seed, "duration_s": self.duration_s,
            "rate_hz": self.rate_hz, "scores": [asdict(s) for s in self.scores],
        }


def _wrap_deg(x: FloatArray) -> FloatArray:
    return (x + 180.0) % 360.0 - 180.0


def score(
    method: str,
    q_est: FloatArray,
    q_true: FloatArray,
    seconds: float,
    samples: int,
    mask: NDArray[np.bool_] | None = None,
    sigma_deg: FloatArray | None = None,
    drift_error: FloatArray | None = None,
) -> Score:
    """Score ``q_est (M, 4)`` against ``q_true (M, 4)`` at the same instants (``mask`` picks
    the scored rows); ``seconds`` of wall time for ``samples`` input samples."""
    if mask is not None:
        q_est, q_true = q_est[mask], q_true[mask]
        sigma_deg = sigma_deg[mask] if sigma_deg is not None else None
    d = _wrap_deg(np.rad2deg(quat.to_euler(q_est) - quat.to_euler(q_true)))
    tilt = np.rad2deg(tilt_angle(q_est, q_true))
    rms = np.sqrt(np.mean(d**2, axis=0))
    mx = np.max(np.abs(d), axis=0)
    within: tuple[float, float, float] | None = None
    nees: tuple[float, float, float] | None = None
    if sigma_deg is not None:
        c = np.mean(np.abs(d) < 2.0 * sigma_deg, axis=0)
        within = (float(c[0]), float(c[1]), float(c[2]))
        e = np.mean((d / np.maximum(sigma_deg, 1e-12)) ** 2, axis=0)
        nees = (float(e[0]), float(e[1]), float(e[2]))
    drift: tuple[float, float, float] | None = None
    if drift_error is not None:
        drift = (float(drift_error[0]), float(drift_error[1]), float(drift_error[2]))
    return Score(
        method, float(rms[0]), float(mx[0]), float(rms[1]), float(mx[1]), float(rms[2]),
        float(mx[2]), float(np.sqrt(np.mean(tilt**2))), float(np.max(tilt)),
        1e6 * seconds / max(samples, 1), within, drift, nees,
    )


def evaluate(
    scenario: str,
    seed: int = 1,
    duration_s: float = 60.0,
    rate_hz: float = 5000.0,
    methods: Sequence[str] = METHODS,
    peers: Sequence[str] | None = None,
    skip_s: float = 1.0,
    progress: bool = False,
    peer_heading_s: float = 5.0,
) -> EvalResult:
    """Simulate ``scenario`` and score ``methods`` and ``peers`` (default: every installed one)."""
    from simulator.offline import simulate

    from .peers import align_heading, available_peers, run_peer

    run = simulate(scenario, duration_s, seed, rate_hz=rate_hz, progress=progress)
    meta = run.meta
    lever = tuple(meta["lever_arm_m"])
    lat = float(meta["latitude_deg"])
    t = run.t
    result = EvalResult(scenario, seed, duration_s, rate_hz)
    keep = t >= t[0] + skip_s
    az0 = math.degrees(float(quat.to_euler(run.truth_q[0])[2]))
    for method in methods:
        est = make_estimator(method, rate_hz=rate_hz, lever_arm_m=lever, latitude_deg=lat,
                             initial_azimuth_deg=az0)
        start = time.perf_counter()
        parts = [est.update(t[i : i + _CHUNK], run.gyro[i : i + _CHUNK], run.acc[i : i + _CHUNK])
                 for i in range(0, len(t), _CHUNK)]  # streaming, as the gateway feeds it
        seconds = time.perf_counter() - start
        out = Estimate.concatenate(parts)
        del parts
        drift_err = out.drift[-1] - run.truth_drift[-1]
        result.scores.append(score(method, out.q, run.truth_q, seconds, len(t), keep,
                                   out.sigma_deg, drift_err))
    triad = pair_average(run.acc)
    for name in available_peers() if peers is None else peers:
        res = run_peer(name, t, run.gyro, triad, rate_hz)
        idx = np.searchsorted(t, res.t)
        idx = np.minimum(idx, len(t) - 1)
        q_true = run.truth_q[idx]
        k = int(np.searchsorted(res.t, t[0] + max(skip_s, peer_heading_s)))
        k = min(k, len(res.t) - 1)
        q = align_heading(res.q, k, q_true[k])
        result.scores.append(score(name, q, q_true, res.seconds, len(t), res.t >= t[0] + skip_s))
    return result


_COLUMNS = (
    ("roll RMS", "roll_rms"), ("roll max", "roll_max"), ("pitch RMS", "pitch_rms"),
    ("pitch max", "pitch_max"), ("azimuth RMS", "azimuth_rms"), ("azimuth max", "azimuth_max"),
    ("tilt RMS", "tilt_rms"), ("tilt max", "tilt_max"),
)


def format_table(result: EvalResult) -> str:
    """A plain-text table shaped like the paper's Table 1 (degrees; µs per sample)."""
    head = f"{'method':10s}" + "".join(f"{c[0]:>12s}" for c in _COLUMNS) + f"{'µs/sample':>11s}"
    head += f"{'in 2σ (r,p,a)':>22s}"
    lines = [
        f"scenario {result.scenario}, seed {result.seed}, {result.duration_s:g} s at "
        f"{result.rate_hz:g} Hz (errors in degrees)",
        head,
        "-" * len(head),
    ]
    for s in result.scores:
        row = f"{s.method:10s}" + "".join(f"{getattr(s, c[1]):12.4f}" for c in _COLUMNS)
        row += f"{s.us_per_sample:11.2f}"
        if s.within_2sigma is not None:
            row += "   " + " ".join(f"{v:6.3f}" for v in s.within_2sigma)
        lines.append(row)
    return "\n".join(lines)


def aggregate(results: Iterable[EvalResult]) -> dict[str, dict[str, float]]:
    """Per method over several runs: RMS columns averaged (root-mean-square over runs), max
    columns maximised, time averaged, 2σ coverage averaged."""
    acc: dict[str, list[Score]] = {}
    for r in results:
        for s in r.scores:
            acc.setdefault(s.method, []).append(s)
    # ours first in METHODS order, then the peers as stored: one table order however the runs
    # were split across --methods invocations
    order = [m for m in METHODS if m in acc] + [m for m in acc if m not in METHODS]
    out: dict[str, dict[str, float]] = {}
    for method in order:
        scores = acc[method]
        row: dict[str, float] = {}
        for _, key in _COLUMNS:
            vals = np.array([getattr(s, key) for s in scores])
            rms = key.endswith("rms")
            row[key] = float(np.sqrt(np.mean(vals**2))) if rms else float(vals.max())
        row["us_per_sample"] = float(np.mean([s.us_per_sample for s in scores]))
        cov = [s.within_2sigma for s in scores if s.within_2sigma is not None]
        if cov:
            c = np.mean(np.array(cov), axis=0)
            row["within_2sigma_roll"], row["within_2sigma_pitch"], row["within_2sigma_azimuth"] = (
                float(c[0]), float(c[1]), float(c[2]))
        out[method] = row
    return out


def markdown_table(rows: dict[str, dict[str, float]]) -> str:
    """Markdown table of :func:`aggregate` rows (degrees, µs per sample, 2σ coverage)."""
    head = (
        "| method | " + " | ".join(c[0] + " (°)" for c in _COLUMNS)
        + " | µs/sample | in 2σ (r, p, a) |"
    )
    sep = "|" + " --- |" * (len(_COLUMNS) + 3)
    lines = [head, sep]
    for method, row in rows.items():
        cov = (
            f"{row['within_2sigma_roll']:.3f}, {row['within_2sigma_pitch']:.3f}, "
            f"{row['within_2sigma_azimuth']:.3f}" if "within_2sigma_roll" in row else "–"
        )
        lines.append(
            f"| {method} | " + " | ".join(f"{row[c[1]]:.4f}" for c in _COLUMNS)
            + f" | {row['us_per_sample']:.2f} | {cov} |"
        )
    return "\n".join(lines)
