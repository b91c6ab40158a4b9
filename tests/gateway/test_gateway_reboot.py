"""A board that rebooted while the link was down (issue #14 item 5, docs/protocol.md §4).

The pipeline reads a real simulated board through the reconnecting Link; the link drops, and
the next connection reaches a freshly powered-up board (ticks, seq and uptime from zero). The
reboot must be seen, counted once in ``board_resets``, logged once as a warning, and handled
by a fresh estimator: no traceback, no estimator error, no frame counted lost.
"""

from __future__ import annotations

import logging
import time

import pytest

from estimator import make_estimator
from gateway.pipeline import EstimatorLike, Pipeline
from gateway.transports import Link, SimulatorTransport, Transport
from protocol import Calibration
from simulator import Board, InProcessLink

RATE_HZ = 5000


def _estimator(rate_hz: float) -> EstimatorLike:
    return make_estimator(rate_hz=rate_hz)  # type: ignore[no-any-return]


def _wait(predicate: object, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():  # type: ignore[operator]
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.02)


def test_a_rebooted_board_is_detected_counted_and_handled(caplog: pytest.LogCaptureFixture) -> None:
    links: list[InProcessLink] = []
    boards: list[Board] = []

    def connect() -> Transport:
        # Every connection reaches a board that has just powered up: a reboot per reconnect.
        boards.append(Board("static", seed=len(boards)))
        links.append(InProcessLink(boards[-1], realtime=False, chunk_samples=250))
        return SimulatorTransport(links[-1])

    link = Link(connect, "sim", min_backoff_s=0.01, max_backoff_s=0.05)
    pipeline = Pipeline(
        link, calibration=Calibration.nominal(), estimator_factory=_estimator, update_samples=50
    )
    caplog.set_level(logging.INFO)
    with link, pipeline:
        _wait(lambda: pipeline.counters.samples >= 2 * RATE_HZ and pipeline.counters.estimates)
        before = pipeline.counters.samples
        links[0].close()  # the port vanishes; the next connection is the rebooted board
        _wait(lambda: len(links) == 2 and pipeline.counters.samples >= before + RATE_HZ)
        estimates = pipeline.counters.estimates
        _wait(lambda: pipeline.counters.estimates > estimates + 10)
        latest = pipeline.latest_estimated
        new_boot_s = boards[1].time_s
    counters = pipeline.counters
    assert counters.board_resets == 1
    assert counters.estimator_errors == 0
    assert boards[0].time_s >= 2.0
    assert latest is not None and 0.0 < latest.t_board_s[-1] <= new_boot_s  # the new boot's time
    stats = pipeline.decoder.stats
    assert stats.frames_lost == 0 and stats.sender_restarts == 1
    errors = [r for r in caplog.records if r.levelno >= logging.ERROR or r.exc_info]
    assert errors == []
    reboots = [r for r in caplog.records if "board restarted" in r.getMessage()]
    assert len(reboots) == 1 and reboots[0].levelno == logging.WARNING


def test_a_board_that_keeps_running_across_a_reconnect_is_no_reboot() -> None:
    board = Board("static", seed=5)
    links: list[InProcessLink] = []

    def connect() -> Transport:
        link = InProcessLink(board, realtime=False, chunk_samples=250)
        links.append(link)
        return SimulatorTransport(link)

    link = Link(connect, "sim", min_backoff_s=0.01, max_backoff_s=0.05)
    pipeline = Pipeline(link, calibration=Calibration.nominal(), estimator_factory=_estimator)
    with link, pipeline:
        _wait(lambda: pipeline.counters.samples >= RATE_HZ)
        before = pipeline.counters.samples
        links[0].close()
        _wait(lambda: len(links) == 2 and pipeline.counters.samples >= before + RATE_HZ)
    assert pipeline.counters.board_resets == 0
    assert pipeline.counters.estimator_errors == 0
    # Frames lost while the link was down are not counted: the history starts again.
    assert pipeline.decoder.stats.frames_lost == 0
    assert pipeline.decoder.stats.sender_restarts == 0
