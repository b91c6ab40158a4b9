"""A pipeline consumer with its own thread, for the recorders and viewers outside the gateway.

:class:`ThreadedSink` is both a pipeline listener (``submit(batch)``) and a raw listener
(``submit_raw(data, arrival)``). Both only stamp the item with its time and append it to a
deque, on the reader thread: no lock, no wake-up of another thread. The sink's thread wakes
every ``coalesce_s`` and runs the subclass's ``handle`` on what has gathered, in arrival order,
giving the interpreter lock back between items, so the reader waits for it at most one item's
work (not a whole burst, nor the interpreter's 5 ms switch interval). A live sink's deque drops
its oldest item when full (counted), so the reader never waits; a lossless one (an export from
a file, where nobody is waiting) blocks the reader instead, and wakes the sink for each item.

:class:`gateway.pipeline.QueuedListener` is not reused here: it wakes its thread for every
item (a thousand times a second for a 2 ms link), has no lossless mode, and drops an item to
make room for its stop marker.

It never touches the network or the disk itself; subclasses do, on their own thread.
"""

from __future__ import annotations

import logging
import threading
import time
from abc import ABC, abstractmethod
from collections import deque
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

from gateway.pipeline import Batch

__all__ = ["ThreadedSink", "Item", "attached", "wall_stamp"]

log = logging.getLogger(__name__)


def wall_stamp() -> Callable[[float], int]:
    """Host monotonic seconds -> Unix nanoseconds, with the offset taken now."""
    offset = time.time() - time.monotonic()
    return lambda mono: int((mono + offset) * 1e9)


@dataclass(frozen=True, slots=True)
class Item:
    """What a sink's thread gets: a batch or one raw read, and its Unix time in ns."""

    t_ns: int
    batch: Batch | None = None
    raw: bytes | None = None


class ThreadedSink(ABC):
    """Append on the reader thread, ``handle(item)`` on the sink's own thread."""

    name = "sink"

    def __init__(
        self,
        *,
        maxsize: int = 4096,
        lossless: bool = False,
        stamp: Callable[[float], int] | None = None,
        coalesce_s: float = 0.0,
    ) -> None:
        self._lossless = lossless
        # Lossy: a full deque drops its oldest on append. Lossless: a free slot is taken first.
        self._items: deque[Item] = deque(maxlen=None if lossless else maxsize)
        self._maxsize = maxsize
        self._space = threading.Semaphore(maxsize)
        # Wake at most every coalesce_s and take what has gathered since: a sink woken for
        # every 2 ms read would contend with the reader for the GIL a thousand times a second.
        self.coalesce_s = 0.0 if lossless else coalesce_s
        self._ready = threading.Event()  # set per item only when not coalescing
        self._stopping = threading.Event()
        self.stamp = stamp or wall_stamp()
        self.submitted = 0
        self.handled = 0
        self.dropped = 0
        self.errors = 0
        self._last_ns = 0
        self._thread: threading.Thread | None = None

    # --- the reader thread ------------------------------------------------------------------

    def wants(self, batch: Batch) -> bool:
        """Asked on the reader thread: queue this batch? (a sink that needs one in ten)."""
        return True

    def submit(self, batch: Batch) -> None:
        if self.wants(batch):
            self._put(Item(self.stamp(batch.arrival_mono), batch=batch))

    def submit_raw(self, data: bytes, arrival_mono: float) -> None:
        self._put(Item(self.stamp(arrival_mono), raw=bytes(data)))

    def _put(self, item: Item) -> None:
        self.submitted += 1
        if self._lossless:
            self._space.acquire()  # blocks while maxsize items wait
        elif len(self._items) >= self._maxsize:
            self.dropped += 1  # the append below pushes the oldest out
        self._items.append(item)
        if not self.coalesce_s:
            self._ready.set()

    # --- the sink's thread --------------------------------------------------------------------

    @abstractmethod
    def handle(self, item: Item) -> None:
        """Write one item (on the sink's own thread); each sink says what writing is."""

    def flush(self) -> None:
        """After each wake-up's items (on the sink's thread): hand on what they made."""
        return None  # most sinks write as they handle

    def log_time(self, t_ns: int) -> int:
        """``t_ns``, never before the last one handed out (messages stay in time order)."""
        self._last_ns = max(self._last_ns, t_ns)
        return self._last_ns

    def _run(self) -> None:
        while True:
            if self.coalesce_s:
                self._stopping.wait(self.coalesce_s)
            else:
                self._ready.wait()
                self._ready.clear()
            self._drain()
            try:
                self.flush()
            except Exception:  # as for an item: the sink goes on
                self.errors += 1
                log.exception("%s failed to flush", self.name)
            if self._stopping.is_set() and not self._items:
                return

    def _drain(self) -> None:
        while self._items:
            item = self._items.popleft()
            if self._lossless:
                self._space.release()
            try:
                self.handle(item)
                self.handled += 1
            except Exception:  # one bad item must not stop the sink
                self.errors += 1
                if self.errors <= 5:
                    log.exception("%s failed on an item", self.name)
            if self.coalesce_s:
                time.sleep(0)  # let a waiting reader take the GIL between items

    def start(self) -> None:
        self._stopping.clear()
        self._thread = threading.Thread(target=self._run, name=f"stabplat-{self.name}", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Handle everything queued, then stop the thread."""
        if self._thread is None:
            return
        self._stopping.set()
        self._ready.set()
        self._thread.join()
        self._thread = None

    def attach(self, pipeline: Any, raw: bool = True) -> None:
        """Become a listener of ``pipeline`` (and of its raw reads)."""
        pipeline.add_listener(self)
        if raw:
            pipeline.add_raw_listener(self)

    def counters(self) -> dict[str, int]:
        return {
            "submitted": self.submitted,
            "handled": self.handled,
            "dropped": self.dropped,
            "errors": self.errors,
            "queued": len(self._items),
        }

    def __repr__(self) -> str:
        return f"{type(self).__name__}(**{self.counters()})"


@contextmanager
def attached(sink: Any, gateway: Any, raw: bool = True) -> Iterator[Any]:
    """Enter ``sink`` and make it a listener of the running gateway's pipeline."""
    with sink:
        sink.attach(gateway.pipeline, raw=raw)
        yield sink
