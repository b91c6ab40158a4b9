"""The loop that joins link, decoder, calibration, clock map and estimator, and fans out.

One reader thread: ``link.read`` -> ``Decoder.feed`` -> the telemetry of one read is calibrated
into a :class:`Batch` and handed to every listener at once (``estimate is None``: raw samples,
lowest latency); the samples also collect until ``update_samples`` of them are there, then the
estimator runs on the block and a second :class:`Batch` with the block and its ``estimate``
goes to the listeners. Calling the estimator per block rather than per 2 ms frame keeps its
per-call overhead (most of its cost) at a few percent of a core. A listener takes a batch
without blocking: most (:class:`QueuedListener`) into their own bounded queue, where a full
queue drops its oldest item and counts it; the Zenoh bridge puts ``imu`` at once (a put that
never waits) and queues the rest. So drops happen only downstream of the estimator, and the
reader waits on nothing but the link and the (jitted) estimator. Acks, status and
parameter reports go to their handlers, which must not block either.

This module holds no decoding logic (the protocol decoder does that) and does no networking.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Generic, Protocol, TypeVar

import numpy as np
from numpy.typing import NDArray

from gateway import _kernels
from gateway._kernels import FrameCalibrator
from gateway.timesync import ClockEstimate, TickClock, TickUnwrapper
from gateway.transports import Link
from protocol import raw
from protocol.calibration import Calibration
from protocol.messages import (
    Ack,
    BoardMode,
    Fault,
    ParamReport,
    Status,
    Telemetry,
    sample_mode,
)

__all__ = [
    "Batch",
    "Listener",
    "RawListener",
    "QueuedListener",
    "InlineListener",
    "Pipeline",
    "EstimatorLike",
    "EstimateLike",
    "RateWindow",
    "warm_up_estimator",
    "warm_up_kernels",
]

log = logging.getLogger(__name__)


class EstimateLike(Protocol):
    """What the gateway reads of an estimate (``estimator.Estimate``), one row per sample of
    the block: t (M,) s; q (M, 4) platform -> ENU, scalar first; euler_deg and sigma_deg
    (M, 3); rate (M, 3) rad/s with the drift removed; drift (M, 3) rad/s, platform frame."""

    @property
    def t(self) -> NDArray[np.float64]: ...
    @property
    def q(self) -> NDArray[np.float64]: ...
    @property
    def euler_deg(self) -> NDArray[np.float64]: ...
    @property
    def sigma_deg(self) -> NDArray[np.float64]: ...
    @property
    def rate(self) -> NDArray[np.float64]: ...
    @property
    def drift(self) -> NDArray[np.float64]: ...


class EstimatorLike(Protocol):
    """The streaming estimator contract (docs/architecture.md): ``update`` on each block,
    ``state`` a word for /health (``running``, ``aligning``, ``diverged``, ...),
    ``drift_sigma`` the 1-σ (3,) rad/s of its drift estimate (NaN where the method does not
    estimate it: the feedback then sends no drift); ``gyro_scale_misalignment`` the (3, 3)
    gyro scale/misalignment δM and ``gyro_scale_sigma`` its 1-σ (NaN where not estimated:
    no GYRO_CALIBRATION is sent)."""

    @property
    def state(self) -> str: ...
    @property
    def drift_sigma(self) -> NDArray[np.float64]: ...
    @property
    def gyro_scale_misalignment(self) -> NDArray[np.float64]: ...
    @property
    def gyro_scale_sigma(self) -> NDArray[np.float64]: ...

    def update(
        self, t: NDArray[np.float64], gyro: NDArray[np.float64], acc: NDArray[np.float64]
    ) -> EstimateLike: ...


@dataclass(frozen=True, slots=True, eq=False)
class Batch:
    """One block of calibrated samples and the estimate after it.

    t_board_s (N,): board time, s (1 MHz ticks, unwrapped across the u32 wrap).
    gyro (N, 3) rad/s platform frame; acc (N, 6) m/s² (xp xn yp yn zp zn); gimbal (N, 3) rad
    (encoder angles roll, pitch, azimuth); motor (N, 3) fraction of the torque limit;
    status (N,) u2 sample status words. estimate: None on a batch of fresh samples; on an
    estimated block, the estimator's Estimate for its samples. clock: the tick map in force
    (offset in monotonic seconds).
    arrival_mono: time.monotonic() when the bytes were read. index: running sample index of
    the first sample.
    """

    t_board_s: NDArray[np.float64]
    gyro: NDArray[np.float64]
    acc: NDArray[np.float64]
    gimbal: NDArray[np.float64]
    motor: NDArray[np.float64]
    status: NDArray[np.uint16]
    estimate: EstimateLike | None
    clock: ClockEstimate
    arrival_mono: float
    index: int

    @property
    def board_mode(self) -> BoardMode:
        return BoardMode(int(sample_mode(self.status[-1])))

    def gimbal_rate(self) -> NDArray[np.float64]:
        """(3,) rad/s over the block, from the encoder angles (wrap-safe)."""
        if len(self.t_board_s) < 2:
            return np.zeros(3)
        span = float(self.t_board_s[-1] - self.t_board_s[0])
        if span <= 0:
            return np.zeros(3)
        # three angle differences wrapped to ±π in plain floats (np.angle(np.exp(1j * d))
        # costs ten times as much, 50 times a second on the reader thread)
        first, last = self.gimbal[0].tolist(), self.gimbal[-1].tolist()
        pairs = zip(first, last, strict=True)
        return np.array([math.remainder(b - a, math.tau) / span for a, b in pairs])


class Listener(Protocol):
    name: str

    def submit(self, batch: Batch) -> None:
        """Take a batch without blocking."""
        ...


class RawListener(Protocol):
    """A consumer of the bytes exactly as read from the link (the recorder)."""

    name: str

    def submit_raw(self, data: bytes, arrival_mono: float) -> None:
        """Take one read without blocking."""
        ...


_Item = TypeVar("_Item")


class QueuedListener(Generic[_Item]):
    """A consumer with its own thread and a bounded queue; when full, the oldest item drops.

    Items are batches when it is a pipeline listener, or whatever its owner submits (the Zenoh
    bridge queues ``(key, batch)`` jobs). ``handle`` runs on the listener's thread.
    ``dropped`` counts items discarded unseen. ``accept`` (optional) is asked on the
    submitting thread; an item it refuses is not queued (so a consumer that wants one batch in
    ten costs no thread wake-up for the other nine).
    """

    def __init__(
        self,
        name: str,
        handle: Callable[[_Item], None],
        maxsize: int = 512,
        accept: Callable[[_Item], bool] | None = None,
    ) -> None:
        self.name = name
        self._handle = handle
        self._accept = accept
        self.maxsize = maxsize
        # SimpleQueue (C) rather than Queue: a hand-off costs the submitting thread about a
        # fifth as much, which counts at hundreds a second on the reader thread. The bound
        # is kept here: the submitter drops the oldest item before adding past it.
        self._queue: queue.SimpleQueue[_Item | None] = queue.SimpleQueue()
        self.submitted = 0
        self.handled = 0
        self.dropped = 0
        self.errors = 0
        self._handling = False
        self._thread: threading.Thread | None = None

    @property
    def busy(self) -> bool:
        """Whether an item is being handled or waits to be."""
        return self._handling or self._queue.qsize() > 0

    def submit(self, item: _Item) -> None:
        if self._accept is not None and not self._accept(item):
            return
        self.submitted += 1
        while self._queue.qsize() >= self.maxsize:
            try:
                self._queue.get_nowait()
            except queue.Empty:  # the consumer took it meanwhile
                break
            self.dropped += 1
        self._queue.put(item)

    def counters(self) -> dict[str, int]:
        return {
            "submitted": self.submitted,
            "handled": self.handled,
            "dropped": self.dropped,
            "errors": self.errors,
            "queued": self._queue.qsize(),
        }

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name=f"stabplat-{self.name}", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        if self._thread is None:
            return
        self._queue.put(None)  # after what is queued (never blocks: the bound is submit's)
        self._thread.join(timeout=2.0)
        self._thread = None

    def _run(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            self._handling = True
            try:
                self._handle(item)
                self.handled += 1
            except Exception:  # a consumer's bug must not stop the others
                self.errors += 1
                if self.errors <= 5:
                    log.exception("listener %s failed on an item", self.name)
            finally:
                self._handling = False

    def __repr__(self) -> str:
        return f"QueuedListener(name={self.name!r}, **{self.counters()})"


class InlineListener(Generic[_Item]):
    """A consumer run on the submitting thread, for work that is rare and quick (the pointing
    feedback: a few times a second, when ``accept`` says it is due). Waking a thread of its own
    would cost the reader more: on a loaded machine the woken thread can preempt the reader
    while it holds the interpreter lock. Same counters as :class:`QueuedListener` (it never
    queues, so never drops); ``handle`` must not block."""

    busy = False

    def __init__(
        self,
        name: str,
        handle: Callable[[_Item], None],
        accept: Callable[[_Item], bool] | None = None,
    ) -> None:
        self.name = name
        self._handle = handle
        self._accept = accept
        self.submitted = 0
        self.handled = 0
        self.errors = 0

    def submit(self, item: _Item) -> None:
        if self._accept is not None and not self._accept(item):
            return
        self.submitted += 1
        try:
            self._handle(item)
            self.handled += 1
        except Exception:  # a consumer's bug must not stop the reader
            self.errors += 1
            if self.errors <= 5:
                log.exception("listener %s failed on an item", self.name)

    def counters(self) -> dict[str, int]:
        return {
            "submitted": self.submitted,
            "handled": self.handled,
            "dropped": 0,
            "errors": self.errors,
            "queued": 0,
        }

    def start(self) -> None:
        """Nothing to start (the interface of :class:`QueuedListener`)."""

    def stop(self) -> None:
        """Nothing to stop."""

    def __repr__(self) -> str:
        return f"InlineListener(name={self.name!r}, **{self.counters()})"


class RateWindow:
    """Per-second rates of monotonically increasing counters over a sliding window."""

    def __init__(self, window_s: float = 2.0) -> None:
        self._window_s = window_s
        self._samples: deque[tuple[float, dict[str, int]]] = deque()

    def add(self, now: float, counters: dict[str, int]) -> None:
        self._samples.append((now, dict(counters)))
        while len(self._samples) > 2 and now - self._samples[1][0] >= self._window_s:
            self._samples.popleft()

    def rates(self) -> dict[str, float]:
        if len(self._samples) < 2:
            return {}
        (t0, c0), (t1, c1) = self._samples[0], self._samples[-1]
        span = t1 - t0
        if span <= 0:
            return {}
        return {k: (c1[k] - c0.get(k, 0)) / span for k in c1}


@dataclass(slots=True)
class PipelineCounters:
    reads: int = 0
    samples: int = 0
    batches: int = 0
    estimates: int = 0
    estimator_errors: int = 0
    estimator_resets: int = 0
    board_resets: int = 0
    statuses: int = 0
    param_reports: int = 0
    last_process_ms: float = 0.0
    max_process_ms: float = 0.0


@dataclass(slots=True)
class _BoardView:
    status: Status | None = None
    params: dict[int, float] = field(default_factory=dict)


class Pipeline:
    """Reads the link on its own thread and turns bytes into :class:`Batch` es for listeners.

    ``estimator_factory(rate_hz)`` builds the estimator; ``reconfigure`` swaps calibration and
    estimator between two reads (used by PATCH /config). ``on_ack`` receives every Ack,
    ``on_status`` every Status (both on the reader thread: they must not block).
    """

    def __init__(
        self,
        link: Link,
        *,
        calibration: Calibration,
        estimator_factory: Callable[[float], EstimatorLike],
        sample_rate_hz: float = float(raw.DEFAULT_SAMPLE_RATE_HZ),
        update_samples: int = 50,
        on_ack: Callable[[Ack], None] | None = None,
        on_param: Callable[[ParamReport], None] | None = None,
        on_connect: Callable[[], None] | None = None,
        on_status: Callable[[Status], None] | None = None,
    ) -> None:
        self.link = link
        # compiled run check and unpacker; board -> host types only (docs/protocol.md §5)
        self.decoder = _kernels.host_decoder()
        self.calibration = calibration
        self._calibrate = FrameCalibrator(calibration)
        self._estimator_factory = estimator_factory
        self.sample_rate_hz = sample_rate_hz
        self.estimator: EstimatorLike = estimator_factory(sample_rate_hz)
        self._on_ack = on_ack
        self._on_param = on_param
        self._on_connect = on_connect
        self._on_status = on_status
        self.listeners: list[Listener] = []  # every listener, in the order added
        # who gets what: every batch, or only the estimated blocks (no call per 2 ms frame)
        self._frame_listeners: list[Listener] = []
        self._block_listeners: list[Listener] = []
        self.raw_listeners: list[RawListener] = []
        self.counters = PipelineCounters()
        self.clock = TickClock()
        self._unwrapper = TickUnwrapper()
        self._generation = -1
        self._board_resets_seen = 0
        self._last_uptime_ms: int | None = None  # of the latest STATUS, kept across reconnects
        self._pending_config: tuple[Calibration, Callable[[float], EstimatorLike]] | None = None
        self._config_lock = threading.Lock()
        self.update_samples = update_samples
        self._block: list[Batch] = []
        self._block_samples = 0
        self.latest: Batch | None = None  # the newest samples
        self.latest_estimated: Batch | None = None  # the newest block with its estimate
        self.last_frame_mono: float | None = None
        self.board = _BoardView()
        self.rates = RateWindow()
        self._next_rate_sample = 0.0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.started_mono = time.monotonic()
        # True while the reader handles a read: other threads that can wait (REST) yield then.
        self.busy = False

    # --- wiring -----------------------------------------------------------------------------

    def add_listener(self, listener: Listener, *, blocks_only: bool = False) -> None:
        """``listener.submit(batch)`` gets every batch: the fresh samples of each read and
        each estimated block; with ``blocks_only``, only the estimated blocks (a consumer of
        estimates costs the reader no call for each of the 500 reads a second)."""
        self.listeners.append(listener)
        if not blocks_only:
            self._frame_listeners.append(listener)
        self._block_listeners.append(listener)

    def set_handlers(
        self,
        *,
        on_ack: Callable[[Ack], None] | None = None,
        on_param: Callable[[ParamReport], None] | None = None,
        on_connect: Callable[[], None] | None = None,
        on_status: Callable[[Status], None] | None = None,
    ) -> None:
        """Set the handlers given (others stay): how the composition root wires a consumer
        built after the pipeline (the gateway's own connect and status hooks)."""
        self._on_ack = on_ack or self._on_ack
        self._on_param = on_param or self._on_param
        self._on_connect = on_connect or self._on_connect
        self._on_status = on_status or self._on_status

    def add_raw_listener(self, listener: RawListener) -> None:
        """``listener.submit_raw(data, arrival)`` gets every read, before it is decoded."""
        self.raw_listeners.append(listener)

    def reconfigure(
        self, calibration: Calibration, estimator_factory: Callable[[float], EstimatorLike]
    ) -> None:
        """Use a new calibration and a fresh estimator from the next read on."""
        with self._config_lock:
            self._pending_config = (calibration, estimator_factory)

    # --- lifecycle --------------------------------------------------------------------------

    def start(self) -> None:
        self._warm_up()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="stabplat-reader", daemon=True)
        self._thread.start()

    def _warm_up(self) -> None:
        started = time.perf_counter()
        try:
            warm_up_kernels(self._estimator_factory, self.sample_rate_hz)
        except Exception:  # a warm-up is an optimisation: the live path reports real errors
            log.exception("warming up the jitted kernels failed")
        log.debug("kernels warm in %.2f s", time.perf_counter() - started)

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=3.0)
            self._thread = None

    def __enter__(self) -> Pipeline:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # --- the reader thread --------------------------------------------------------------------

    def _run(self) -> None:
        while not self._stop.is_set():
            data = self.link.read(65536, 0.02)
            now = time.monotonic()
            if self.link.generation != self._generation:
                self._generation = self.link.generation
                self._on_reconnect()
            if data:
                self.busy = True
                self.counters.reads += 1
                for raw_listener in self.raw_listeners:
                    raw_listener.submit_raw(data, now)
                try:
                    restarts = self.decoder.stats.sender_restarts
                    messages = self.decoder.feed(data)
                    restarts = self.decoder.stats.sender_restarts - restarts
                    self._process(messages, now, restarts)
                except Exception:  # never let a bad block stop the reader
                    self.counters.estimator_errors += 1
                    if _worth_logging(self.counters.estimator_errors):
                        log.exception("processing a block failed")
                finally:
                    self.busy = False
            if now >= self._next_rate_sample:
                self._next_rate_sample = now + 0.25
                self.rates.add(now, self.rate_counters())

    def rate_counters(self) -> dict[str, int]:
        s = self.decoder.stats
        return {
            "frames_ok": int(s.frames_ok),
            "crc_errors": int(s.crc_errors),
            "frames_lost": int(s.frames_lost),
            "samples": self.counters.samples,
        }

    def _on_reconnect(self) -> None:
        # The bytes in flight and the sequence history belong to the old connection
        # (docs/protocol.md §4); the transit delay may differ. The tick unwrapper and the last
        # STATUS uptime stay: they tell whether the board behind the new connection rebooted.
        self.decoder.reset()
        self.clock.reset()
        self._block, self._block_samples = [], 0
        if self.link.up and self._on_connect is not None:
            self._on_connect()

    def _board_restarted(self, why: str) -> None:
        """The board rebooted: its ticks and sequence started over. Start the time base and
        the estimator afresh (the old attitude and drift are stale), once, with one warning."""
        self.counters.board_resets += 1
        self._unwrapper.reset()
        self._board_resets_seen = self._unwrapper.resets
        self.clock.reset()
        self._block, self._block_samples = [], 0
        self.estimator = self._estimator_factory(self.sample_rate_hz)
        self.counters.estimator_resets += 1
        log.warning("board restarted (%s): board time starts over, estimator restarted", why)

    def _apply_pending_config(self) -> None:
        if self._pending_config is None:  # nearly always: no lock taken for each read
            return
        with self._config_lock:
            pending, self._pending_config = self._pending_config, None
        if pending is not None:
            self.calibration, self._estimator_factory = pending
            self._calibrate = FrameCalibrator(self.calibration)
            self.estimator = self._estimator_factory(self.sample_rate_hz)
            self.counters.estimator_resets += 1

    def _process(self, messages: list[Any], arrival: float, restarts: int = 0) -> None:
        """Hand out one feed's messages. ``restarts``: sender restarts the decoder counted in
        this feed (docs/protocol.md §4, rule 3): the STATUS whose uptime went back splits the
        telemetry of the old boot from the new one's."""
        self._apply_pending_config()
        frames: list[Telemetry] = []
        for msg in messages:
            if isinstance(msg, Telemetry):
                frames.append(msg)
            elif isinstance(msg, Ack):
                if self._on_ack is not None:
                    self._on_ack(msg)
            elif isinstance(msg, Status):
                last, self._last_uptime_ms = self._last_uptime_ms, msg.uptime_ms
                if restarts and last is not None and msg.uptime_ms < last:
                    restarts -= 1
                    if frames:
                        self._process_telemetry(frames, arrival)
                        frames = []
                    self._board_restarted(
                        f"STATUS uptime went back from {last / 1e3:.3f} s to "
                        f"{msg.uptime_ms / 1e3:.3f} s"
                    )
                self.board.status = msg
                self.counters.statuses += 1
                if self._on_status is not None:
                    self._on_status(msg)
                if msg.sample_rate_hz > 0 and msg.sample_rate_hz != self.sample_rate_hz:
                    # The board samples at another rate: the estimator is tuned per rate.
                    self.sample_rate_hz = float(msg.sample_rate_hz)
                    self.estimator = self._estimator_factory(self.sample_rate_hz)
                    self.counters.estimator_resets += 1
            elif isinstance(msg, ParamReport):
                self.board.params[int(msg.param)] = msg.value
                self.counters.param_reports += 1
                if self._on_param is not None:
                    self._on_param(msg)
        if frames:
            self._process_telemetry(frames, arrival)

    def _process_telemetry(self, frames: list[Telemetry], arrival: float) -> None:
        started = time.perf_counter()
        if len(frames) == 1:
            samples = frames[0].samples
        else:
            # The frames' bytes joined, not np.concatenate: on a structured dtype that promotes
            # the fields in Python (about 40 times slower, at hundreds of reads a second).
            # Read-only, as decoded: one signature for the kernels.
            samples = np.frombuffer(
                b"".join([f.samples.tobytes() for f in frames]), dtype=frames[0].samples.dtype
            )
        ticks = self._unwrapper.unwrap(samples["ticks"])
        if self._unwrapper.resets != self._board_resets_seen:
            # Ticks went back without a STATUS saying so (it was lost): a reboot all the same.
            self._last_uptime_ms = None  # so the next STATUS does not count it again
            self._board_restarted("its ticks went back")
            ticks = self._unwrapper.unwrap(samples["ticks"])
            if self._unwrapper.resets != self._board_resets_seen:  # both boots in one read
                self._board_resets_seen = self._unwrapper.resets
                return  # 2 ms of samples straddling the reboot: not worth a wrong time base
        t_board = ticks / raw.BOARD_TICK_HZ
        # Only the newest frame of a read bounds the transit delay; older ones were waiting.
        clock = self.clock.observe(float(t_board[-1]), arrival)
        # Calibration.gyro_si, acc_si, encoder_rad and raw.motor_fraction in one jitted pass
        gyro, acc, gimbal, motor = self._calibrate(samples)
        batch = Batch(
            t_board_s=t_board,
            gyro=gyro,
            acc=acc,
            gimbal=gimbal,
            motor=motor,
            status=np.asarray(samples["status"], dtype=np.uint16),
            estimate=None,
            clock=clock,
            arrival_mono=arrival,
            index=self.counters.samples,
        )
        self.counters.samples += len(samples)
        self.counters.batches += 1
        self.latest = batch
        self.last_frame_mono = arrival
        for listener in self._frame_listeners:
            listener.submit(batch)
        self._block.append(batch)
        self._block_samples += len(samples)
        if self._block_samples >= self.update_samples:
            self._estimate_block()
        elapsed_ms = (time.perf_counter() - started) * 1e3
        self.counters.last_process_ms = elapsed_ms
        self.counters.max_process_ms = max(self.counters.max_process_ms, elapsed_ms)

    def _estimate_block(self) -> None:
        parts, self._block, self._block_samples = self._block, [], 0
        first, last = parts[0], parts[-1]

        def cat(name: str) -> NDArray[Any]:
            arrays = [getattr(b, name) for b in parts]
            return arrays[0] if len(arrays) == 1 else np.concatenate(arrays)

        t_board, gyro, acc = cat("t_board_s"), cat("gyro"), cat("acc")
        try:
            estimate = self.estimator.update(t_board, gyro, acc)
        except Exception:
            self.counters.estimator_errors += 1
            if _worth_logging(self.counters.estimator_errors):
                log.exception(
                    "estimator failed (%d times); starting a fresh one",
                    self.counters.estimator_errors,
                )
            self.estimator = self._estimator_factory(self.sample_rate_hz)
            self.counters.estimator_resets += 1
            return
        block = Batch(
            t_board_s=t_board,
            gyro=gyro,
            acc=acc,
            gimbal=cat("gimbal"),
            motor=cat("motor"),
            status=cat("status"),
            estimate=estimate,
            clock=last.clock,
            arrival_mono=last.arrival_mono,
            index=first.index,
        )
        self.counters.estimates += 1
        self.latest_estimated = block
        for listener in self._block_listeners:
            listener.submit(block)

    # --- views ------------------------------------------------------------------------------

    def board_faults(self) -> list[str]:
        status = self.board.status
        if status is None or not status.faults:
            return []
        return [
            f.name for f in Fault if f and f in status.faults and f.name and f is not Fault.NONE
        ]

    def last_frame_age(self, now: float | None = None) -> float | None:
        if self.last_frame_mono is None:
            return None
        return (time.monotonic() if now is None else now) - self.last_frame_mono

    def __repr__(self) -> str:
        return (
            f"Pipeline(link={self.link!r}, samples={self.counters.samples}, "
            f"decoder={self.decoder!r}, clock={self.clock!r})"
        )


