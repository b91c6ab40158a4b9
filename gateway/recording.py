"""Recordings of the raw wire bytes: the recorder (``--record``) and the replay source.

A recording holds the bytes exactly as the transport returned them, one chunk per read, each
stamped with the host time of the read, so a replay goes through the same decoder,
calibration and estimator as the live run, paced like it (docs/formats.md, "Recordings").

- :class:`Recorder` is a raw-bytes listener of the pipeline: ``submit_raw`` only enqueues into
  a bounded queue (a full queue drops the read and counts it, and the file gets a GAP chunk
  there); its own thread writes, rotates by size and keeps a bounded number of old parts.
- :class:`RecordingReader` parses a file chunk by chunk (never whole into memory) and raises
  :class:`RecordingError` for anything that is not a valid recording.
- :class:`ReplayTransport` is a transport (``read``/``write``/``close``) over a reader, paced to
  the recorded timing times ``speed``; at the end it raises :class:`LinkEndedError`, so the
  link reports down ("recording ended") and stops retrying. Bytes written to it (commands)
  are dropped and counted: a recording has nobody to send to.

This module never decodes frames and never blocks the pipeline's reader thread.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import queue
import struct
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO
from urllib.parse import parse_qs

from gateway.errors import LinkEndedError, RecordingError
from gateway.transports import Transport

__all__ = [
    "MAGIC",
    "VERSION",
    "REPLAY_PREFIX",
    "CHUNK_RX",
    "CHUNK_GAP",
    "Chunk",
    "RecordingHeader",
    "RecordingReader",
    "Recorder",
    "ReplaySpec",
    "ReplayTransport",
    "parse_replay_port",
    "is_replay_port",
    "open_replay",
    "check_replay",
]

log = logging.getLogger(__name__)

MAGIC = b"STBPREC\x00"
VERSION = 1
REPLAY_PREFIX = "replay:"
# magic, version u16, reserved u16, metadata length u32, start Unix time f64 (s)
_HEADER = struct.Struct("<8sHHId")
# time since the part's start u64 (µs, host monotonic), kind u8, 3 reserved, length u32
_CHUNK = struct.Struct("<QB3xI")
_GAP = struct.Struct("<QQ")  # reads dropped, bytes dropped
CHUNK_RX = 0  # bytes as read from the transport
CHUNK_GAP = 1  # the recorder dropped reads here (its queue was full)
MAX_CHUNK_BYTES = 16 * 1024 * 1024  # a longer chunk means a corrupt file
MAX_METADATA_BYTES = 1024 * 1024


@dataclass(frozen=True, slots=True)
class RecordingHeader:
    version: int
    start_unix_s: float
    metadata: dict[str, Any]
    size: int  # bytes before the first chunk


@dataclass(frozen=True, slots=True)
class Chunk:
    t_s: float  # since the part's start, host monotonic seconds
    kind: int
    data: bytes


def _header_bytes(start_unix_s: float, metadata: dict[str, Any]) -> bytes:
    meta = json.dumps(metadata, sort_keys=True, separators=(",", ":")).encode("utf-8")
    return _HEADER.pack(MAGIC, VERSION, 0, len(meta), start_unix_s) + meta


class RecordingReader:
    """Reads a recording chunk by chunk; raises :class:`RecordingError` on a bad file.

    A last chunk cut short (the recorder was killed mid-write) ends the iteration and sets
    ``truncated``; chunks of unknown kinds are skipped (later versions may add some).
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        try:
            self._fh: BinaryIO = self.path.open("rb")
        except OSError as exc:
            raise RecordingError(f"cannot open recording {self.path}: {exc.strerror}") from exc
        try:
            self.header = self._read_header()
        except BaseException:
            self._fh.close()
            raise
        self.offset = self.header.size
        self.truncated = False
        self.chunks = 0

    def _read_header(self) -> RecordingHeader:
        raw = self._fh.read(_HEADER.size)
        if len(raw) < _HEADER.size or not raw.startswith(MAGIC):
            raise RecordingError(f"{self.path} is not a stabplat recording (bad magic)")
        _, version, _, meta_len, start = _HEADER.unpack(raw)
        if version != VERSION:
            raise RecordingError(
                f"{self.path}: recording format version {version} (this gateway reads {VERSION})"
            )
        if meta_len > MAX_METADATA_BYTES:
            raise RecordingError(f"{self.path}: metadata of {meta_len} bytes: corrupt header")
        meta_raw = self._fh.read(meta_len)
        try:
            metadata = json.loads(meta_raw.decode("utf-8")) if meta_len else {}
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise RecordingError(f"{self.path}: unreadable metadata: {exc}") from exc
        if len(meta_raw) < meta_len or not isinstance(metadata, dict):
            raise RecordingError(f"{self.path}: truncated or invalid metadata")
        return RecordingHeader(VERSION, float(start), metadata, _HEADER.size + meta_len)

    def next_chunk(self) -> Chunk | None:
        """The next chunk, or ``None`` at the end of the file."""
        while True:
            head = self._fh.read(_CHUNK.size)
            if not head:
                return None
            if len(head) < _CHUNK.size:
                self.truncated = True
                return None
            t_us, kind, length = _CHUNK.unpack(head)
            if length > MAX_CHUNK_BYTES:
                raise RecordingError(
                    f"{self.path}: chunk of {length} bytes at offset {self.offset}: corrupt file"
                )
            data = self._fh.read(length)
            if len(data) < length:
                self.truncated = True
                return None
            self.offset += _CHUNK.size + length
            self.chunks += 1
            if kind in (CHUNK_RX, CHUNK_GAP):
                return Chunk(t_us / 1e6, kind, data)

    def __iter__(self) -> Iterator[Chunk]:
        while (chunk := self.next_chunk()) is not None:
            yield chunk

    def close(self) -> None:
        self._fh.close()

    def __enter__(self) -> RecordingReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return (
            f"RecordingReader(path={str(self.path)!r}, offset={self.offset}, chunks={self.chunks})"
        )


