"""``stabplat allan sensors.csv``: Allan deviation of every gyro and accelerometer, read off.

The overlapping Allan deviation (``allantools.oadev``, rate data) of each column of a
sensors.csv (docs/formats.md). Read off, per IEEE Std 952:

- **random walk** N (gyro: angle random walk; accelerometer: velocity random walk), from the
  −½ slope at short τ: σ(τ) = N/√τ, so N is the mean of σ·√τ over the τ where the local
  slope is within 0.15 of −½ (τ ≤ 1 s, and at least 20 sample periods, above the sensor's
  bandwidth). It is the deviation at τ = 1 s of the fitted line.
- **bias instability** B = min σ / 0.664 (the flicker floor), with the τ of the minimum; a run
  too short to reach the floor gives an upper bound, flagged ``bias_at_longest_tau``.

Units: gyros in °/√h and °/h (also °/√s), accelerometers in (m/s)/√h and µg.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["allan_report", "format_report", "random_walk", "require_allantools"]

_G = 9.80665
_FLICKER = 0.664  # σ_min = 0.664 B for flicker (IEEE Std 952, Annex C)


def require_allantools() -> Any:
    try:
        import allantools
    except ImportError as exc:
        raise RuntimeError(
            "stabplat allan needs 'allantools' and 'matplotlib': pip install 'stabplat[viz]'"
        ) from exc
    return allantools


def random_walk(taus: np.ndarray, adev: np.ndarray, min_tau: float) -> float:
    """N from the −½-slope region of σ(τ) (see the module docstring); NaN if there is none."""
    ok = (taus >= min_tau) & (taus <= 1.0) & np.isfinite(adev) & (adev > 0)
    t, a = taus[ok], adev[ok]
    if len(t) < 3:
        return math.nan
    slope = np.gradient(np.log(a), np.log(t))
    white = np.abs(slope + 0.5) < 0.15
    if white.sum() < 2:
        return math.nan
    return float(np.exp(np.mean(np.log(a[white]) + 0.5 * np.log(t[white]))))


def _columns(path: str | os.PathLike[str]) -> tuple[float, dict[str, np.ndarray], float]:
    from estimator.cli import read_sensors_csv

    t, gyro, acc = read_sensors_csv(Path(path))
    t = np.asarray(t, dtype=np.float64)
    if len(t) < 1000:
        raise ValueError(f"{path}: {len(t)} samples; the Allan deviation needs at least 1000")
    rate = 1.0 / float(np.median(np.diff(t)))
    gyro, acc = np.asarray(gyro), np.asarray(acc)
    acc_names = (
        ["acc_xp", "acc_xn", "acc_yp", "acc_yn", "acc_zp", "acc_zn"]
        if acc.shape[1] == 6
        else ["acc_x", "acc_y", "acc_z"]
    )
    cols = {f"gyro_{a}": gyro[:, i] for i, a in enumerate("xyz")}
    cols.update({name: acc[:, i] for i, name in enumerate(acc_names)})
    return rate, cols, float(t[-1] - t[0])


def allan_report(
    path: str | os.PathLike[str], plot: str | os.PathLike[str] | None = None
) -> dict[str, Any]:
    """Per column: random walk, bias instability and the curve; writes the PNG ``plot``."""
    allantools = require_allantools()
    rate, cols, span = _columns(path)
    taus = np.logspace(math.log10(2.0 / rate), math.log10(span / 9.0), 48)
    min_tau = 20.0 / rate
    out: dict[str, Any] = {"file": str(path), "rate_hz": rate, "duration_s": span, "sensors": {}}
    curves: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for name, x in cols.items():
        tau, adev, _, _ = allantools.oadev(x, rate=rate, data_type="freq", taus=taus)
        tau, adev = np.asarray(tau), np.asarray(adev)
        curves[name] = (tau, adev)
        n = random_walk(tau, adev, min_tau)
        i_min = int(np.nanargmin(adev))
        b = float(adev[i_min]) / _FLICKER
        entry: dict[str, Any] = {"bias_tau_s": float(tau[i_min])}
        if name.startswith("gyro"):
            deg = math.degrees(1.0)
            entry |= {
                "arw_deg_rt_s": n * deg,
                "arw_deg_rt_h": n * deg * 60.0,
                "bias_instability_deg_h": b * deg * 3600.0,
            }
        else:
            entry |= {"vrw_m_s_rt_h": n * 60.0, "bias_instability_ug": b / _G * 1e6}
        entry["bias_at_longest_tau"] = i_min == len(tau) - 1
        out["sensors"][name] = entry
    target = Path(plot) if plot is not None else Path(path).with_name("allan.png")
    _plot(curves, target, out)
    out["plot"] = str(target)
    return out


def _plot(curves: dict[str, tuple[np.ndarray, np.ndarray]], target: Path, report: Any) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_g, ax_a) = plt.subplots(1, 2, figsize=(12, 4.5), constrained_layout=True)
    for name, (tau, adev) in curves.items():
        if name.startswith("gyro"):
            arw = report["sensors"][name]["arw_deg_rt_h"]
            ax_g.loglog(tau, np.degrees(adev) * 3600.0, label=f"{name} (ARW {arw:.2f} °/√h)")
        else:
            ax_a.loglog(tau, adev / _G * 1e6, label=name)
    ax_g.set(xlabel="τ (s)", ylabel="σ(τ) (°/h)", title="gyros: Allan deviation")
    ax_a.set(xlabel="τ (s)", ylabel="σ(τ) (µg)", title="accelerometers: Allan deviation")
    for ax in (ax_g, ax_a):
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    target.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(target, dpi=110)
    plt.close(fig)


def format_report(report: dict[str, Any]) -> str:
    lines = [
        f"{report['file']}: {report['duration_s']:.1f} s at {report['rate_hz']:.0f} Hz",
        f"{'sensor':<8} {'random walk':>22} {'bias instability':>20} {'at tau':>9}",
    ]
    for name, e in report["sensors"].items():
        flag = " (bound: run too short)" if e["bias_at_longest_tau"] else ""
        if name.startswith("gyro"):
            rw = f"{e['arw_deg_rt_h']:.3f} °/√h"
            bi = f"{e['bias_instability_deg_h']:.1f} °/h"
        else:
            rw = f"{e['vrw_m_s_rt_h']:.3f} (m/s)/√h"
            bi = f"{e['bias_instability_ug']:.0f} µg"
        lines.append(f"{name:<8} {rw:>22} {bi:>20} {e['bias_tau_s']:>8.2f}s{flag}")
    lines.append(f"plot: {report['plot']}")
    return "\n".join(lines)