def warm_up_kernels(
    estimator_factory: Callable[[float], EstimatorLike], rate_hz: float = 5000.0
) -> None:
    """Run every jitted kernel of the reader's path once, so that none compiles on the data
    path: the decoder's and calibration's, and the estimator's (a fresh instance, thrown away)
    on a still second of samples and then a 50-sample chunk, as the pipeline feeds it. With an
    empty numba cache this takes about 10 s; from the cache, well under one. The container
    image runs it at build time (docker/Dockerfile)."""
    _kernels.warm_up()
    warm_up_estimator(estimator_factory, rate_hz)


def warm_up_estimator(
    estimator_factory: Callable[[float], EstimatorLike], rate_hz: float = 5000.0
) -> None:
    """The estimator's part of :func:`warm_up_kernels` (a kernel-cache child compiles only
    these, the gateway's own kernels being another child's)."""
    n = int(rate_hz) + 51
    t = np.arange(1, n + 1) / rate_hz
    acc = np.tile([0.0, 0.0, 0.0, 0.0, 9.81, 9.81], (n, 1))
    gyro = np.zeros((n, 3))
    estimator = estimator_factory(rate_hz)
    estimator.update(t[:-50], gyro[:-50], acc[:-50])
    estimator.update(t[-50:], gyro[-50:], acc[-50:])


def _worth_logging(count: int) -> bool:
    """Log the first few occurrences, then every hundredth (a flood helps nobody)."""
    return count <= 3 or count % 100 == 0
