"""MCAP written live and exported, both read back with the mcap reader; Foxglove over a real
WebSocket client; the CSV export against the docs' formats.

One gateway runs the simulator with everything on at once (as ``stabplat run --record FILE
--record-mcap FILE --foxglove HOST:PORT`` wires it), for a couple of seconds.
"""

from __future__ import annotations

import asyncio
import base64
import json
import struct
import time
from collections import Counter
from collections.abc import Iterator
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import websockets
from gateway_helpers import free_port, make_settings, wait_for
from mcap.reader import make_reader

from gateway.cli import build_parser, main
from gateway.export import SENSOR_COLUMNS
from gateway.foxglove_server import SUBPROTOCOL
from gateway.mcap_sink import TOPICS, imu_json, wire_json
from gateway.pipeline import Batch
from gateway.recording import CHUNK_RX, RecordingReader
from gateway.run_cli import _viz_sinks
from gateway.service import Gateway
from gateway.timesync import ClockEstimate

RUN_S = 3.0


class Run:
    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.stabrec = tmp / "run.stabrec"
        self.live_mcap = tmp / "live.mcap"
        self.fox_port = free_port()
        self.frames: list[dict[str, Any]] = []
        self.advertised: list[dict[str, Any]] = []
        self.truth_roll: list[float] = []


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Run]:
    r = Run(tmp_path_factory.mktemp("viz"))
    args = build_parser().parse_args(
        [
            "run",
            "--record-mcap",
            str(r.live_mcap),
            "--foxglove",
            f"127.0.0.1:{r.fox_port}",
        ]
    )
    settings = make_settings(
        r.tmp, device="vizsim", record={"file": str(r.stabrec)}, simulator={"scenario": "ship"}
    )
    with Gateway(settings, zenoh=False) as gw, ExitStack() as stack:
        sinks = [stack.enter_context(attach(gw)) for attach in _viz_sinks(args)]
        wait_for(lambda: gw.attitude() is not None, timeout=60)
        asyncio.run(_foxglove_client(r, gw))
        time.sleep(max(0.0, RUN_S - 1.0))
    r.counters = {s.name: s.counters() for s in sinks}  # type: ignore[attr-defined]
    r.fox_messages = next(dict(s.messages) for s in sinks if s.name == "foxglove")  # type: ignore[attr-defined]
    yield r


async def _foxglove_client(r: Run, gw: Gateway) -> None:
    uri = f"ws://127.0.0.1:{r.fox_port}"
    async with websockets.connect(uri, subprotocols=[SUBPROTOCOL]) as ws:  # type: ignore[list-item]
        assert ws.subprotocol == SUBPROTOCOL
        deadline = time.monotonic() + 20
        by_topic: dict[str, dict[str, Any]] = {}
        while {"/tf", "/attitude"} - set(by_topic):
            assert time.monotonic() < deadline, "no advertise of /tf and /attitude"
            msg = json.loads(await asyncio.wait_for(ws.recv(), 10))
            if msg.get("op") == "advertise":
                r.advertised.extend(msg["channels"])
                by_topic.update({c["topic"]: c for c in msg["channels"]})
        sub = {
            "op": "subscribe",
            "subscriptions": [{"id": 7, "channelId": by_topic["/attitude"]["id"]}],
        }
        await ws.send(json.dumps(sub))
        while len(r.frames) < 10:
            assert time.monotonic() < deadline, f"only {len(r.frames)} attitude messages"
            data = await asyncio.wait_for(ws.recv(), 10)
            if isinstance(data, bytes) and data[0] == 0x01:  # message data
                sub_id, t_ns = struct.unpack_from("<IQ", data, 1)
                assert sub_id == 7
                r.frames.append({"t_ns": t_ns, **json.loads(data[13:])})
                att = gw.attitude()
                assert att is not None
                r.truth_roll.append(att.euler_deg[0])


