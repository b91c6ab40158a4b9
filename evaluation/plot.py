"""A PNG per trial: the tilt error of every method against time (``stabplat eval --plot``).

matplotlib is an optional extra (``.[plot]``); it is imported here, inside the function, and
drawn with the non-interactive Agg backend, so no display is needed.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .recordings import TrialResult

__all__ = ["plot_trial"]


def plot_trial(result: TrialResult, folder: str | Path) -> Path:
    """Write ``folder/<trial>.png``: tilt error (°) against time (s), one line per method, the
    unscored samples left out; returns the path. Raises ``ImportError`` without matplotlib."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(10, 4), dpi=100)
    t = result.t - result.t[0]
    for s in result.scores:
        ax.plot(t, s.error_deg, lw=0.8, label=f"{s.method} ({s.tilt_rms:.2f}° RMS)")
    top = max((float(np.nanpercentile(s.error_deg, 99.5)) for s in result.scores
               if np.isfinite(s.error_deg).any()), default=1.0)
    ax.set_ylim(0.0, max(top, 0.1) * 1.2)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("tilt error (°)")
    ax.set_title(result.name)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, ncol=4, loc="upper left")
    fig.tight_layout()
    path = out / f"{result.name}.png"
    fig.savefig(path)
    plt.close(fig)
    return path
