"""A port that comes back under another name: real ptys whose device name changes.

``--port`` may be a pattern (``/dev/ttyUSB*``), resolved again on every reconnect; the ptys
stand in for a USB adapter that is unplugged and re-enumerated as the next ``ttyUSBn``.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from gateway_helpers import make_settings, wait_for
from gateway_pty import PtyRelay

from gateway.errors import LinkOpenError
from gateway.service import Gateway
from gateway.transports import open_serial, resolve_port
from simulator.board import Board


def test_a_glob_finds_the_device_again_under_its_new_name(tmp_path: Path) -> None:
    board = Board(scenario="static", seed=3)
    with PtyRelay(board, tmp_path / "ttyUSB0") as relay:
        first = os.path.realpath(relay.path)
        settings = make_settings(
            tmp_path, serial={"port": str(tmp_path / "ttyUSB*"), "reconnect_max_s": 0.3}
        )
        with Gateway(settings, zenoh=False) as gw:
            wait_for(lambda: gw.pipeline.counters.batches > 10, timeout=30)
            relay.unplug()
            wait_for(lambda: not gw.link.up, timeout=10)
            spare = os.openpty()  # takes the number just freed: the next pty gets another
            try:
                relay.path = tmp_path / "ttyUSB1"
                relay.replug()
                second = os.path.realpath(relay.path)
                assert second != first and not (tmp_path / "ttyUSB0").exists()
                wait_for(lambda: gw.link.up and gw.link.connects == 2, timeout=10)
                batches = gw.pipeline.counters.batches
                wait_for(lambda: gw.pipeline.counters.batches > batches + 10, timeout=10)
            finally:
                for fd in spare:
                    os.close(fd)
            assert gw.link.status().disconnects == 1


def test_a_pattern_that_matches_nothing_says_so_and_plain_names_pass_through(
    tmp_path: Path,
) -> None:
    pattern = str(tmp_path / "ttyACM*")
    with pytest.raises(LinkOpenError, match="no device matches"):
        open_serial(pattern, 115200, True)()
    for name in ("ttyACM1", "ttyACM0", "other"):
        (tmp_path / name).touch()
    assert resolve_port(pattern) == [str(tmp_path / "ttyACM0"), str(tmp_path / "ttyACM1")]
    stable = "/dev/serial/by-id/usb-FTDI_FT232R-if00-port0"
    assert resolve_port(stable) == [stable]  # a symlink: opening it follows it
    assert resolve_port("socket://127.0.0.1:7000") == ["socket://127.0.0.1:7000"]