# --- the recorder ------------------------------------------------------------------------------


class Recorder:
    """Writes every read of the link to ``path`` without ever blocking the reader.

    ``max_bytes`` (0: no limit) closes a part when it reaches that size and starts the next;
    an existing ``path`` is rotated away at start too. Rotated parts are ``path.1`` (newest)
    to ``path.<keep>`` (oldest); older ones are deleted, so the disk holds at most
    ``(keep + 1) * max_bytes``. Every part has its own header and replays on its own.
    """

    name = "recorder"

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        metadata: dict[str, Any] | None = None,
        max_bytes: int = 0,
        keep: int = 5,
        queue_reads: int = 4096,
        flush_s: float = 1.0,
    ) -> None:
        self.path = Path(path)
        self.metadata = dict(metadata or {})
        self.max_bytes = max_bytes
        self.keep = keep
        self.flush_s = flush_s
        # (arrival time, chunk kind, payload); None stops the writer
        self._queue: queue.Queue[tuple[float, int, bytes] | None] = queue.Queue(queue_reads)
        self._gap_reads = 0  # dropped since the last read that got through (reader thread)
        self._gap_bytes = 0
        self.submitted = 0
        self.dropped = 0
        self.dropped_bytes = 0
        self.written_bytes = 0
        self.written_reads = 0
        self.parts = 0
        self.errors = 0
        self.last_error: str | None = None
        self._fh: BinaryIO | None = None
        self._part_bytes = 0
        self._part_header_bytes = 0
        self._part_start_mono = 0.0
        self._thread: threading.Thread | None = None

    # --- reader thread side (never blocks) ------------------------------------------------------

    def submit_raw(self, data: bytes, arrival_mono: float) -> None:
        self.submitted += 1
        try:
            if self._gap_reads:
                gap = _GAP.pack(self._gap_reads, self._gap_bytes)
                self._queue.put_nowait((arrival_mono, CHUNK_GAP, gap))
                self._gap_reads = self._gap_bytes = 0
            self._queue.put_nowait((arrival_mono, CHUNK_RX, data))
        except queue.Full:
            self.dropped += 1
            self.dropped_bytes += len(data)
            self._gap_reads += 1
            self._gap_bytes += len(data)

    def counters(self) -> dict[str, int]:
        return {
            "submitted": self.submitted,
            "handled": self.written_reads,
            "dropped": self.dropped,
            "dropped_bytes": self.dropped_bytes,
            "written_bytes": self.written_bytes,
            "parts": self.parts,
            "errors": self.errors,
            "queued": self._queue.qsize(),
        }

    # --- lifecycle -------------------------------------------------------------------------------

    def start(self) -> None:
        """Open the first part (raises :class:`RecordingError` when it cannot) and start."""
        self._open_part(time.monotonic())
        self._thread = threading.Thread(target=self._run, name="stabplat-recorder", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Write what is queued, then close the file."""
        if self._thread is not None:
            self._queue.put(None)  # the writer drains the queue, so this waits briefly at most
            self._thread.join(timeout=10.0)
            self._thread = None
        self._close_part()

    def __enter__(self) -> Recorder:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # --- the writer thread -----------------------------------------------------------------------

    def _rotate_names(self) -> None:
        if self.keep <= 0:
            with contextlib.suppress(FileNotFoundError):
                self.path.unlink()
            return
        with contextlib.suppress(FileNotFoundError):
            self.path.with_name(f"{self.path.name}.{self.keep}").unlink()
        for i in range(self.keep - 1, 0, -1):
            with contextlib.suppress(FileNotFoundError):
                src = self.path.with_name(f"{self.path.name}.{i}")
                src.replace(self.path.with_name(f"{self.path.name}.{i + 1}"))
        with contextlib.suppress(FileNotFoundError):
            self.path.replace(self.path.with_name(f"{self.path.name}.1"))

    def _open_part(self, now_mono: float) -> None:
        part = self.parts  # 0 for the first part: the number in the header and in the log
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            if self.path.exists():
                self._rotate_names()
            fh = self.path.open("wb")
            header = _header_bytes(
                time.time() - (time.monotonic() - now_mono),
                {**self.metadata, "part": part},
            )
            fh.write(header)
        except OSError as exc:
            raise RecordingError(f"cannot record to {self.path}: {exc}") from exc
        self._fh, self._part_start_mono = fh, now_mono
        self._part_bytes = self._part_header_bytes = len(header)
        self.parts += 1
        self.written_bytes += len(header)
        log.info("recording raw bytes to %s (part %d)", self.path, part)

    def _close_part(self) -> None:
        fh, self._fh = self._fh, None
        if fh is not None:
            with contextlib.suppress(OSError):
                fh.close()

    def _write_chunk(self, arrival_mono: float, kind: int, data: bytes) -> None:
        full = self.max_bytes and self._part_bytes + _CHUNK.size + len(data) > self.max_bytes
        if full and self._part_bytes > self._part_header_bytes:  # a lone huge chunk still goes in
            self._close_part()
        if self._fh is None:  # rotating, or reopening after a failed open
            self._open_part(arrival_mono)
        assert self._fh is not None
        t_us = max(0, round((arrival_mono - self._part_start_mono) * 1e6))
        record = _CHUNK.pack(t_us, kind, len(data)) + data
        self._fh.write(record)
        self._part_bytes += len(record)
        self.written_bytes += len(record)
        self.written_reads += kind == CHUNK_RX

    def _run(self) -> None:
        next_flush = time.monotonic() + self.flush_s
        while True:
            try:
                item = self._queue.get(timeout=self.flush_s)
            except queue.Empty:
                item = (0.0, -1, b"")
            if item is None:
                break
            try:
                if item[1] >= 0:
                    self._write_chunk(*item)
                if time.monotonic() >= next_flush and self._fh is not None:
                    self._fh.flush()  # a crash loses at most flush_s of recording
                    next_flush = time.monotonic() + self.flush_s
            except (OSError, RecordingError) as exc:  # disk full, file removed: keep running
                self.errors += 1
                self.last_error = str(exc)
                if self.errors <= 3:
                    log.error("recorder: %s", exc)
        if self._fh is not None:
            with contextlib.suppress(OSError):
                self._fh.flush()

    def __repr__(self) -> str:
        return f"Recorder(path={str(self.path)!r}, **{self.counters()})"


# --- replay ------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class ReplaySpec:
    """``replay:FILE[?speed=X]``: speed 1 plays in recorded time, 10 ten times faster, 0 as
    fast as the gateway reads."""

    path: Path
    speed: float = 1.0


def is_replay_port(port: str | None) -> bool:
    return port is not None and port.startswith(REPLAY_PREFIX)


def parse_replay_port(port: str) -> ReplaySpec:
    """Parse ``replay:FILE[?speed=X]``; raises ``ValueError`` with what is wrong."""
    if not is_replay_port(port):
        raise ValueError(f"not a replay source: {port!r} (expected replay:FILE)")
    rest = port[len(REPLAY_PREFIX) :]
    path, _, query = rest.partition("?")
    if not path:
        raise ValueError("replay: needs a file name (replay:FILE[?speed=X])")
    speed = 1.0
    for key, values in parse_qs(query, keep_blank_values=True, strict_parsing=False).items():
        if key != "speed":
            raise ValueError(f"replay: unknown option {key!r} (known: speed)")
        try:
            speed = float(values[-1])
        except ValueError as exc:
            raise ValueError(f"replay: speed must be a number, got {values[-1]!r}") from exc
        if not (speed >= 0 and speed != float("inf")):
            raise ValueError("replay: speed must be >= 0 (0: as fast as possible)")
    return ReplaySpec(Path(path).expanduser(), speed)


class ReplayTransport:
    """A recording as a transport: one recorded read per ``read``, at its recorded time.

    Returning the reads as they were recorded (never merged) gives the pipeline the same
    batches and estimator blocks as the live run, so the attitude comes out the same.
    """

    def __init__(self, reader: RecordingReader, speed: float = 1.0) -> None:
        self._reader = reader
        self.speed = speed
        self.name = f"{REPLAY_PREFIX}{reader.path}"
        self._t0_mono: float | None = None
        self._first_t: float | None = None
        self._pending: Chunk | None = None
        self._rest = b""  # a chunk longer than max_bytes, handed out in parts
        self.gaps = 0
        self.bytes_dropped_out = 0
        self.ended = False

    def _due(self, chunk: Chunk) -> float:
        if self.speed == 0 or self._t0_mono is None or self._first_t is None:
            return 0.0
        return self._t0_mono + (chunk.t_s - self._first_t) / self.speed

    def read(self, max_bytes: int, timeout: float) -> bytes:
        if self._rest:
            data, self._rest = self._rest[:max_bytes], self._rest[max_bytes:]
            return data
        deadline = time.monotonic() + timeout
        while True:
            chunk = self._pending
            if chunk is None:
                try:
                    chunk = self._reader.next_chunk()
                except (RecordingError, OSError, ValueError) as exc:  # corrupt, I/O error, closed
                    self.ended = True
                    raise LinkEndedError(f"recording ended: {exc}") from exc
                if chunk is None:
                    self.ended = True
                    why = " (last chunk truncated)" if self._reader.truncated else ""
                    raise LinkEndedError(f"recording ended{why}")
                if chunk.kind == CHUNK_GAP:
                    reads, lost = _GAP.unpack(chunk.data[: _GAP.size])
                    self.gaps += 1
                    log.warning(
                        "replay: the recorder dropped %d reads (%d bytes) here", reads, lost
                    )
                    continue
                if self._t0_mono is None:
                    self._t0_mono, self._first_t = time.monotonic(), chunk.t_s
            now = time.monotonic()
            due = self._due(chunk)
            if due <= now:
                self._pending = None
                data, self._rest = chunk.data[:max_bytes], chunk.data[max_bytes:]
                return data
            self._pending = chunk
            if now >= deadline:
                return b""
            time.sleep(min(due, deadline) - now)

    def write(self, data: bytes) -> None:
        # Commands are refused before they get here (CommandSender refuses); drop the rest.
        if not self.bytes_dropped_out:
            log.info(
                "replay: %d bytes to the board dropped (a recording takes no commands)", len(data)
            )
        self.bytes_dropped_out += len(data)

    def close(self) -> None:
        self._reader.close()

    def __repr__(self) -> str:
        return (
            f"ReplayTransport(path={str(self._reader.path)!r}, speed={self.speed}, "
            f"offset={self._reader.offset}, chunks={self._reader.chunks}, ended={self.ended})"
        )


def open_replay(port: str) -> Callable[[], Transport]:
    """A transport factory that plays ``replay:FILE[?speed=X]`` once.

    A missing or malformed file, and any open after the end, raise :class:`LinkEndedError`:
    the link then reports down with the reason and stops retrying.
    """
    spec = parse_replay_port(port)
    opened: list[ReplayTransport] = []

    def factory() -> Transport:
        if opened:
            raise LinkEndedError("recording ended")
        try:
            reader = RecordingReader(spec.path)
        except RecordingError as exc:
            raise LinkEndedError(str(exc)) from exc
        opened.append(ReplayTransport(reader, spec.speed))
        return opened[0]

    return factory


def check_replay(port: str) -> RecordingHeader:
    """Validate a replay source before starting (the CLI's clear error); raises ValueError."""
    spec = parse_replay_port(port)
    with RecordingReader(spec.path) as reader:
        return reader.header
