"""gateway/mcap_writer.py, the MCAP writer's own process: what it is fed comes out as MCAP
(channels, schemas, sequences, log times); bad input still leaves a readable file of what came
before; the sink survives its writer's death and counts it."""

from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import pytest
from mcap.reader import make_reader

from gateway import mcap_writer
from gateway.mcap_sink import McapSink
from gateway.mcap_writer import HEADER, MESSAGE, write_mcap

CHANNELS = [
    {"topic": "/a", "schema_name": "t.A", "schema": json.dumps({"type": "object"})},
    {"topic": "/b", "schema_name": "t.B", "schema": json.dumps({"type": "array"})},
]


def _feed(messages: list[tuple[int, int, bytes]], tail: bytes = b"") -> bytes:
    head = json.dumps({"library": "test", "metadata": {"device": "d"}, "channels": CHANNELS})
    out = [HEADER.pack(len(head)) + head.encode()]
    for index, t_ns, data in messages:
        out.append(MESSAGE.pack(index, t_ns, len(data)) + data)
    return b"".join(out) + tail


def _read(data: bytes) -> list[tuple[str, str, int, int, bytes]]:
    reader = make_reader(io.BytesIO(data))
    return [
        (
            channel.topic,
            schema.name if schema else "",
            message.log_time,
            message.sequence,
            message.data,
        )
        for schema, channel, message in reader.iter_messages(log_time_order=False)
    ]


def test_what_is_fed_comes_out_as_mcap() -> None:
    fed = [(0, 10, b'{"x":1}'), (1, 20, b"[1,2]"), (0, 30, b'{"x":2}'), (1, 30, b"[]")]
    out = io.BytesIO()
    assert write_mcap(io.BytesIO(_feed(fed)), out) == {"/a": 2, "/b": 2}
    assert _read(out.getvalue()) == [
        ("/a", "t.A", 10, 0, b'{"x":1}'),
        ("/b", "t.B", 20, 0, b"[1,2]"),
        ("/a", "t.A", 30, 1, b'{"x":2}'),
        ("/b", "t.B", 30, 1, b"[]"),
    ]


@pytest.mark.parametrize(
    "tail, error",
    [(MESSAGE.pack(0, 40, 100) + b"short", EOFError), (MESSAGE.pack(7, 40, 0), ValueError)],
)
def test_bad_input_leaves_a_readable_file_of_what_came_before(
    tail: bytes, error: type[Exception]
) -> None:
    out = io.BytesIO()
    with pytest.raises(error):
        write_mcap(io.BytesIO(_feed([(0, 10, b"{}")], tail)), out)
    assert [m[:3] for m in _read(out.getvalue())] == [("/a", "t.A", 10)]


def test_the_process_ignores_ctrl_c_and_finishes_at_end_of_input(tmp_path: Path) -> None:
    path = tmp_path / "out.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-P", mcap_writer.__file__, str(path)], stdin=subprocess.PIPE
    )
    assert proc.stdin is not None
    data = _feed([(0, 10, b"{}"), (1, 11, b"[]")])
    proc.stdin.write(data[:-3])
    proc.stdin.flush()
    deadline = time.monotonic() + 30
    while not path.exists():  # it opens the file once it ignores SIGINT
        assert time.monotonic() < deadline and proc.poll() is None
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    proc.stdin.write(data[-3:])
    proc.stdin.close()
    assert proc.wait(timeout=30) == 0
    assert [m[:3] for m in _read(path.read_bytes())] == [("/a", "t.A", 10), ("/b", "t.B", 11)]


def test_the_sink_counts_its_writers_death_and_goes_on(tmp_path: Path) -> None:
    health = SimpleNamespace(model_dump_json=lambda: "{}")  # all a raw item asks of a gateway
    gateway = SimpleNamespace(device="d", health=lambda: health)
    with McapSink(tmp_path / "x.mcap", gateway, lossless=True) as sink:
        sink.submit_raw(b"\x01\x02", 1.0)
        while sink.counters()["handled"] < 1:
            time.sleep(0.01)
        assert sink._proc is not None
        os.kill(sink._proc.pid, signal.SIGKILL)
        sink._proc.wait()
        for i in range(3):  # each wake-up's write finds the pipe closed
            sink.submit_raw(b"%d" % i, 2.0 + i)
            time.sleep(0.1)
    assert sink.writer_errors >= 1
    assert sink.counters()["handled"] == 4  # every item was taken; the sink never stopped
