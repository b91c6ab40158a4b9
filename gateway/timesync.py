"""Board ticks to host time: unwrap the 32-bit tick counter, estimate offset and drift.

The board stamps every sample with a free-running 1 MHz counter (``ticks``, u4, wraps every
~71.6 min). The host only sees when bytes *arrive*, which is the send time plus a transit
delay that is never negative. So the offset is estimated from the **lower envelope** of
``arrival - board_time``: the minimum per one-second bin, and a least-squares line through the
last bins' minima gives offset and drift (the board crystal's rate error, in ppm).

Pure and clock-free: callers pass the host arrival time; nothing here reads a clock or does I/O.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from gateway._kernels import unwrap_ticks

__all__ = ["TickUnwrapper", "ClockEstimate", "TickClock", "TICK_HZ"]

TICK_HZ = 1_000_000.0


class TickUnwrapper:
    """u4 tick counts to a monotonic int64 count; a jump backwards (not a wrap) is a reset."""

    def __init__(self) -> None:
        self._last: int | None = None
        self._base = 0
        self.resets = 0

    def reset(self) -> None:
        self._last = None
        self._base = 0

    def unwrap(self, ticks: NDArray[np.uint32]) -> NDArray[np.int64]:
        """``ticks (N,)`` u4 -> ``(N,)`` int64 ticks, continuing from the first tick seen (wraps
        removed), so ``ticks / 1 MHz`` is board time since its counter last read zero.

        A step backwards that is not a wrap (the board restarted) counts in ``resets`` and is
        taken as a zero step, so the output stays monotonic.
        """
        ticks = np.asarray(ticks, dtype=np.uint32)
        out = np.empty(len(ticks), dtype=np.int64)
        if len(out) == 0:
            return out
        if self._last is None:
            self._last = self._base = int(ticks[0])
        self._last, self._base, backwards = unwrap_ticks(ticks, self._last, self._base, out)
        if backwards:
            self.resets += 1
        return out


@dataclass(frozen=True, slots=True)
class ClockEstimate:
    """``host_time = board_time_s + offset_s + drift * board_time_s`` (host seconds)."""

    offset_s: float
    drift_ppm: float
    bins: int  # how many one-second bins the fit used (0: no estimate yet)

    def host_time(self, board_time_s: NDArray[np.float64] | float) -> NDArray[np.float64] | float:
        return board_time_s * (1.0 + self.drift_ppm * 1e-6) + self.offset_s


class TickClock:
    """Streaming offset and drift estimate from (board ticks, host arrival time) pairs.

    ``observe(board_ticks_last, arrival_s)`` once per telemetry frame with the last sample's
    unwrapped tick count; ``estimate`` is the current map. Drift is fitted only once
    ``min_span_s`` of board time is covered, because a short span makes the slope noise.
    """

    def __init__(
        self,
        *,
        bin_s: float = 1.0,
        window_bins: int = 120,
        min_span_s: float = 10.0,
        step_bins: int = 3,
        step_s: float = 0.02,
    ):
        self._bin_s = bin_s
        self._step_bins = step_bins
        self._step_s = step_s
        self.steps = 0
        self._window: deque[tuple[float, float]] = deque(maxlen=window_bins)
        self._min_span_s = min_span_s
        self._bin_start: float | None = None
        self._bin_min = np.inf
        self._bin_t = 0.0
        self._fast_min = np.inf  # the running min before the first bin closes
        self.estimate = ClockEstimate(0.0, 0.0, 0)

    def reset(self) -> None:
        self._window.clear()
        self._bin_start = None
        self._bin_min = np.inf
        self._fast_min = np.inf
        self.estimate = ClockEstimate(0.0, 0.0, 0)

    def observe(self, board_time_s: float, arrival_s: float) -> ClockEstimate:
        delay = arrival_s - board_time_s
        if self._bin_start is None:
            self._bin_start = board_time_s
        if delay < self._bin_min:
            self._bin_min, self._bin_t = delay, board_time_s
        if board_time_s - self._bin_start >= self._bin_s:
            self._window.append((self._bin_t, self._bin_min))
            self._bin_start, self._bin_min = board_time_s, np.inf
            self._refit()
        elif not self._window and delay < self._fast_min:
            self._fast_min = delay
            self.estimate = ClockEstimate(float(delay), 0.0, 0)
        return self.estimate

    def _refit(self) -> None:
        self._fit()
        # A clock step (a board that paused or restarted its tick count, a host clock jump):
        # the last bins all sit on one side of the line by more than step_s. Keep only them.
        k = self._step_bins
        if len(self._window) > k and self.estimate.bins:
            recent = list(self._window)[-k:]
            residual = np.array([d - (self.estimate.host_time(t) - t) for t, d in recent])
            if np.all(residual > self._step_s) or np.all(residual < -self._step_s):
                self._window = deque(recent, maxlen=self._window.maxlen)
                self.steps += 1
                self._fit()

    def _fit(self) -> None:
        t = np.array([b[0] for b in self._window])
        d = np.array([b[1] for b in self._window])
        if len(t) >= 3 and t[-1] - t[0] >= self._min_span_s:
            # Lower envelope line: least squares on the bin minima (eq. of a line, d = a + b t).
            slope, intercept = np.polyfit(t - t[-1], d, 1)
            offset = float(intercept - slope * t[-1])
            self.estimate = ClockEstimate(offset, float(slope) * 1e6, len(t))
        else:
            self.estimate = ClockEstimate(float(d.min()), 0.0, len(t))

    def __repr__(self) -> str:
        e = self.estimate
        return f"TickClock(offset_s={e.offset_s:.6f}, drift_ppm={e.drift_ppm:.2f}, bins={e.bins})"
