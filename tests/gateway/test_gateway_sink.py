"""gateway.sink.ThreadedSink: order kept, drop-oldest counted when lossy, nothing lost when
lossless, log times never decreasing, one bad item does not stop the sink."""

from __future__ import annotations

import threading

from gateway.sink import Item, ThreadedSink


class Collect(ThreadedSink):
    name = "collect"

    def __init__(self, gate: threading.Event | None = None, **kwargs: object) -> None:
        super().__init__(stamp=lambda mono: int(mono * 1e9), **kwargs)  # type: ignore[arg-type]
        self.gate = gate
        self.seen: list[bytes] = []
        self.times: list[int] = []

    def handle(self, item: Item) -> None:
        if self.gate is not None:
            self.gate.wait(5)
        assert item.raw is not None
        if item.raw == b"bad":
            raise ValueError("a bad item")
        self.seen.append(item.raw)
        self.times.append(self.log_time(item.t_ns))


def test_lossy_sink_drops_the_oldest_and_counts_them() -> None:
    gate = threading.Event()
    sink = Collect(gate, maxsize=4)
    sink.start()
    sink.submit_raw(b"first", 1.0)  # taken by the thread, which then waits at the gate
    while sink.counters()["queued"]:
        pass
    for i in range(10):
        sink.submit_raw(b"%d" % i, 2.0 + i)
    assert sink.dropped == 6
    gate.set()
    sink.stop()
    assert sink.seen == [b"first", b"6", b"7", b"8", b"9"]
    assert sink.counters() == {
        "submitted": 11, "handled": 5, "dropped": 6, "errors": 0, "queued": 0,
    }  # fmt: skip


def test_lossless_sink_keeps_everything_in_order_and_times_never_go_back() -> None:
    sink = Collect(maxsize=2, lossless=True)
    sink.start()
    for i, t in enumerate([1.0, 3.0, 2.0, 4.0] * 25):
        sink.submit_raw(b"%d" % i, t)  # blocks while the queue is full: nothing is dropped
    sink.submit_raw(b"bad", 5.0)
    sink.submit_raw(b"after", 6.0)
    sink.stop()
    assert sink.dropped == 0 and sink.errors == 1
    assert sink.seen == [b"%d" % i for i in range(100)] + [b"after"]
    assert sink.times == sorted(sink.times)  # 2.0 after 3.0 is written at 3.0


def test_coalescing_sink_handles_a_burst_in_one_wake_up() -> None:
    sink = Collect(coalesce_s=0.2)
    sink.start()
    for i in range(50):
        sink.submit_raw(b"%d" % i, float(i))
    sink.stop()
    assert sink.seen == [b"%d" % i for i in range(50)]
