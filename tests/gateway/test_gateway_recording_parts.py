"""The part number a recorder logs is the one it writes in that part's header (0 first)."""

from __future__ import annotations

import logging
import re
import time
from pathlib import Path

import pytest

from gateway.recording import Recorder, RecordingReader


def test_logged_part_numbers_match_the_headers(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    path = tmp_path / "ring.stabrec"
    caplog.set_level(logging.INFO, logger="gateway")
    with Recorder(path, max_bytes=2000, keep=10) as recorder:
        for _ in range(40):  # 116 bytes per chunk, 16 per part: three parts
            recorder.submit_raw(b"z" * 100, time.monotonic())
    logged = [int(m.group(1)) for r in caplog.records
              if (m := re.search(r"recording raw bytes to .* \(part (\d+)\)", r.getMessage()))]
    assert logged == [0, 1, 2]
    # FILE is the newest part, FILE.1 the one before, ...
    files = [path.with_name(f"{path.name}.{i}") for i in (2, 1)] + [path]
    written = []
    for f in files:
        with RecordingReader(f) as reader:
            written.append(reader.header.metadata["part"])
    assert written == logged
    assert recorder.counters()["parts"] == 3  # a count of parts, not a part number