def _read(path: Path) -> tuple[dict[str, Any], list[tuple[str, int, bytes]]]:
    with path.open("rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None
        channels = {c.topic: (c, summary.schemas[c.schema_id]) for c in summary.channels.values()}
        messages = [
            (channel.topic, message.log_time, message.data)
            for _, channel, message in reader.iter_messages(log_time_order=False)
        ]
    return channels, messages


def _check_mcap(path: Path) -> Counter[str]:
    channels, messages = _read(path)
    assert set(channels) == set(TOPICS)
    for topic, (channel, schema) in channels.items():
        assert channel.message_encoding == "json"
        assert schema.encoding == "jsonschema"
        assert json.loads(schema.data) == TOPICS[topic]
    counts = Counter(topic for topic, _, _ in messages)
    assert set(counts) == set(TOPICS), counts  # every channel has messages
    times = [t for _, t, _ in messages]
    assert times == sorted(times), "messages are not in log-time order in the file"
    for _, _, data in messages:
        json.loads(data)  # every message is JSON
    return counts


def test_live_mcap_has_every_channel_in_time_order(run: Run) -> None:
    counts = _check_mcap(run.live_mcap)
    assert counts["/attitude"] > 5 and counts["/imu"] > 5
    assert counts["/health"] >= 2
    assert sum(counts.values()) == run.counters["mcap"]["messages"]  # type: ignore[attr-defined]
    assert run.counters["mcap"]["dropped"] == 0  # type: ignore[attr-defined]


def test_export_mcap_and_csv_match_the_recording(
    run: Run, capsys: pytest.CaptureFixture[str]
) -> None:
    out_mcap, csv_dir = run.tmp / "export.mcap", run.tmp / "csv"
    assert main(["export", str(run.stabrec), str(out_mcap), "--csv", str(csv_dir)]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["dropped"] == 0
    counts = _check_mcap(out_mcap)
    with RecordingReader(run.stabrec) as reader:
        chunks = [c for c in reader if c.kind == CHUNK_RX]
        start = reader.header.start_unix_s
    assert counts["/wire"] == len(chunks)  # one message per recorded read, nothing lost
    _, messages = _read(out_mcap)
    wires = [(t, json.loads(d)) for topic, t, d in messages if topic == "/wire"]
    assert base64.b64decode(wires[0][1]["data"]) == chunks[0].data[: len(chunks[0].data)]
    # log time is the recorded time of the read, not the time of the export
    assert wires[0][0] == pytest.approx((start + chunks[0].t_s) * 1e9, abs=1e6)
    assert wires[-1][0] == pytest.approx((start + chunks[-1].t_s) * 1e9, abs=1e6)

    imu_samples = sum(
        len(json.loads(d)["t_board_s"]) for topic, _, d in messages if topic == "/imu"
    )
    sensors = np.loadtxt(csv_dir / "sensors.csv", delimiter=",", skiprows=1)
    header = (csv_dir / "sensors.csv").read_text().splitlines()[0]
    assert header == ",".join(SENSOR_COLUMNS)
    assert len(sensors) == imu_samples == result["csv"]["rows"]["sensors"]
    assert np.all(np.diff(sensors[:, 0]) > 0)  # board time increases
    z = sensors[:, 8:10].mean()  # acc_zp, acc_zn: about +g on a ship that rolls a little
    assert 9.0 < z < 10.5
    estimate = np.loadtxt(csv_dir / "estimate.csv", delimiter=",", skiprows=1)
    est_header = (csv_dir / "estimate.csv").read_text().splitlines()[0]
    assert est_header.startswith("t,qw,qx,qy,qz,roll_deg")
    assert len(estimate) == result["csv"]["rows"]["estimate"] > 0
    assert np.allclose(np.linalg.norm(estimate[:, 1:5], axis=1), 1.0, atol=1e-6)


def test_foxglove_client_receives_attitude(run: Run) -> None:
    topics = {c["topic"]: c for c in run.advertised}
    assert {"/tf", "/attitude", "/rates", "/gimbal", "/drift", "/health"} <= set(topics)
    assert topics["/tf"]["schemaName"] == "foxglove.FrameTransform"
    assert topics["/attitude"]["encoding"] == "json"
    assert len(run.frames) >= 10
    for frame, roll in zip(run.frames, run.truth_roll, strict=True):
        assert abs(frame["roll_deg"] - roll) < 2.0  # the gateway's attitude, a moment earlier
        assert frame["sigma_roll_deg"] > 0
    times = [f["t_ns"] for f in run.frames]
    assert times == sorted(times)
    assert abs(times[-1] / 1e9 - time.time()) < 60


def test_foxglove_builds_only_what_a_client_subscribes_to(run: Run) -> None:
    logged = run.fox_messages  # type: ignore[attr-defined]
    assert logged.get("/attitude", 0) >= 10  # the client's subscription
    assert set(logged) == {"/attitude"}, logged  # /tf, /gimbal, ... had no subscriber


def test_mcap_json_is_the_batch_as_stdlib_json_writes_it() -> None:
    rng = np.random.default_rng(3)
    n = 10
    wide = rng.normal(size=(n, 8))
    batch = Batch(
        t_board_s=123.456 + np.arange(n) / 5000.0,
        gyro=wide[:, 1:4],  # a strided view, as a slice of a wider array would be
        acc=9.81 + rng.normal(size=(n, 6)),
        gimbal=rng.uniform(-np.pi, np.pi, size=(n, 3)),
        motor=np.zeros((n, 3)),
        status=np.zeros(n, dtype=np.uint16),
        estimate=None,
        clock=ClockEstimate(offset_s=0.0, drift_ppm=0.0, bins=0),
        arrival_mono=1.0,
        index=4242,
    )
    expected = {
        "index": 4242,
        "t_board_s": batch.t_board_s.tolist(),
        "gyro_radps": batch.gyro.tolist(),
        "acc_mps2": batch.acc.tolist(),
        "gimbal_rad": batch.gimbal.tolist(),
    }
    assert json.loads(imu_json(batch)) == expected  # every float64 exactly
    data = bytes(range(256))
    wire = json.loads(wire_json(1_700_000_000_123_456_789, data))
    assert base64.b64decode(wire["data"]) == data
    assert wire["t_host"] == 1_700_000_000_123_456_789 / 1e9


def test_export_refuses_what_is_not_a_recording(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bogus = tmp_path / "notes.stabrec"
    bogus.write_bytes(b"not a recording at all")
    assert main(["export", str(bogus), str(tmp_path / "out.mcap")]) == 2
    assert "not a stabplat recording" in capsys.readouterr().out
    assert not (tmp_path / "out.mcap").exists()
    assert main(["export", str(bogus)]) == 2  # neither an MCAP nor --csv asked for
