"""``stabplat export RECORDING.stabrec [OUT.mcap] [--csv DIR]``: a raw recording, converted.

The recording is played through the gateway's own pipeline (decoder, calibration, clock map,
estimator) as fast as it goes, with lossless sinks attached: :class:`McapSink` for the MCAP
file and :class:`CsvSink` for ``sensors.csv`` (six-accelerometer form) and ``estimate.csv``
(the columns of ``stabplat estimate``), both as docs/formats.md describes them. Every message
carries the time its read was recorded at, not the time of the export.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

import numpy as np

from gateway.errors import LinkEndedError
from gateway.recording import CHUNK_RX, RecordingReader
from gateway.sink import Item, ThreadedSink

__all__ = ["CsvSink", "ExportTransport", "export_recording", "SENSOR_COLUMNS"]

SENSOR_COLUMNS = (
    "t", "gyro_x", "gyro_y", "gyro_z",
    "acc_xp", "acc_xn", "acc_yp", "acc_yn", "acc_zp", "acc_zn",
)  # fmt: skip
_SENSOR_FMT = ["%.7f"] + ["%.9f"] * 3 + ["%.7f"] * 6  # decimals of docs/formats.md


class ExportTransport:
    """A recording as a transport for an export: every read at once, its recorded time kept."""

    def __init__(self, reader: RecordingReader) -> None:
        self._reader = reader
        self.name = f"export:{reader.path}"
        self._start = reader.header.start_unix_s
        self.t_unix = self._start
        self._rest = b""
        self.ended = False

    def read(self, max_bytes: int, timeout: float) -> bytes:
        if self._rest:
            data, self._rest = self._rest[:max_bytes], self._rest[max_bytes:]
            return data
        while True:
            chunk = self._reader.next_chunk()
            if chunk is None:
                self.ended = True
                raise LinkEndedError("recording ended")
            if chunk.kind == CHUNK_RX:
                break
        self.t_unix = self._start + chunk.t_s
        data, self._rest = chunk.data[:max_bytes], chunk.data[max_bytes:]
        return data

    def stamp(self, _arrival_mono: float) -> int:
        """The recorded Unix time of the read being processed, ns (called on the reader)."""
        return int(self.t_unix * 1e9)

    def write(self, data: bytes) -> None:  # a recording takes no commands
        pass

    def close(self) -> None:
        self._reader.close()


class CsvSink(ThreadedSink):
    """``sensors.csv`` from every batch, ``estimate.csv`` from every estimated block."""

    name = "csv"

    def __init__(self, directory: str | os.PathLike[str], **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.directory = Path(directory)
        self._sensors: IO[str] | None = None
        self._estimate: IO[str] | None = None
        self.rows = {"sensors": 0, "estimate": 0}

    def __enter__(self) -> CsvSink:
        from estimator.cli import OUTPUT_COLUMNS

        self.directory.mkdir(parents=True, exist_ok=True)
        self._sensors = (self.directory / "sensors.csv").open("w", encoding="utf-8", newline="")
        self._estimate = (self.directory / "estimate.csv").open("w", encoding="utf-8", newline="")
        self._sensors.write(",".join(SENSOR_COLUMNS) + "\n")
        self._estimate.write(",".join(OUTPUT_COLUMNS) + "\n")
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
        for fh in (self._sensors, self._estimate):
            if fh is not None:
                fh.close()

    def handle(self, item: Item) -> None:
        batch = item.batch
        if batch is None:
            return
        if batch.estimate is None:
            assert self._sensors is not None
            table = np.column_stack([batch.t_board_s, batch.gyro, batch.acc])
            np.savetxt(self._sensors, table, delimiter=",", fmt=_SENSOR_FMT)
            self.rows["sensors"] += len(table)
        else:
            assert self._estimate is not None
            e = batch.estimate
            drift = np.asarray(e.drift, dtype=np.float64).reshape(-1, 3)
            if len(drift) != len(e.t):  # one drift for the block: repeat it per row
                drift = np.repeat(drift[-1:], len(e.t), axis=0)
            table = np.column_stack([e.t, e.q, e.euler_deg, e.sigma_deg, drift])
            np.savetxt(self._estimate, table, delimiter=",", fmt="%.10g")
            self.rows["estimate"] += len(table)


def export_recording(
    recording: str | os.PathLike[str],
    mcap_path: str | os.PathLike[str] | None = None,
    csv_dir: str | os.PathLike[str] | None = None,
    settings_overrides: dict[str, Any] | None = None,
    progress: Callable[[int], None] | None = None,
) -> dict[str, Any]:
    """Convert ``recording``; returns what was written (messages per topic, CSV rows)."""
    import time
    from contextlib import ExitStack

    from gateway.mcap_sink import McapSink
    from gateway.service import Gateway
    from gateway.settings import load_settings

    reader = RecordingReader(recording)  # a bad file fails here, before anything is created
    transport = ExportTransport(reader)
    settings = load_settings(
        {**(settings_overrides or {}), "serial": {"port": f"replay:{recording}?speed=0"}}
    )
    opened: list[ExportTransport] = []

    def factory() -> ExportTransport:
        if opened:
            raise LinkEndedError("recording ended")
        opened.append(transport)
        return transport

    gateway = Gateway(settings, source=(factory, transport.name, None), zenoh=False)
    sinks: list[ThreadedSink] = []
    with ExitStack() as stack:
        if mcap_path is not None:
            mcap = McapSink(mcap_path, gateway, lossless=True, stamp=transport.stamp)
            sinks.append(stack.enter_context(mcap))
        if csv_dir is not None:
            sinks.append(
                stack.enter_context(CsvSink(csv_dir, lossless=True, stamp=transport.stamp))
            )
        for sink in sinks:
            sink.attach(gateway.pipeline, raw=isinstance(sink, McapSink))
        with gateway:
            while not gateway.link.status().ended:
                time.sleep(0.05)
                if progress is not None:
                    progress(reader.offset)
    out: dict[str, Any] = {"recording": str(recording), "truncated": reader.truncated}
    for sink in sinks:
        if isinstance(sink, McapSink):
            out["mcap"] = {"path": str(sink.path), "messages": dict(sink.messages)}
        elif isinstance(sink, CsvSink):
            out["csv"] = {"directory": str(sink.directory), "rows": dict(sink.rows)}
        out.setdefault("dropped", 0)
        out["dropped"] += sink.dropped + sink.errors
    return out
