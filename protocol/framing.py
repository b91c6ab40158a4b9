"""Frames on a byte stream: the sans-I/O `Encoder` and `Decoder` (docs/protocol.md, "Framing").

The decoder is fed bytes in chunks of any size and returns the messages completed by them, in
wire order. It never raises on any input, keeps at most one frame's worth of bytes between
calls, and resynchronises by itself: after a false start (bad CRC, oversize length) it rescans
from the byte after that start, so a good frame hidden behind garbage is never lost. This module
must never touch a port, a socket or a clock.
"""

from __future__ import annotations

import binascii
import struct
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace

import numpy as np
import numpy.typing as npt

from protocol.errors import EncodeError
from protocol.messages import (
    STATUS_MODE_MASK,
    STATUS_MODE_SHIFT,
    BoardMode,
    Message,
    MsgType,
    NackReason,
    Rejected,
    Telemetry,
)
from protocol.raw import DEFAULT_BATCH
from protocol.wire import (
    BATCH_HEADER_SIZE,
    CRC_INIT,
    CRC_SIZE,
    HEADER_SIZE,
    MAX_PAYLOAD,
    PAYLOAD_DECODERS,
    PAYLOAD_SIZE,
    PROTOCOL_VERSION,
    SAMPLE_WIRE_SIZE,
    STATUS_UPTIME_OFFSET,
    SYNC,
    encode_payload,
    encode_telemetry_frames,
    unpack_telemetry,
)

__all__ = [
    "Decoder",
    "DecoderStats",
    "Encoder",
    "RunChecker",
    "TelemetryUnpacker",
    "encode_frame",
]

_HEADER = struct.Struct("<BBHH")  # after the sync: version, type, seq, length
_CRC = struct.Struct("<H")
_SYNC0 = SYNC[0]
_TELEMETRY = int(MsgType.TELEMETRY)
_STATUS = int(MsgType.STATUS)
_MODE_BITS = STATUS_MODE_MASK  # in the low byte of batch_status
_MAX_MODE_BITS = int(max(BoardMode)) << STATUS_MODE_SHIFT
# telemetry payload length -> samples (only whole, positive numbers of samples)
_BATCH_OF_LENGTH = {
    BATCH_HEADER_SIZE + SAMPLE_WIRE_SIZE * n: n
    for n in range(1, (MAX_PAYLOAD - BATCH_HEADER_SIZE) // SAMPLE_WIRE_SIZE + 1)
}
_STATUS_SIZE = PAYLOAD_SIZE[MsgType.STATUS]
_FRAMING = HEADER_SIZE + CRC_SIZE
_RUN_MIN = 2  # frames: below this the frame-by-frame loop is as quick as checking a run
unpack_uptime = struct.Struct("<I").unpack_from
# The reorder window of docs/protocol.md §4: bit k set = seq (newest - k) received or accounted.
_WINDOW = 32
_WINDOW_FULL = (1 << _WINDOW) - 1
_WINDOW_TOP = 1 << (_WINDOW - 1)
_RECEIVER_TYPES: dict[str, frozenset[int]] = {
    "any": frozenset(int(t) for t in MsgType),
    "host": frozenset(int(t) for t in MsgType if t < 0x80),
    "board": frozenset(int(t) for t in MsgType if t >= 0x80),
}
# Telemetry objects are made 500 times a second per link and 400x that in replay; filling the
# slots directly skips the frozen dataclass __init__ (~0.5 us, a tenth of the per-frame cost).
# The object is the same as Telemetry(samples, seq) would make.
_new_telemetry = object.__new__
_set_samples = vars(Telemetry)["samples"].__set__
_set_seq = vars(Telemetry)["seq"].__set__

# unpack(buffer, frames, batch, offset, stride) -> (frames, batch) SAMPLE_DTYPE, read-only
TelemetryUnpacker = Callable[[bytes, int, int, int, int], npt.NDArray[np.void]]
# check_run(buffer, start, payload length, seq) -> how many frames from `start` on, back to
# back, are telemetry frames that the frame-by-frame rules would each take as the next frame
# with nothing else happening: sync, this version, the telemetry type, a payload of `length`,
# the numbers `seq`, `seq + 1`, ..., a good CRC, a defined mode, a period unless one sample,
# and a last byte that is not 0xA5 (rule 4 resumes the search on it).
RunChecker = Callable[[bytes, int, int, int], int]


def encode_frame(msg: Message, seq: int) -> bytes:
    """One complete frame for `msg` with sequence number `seq` (0..65535).

    Raises EncodeError if the message cannot be represented on the wire.
    """
    if not 0 <= seq <= 0xFFFF:
        raise EncodeError(f"sequence number {seq} outside 0..65535")
    msg_type, payload = encode_payload(msg)
    if len(payload) > MAX_PAYLOAD:
        raise EncodeError(f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD}")
    body = _HEADER.pack(PROTOCOL_VERSION, msg_type, seq, len(payload)) + payload
    return SYNC + body + _CRC.pack(binascii.crc_hqx(body, CRC_INIT))


class Encoder:
    """Turns messages into frames, numbering them with its own 16-bit sequence counter.

    One encoder per sending end of a link: every frame it makes, of any type, takes the next
    number (wrapping 65535 -> 0). `last_seq` is the number of the latest frame (None before the
    first), which is what the board's Ack will quote for a command. `msg.seq` is ignored.
    """

    __slots__ = ("_next_seq", "last_seq")

    def __init__(self, start_seq: int = 0) -> None:
        self._next_seq = start_seq & 0xFFFF
        self.last_seq: int | None = None

    @property
    def next_seq(self) -> int:
        return self._next_seq

    def encode(self, msg: Message) -> bytes:
        """msg -> frame bytes. Raises EncodeError (and uses no number) if unrepresentable."""
        frame = encode_frame(msg, self._next_seq)
        self.last_seq = self._next_seq
        self._next_seq = (self._next_seq + 1) & 0xFFFF
        return frame

    def encode_telemetry(self, samples: npt.NDArray[np.void], batch: int = DEFAULT_BATCH) -> bytes:
        """A block of samples, (frames * batch,) SAMPLE_DTYPE -> that many telemetry frames,
        numbered on; the same bytes as one `encode(Telemetry(...))` per batch, vectorised
        (the simulator's path when it runs faster than real time)."""
        data = encode_telemetry_frames(samples, batch, self._next_seq)
        frames = len(samples) // batch
        if frames:
            self.last_seq = (self._next_seq + frames - 1) & 0xFFFF
            self._next_seq = (self._next_seq + frames) & 0xFFFF
        return data

    def __repr__(self) -> str:
        return f"Encoder(next_seq={self._next_seq}, last_seq={self.last_seq})"


@dataclass(slots=True)
class DecoderStats:
    """Counters of a Decoder since it was made; docs/protocol.md §5.1 defines each exactly.

    bytes_received: every byte fed. frames_ok: frames with a good CRC decoded into a message
    (the messages returned, `Rejected` excepted). crc_errors: complete candidate frames whose
    CRC failed. bytes_skipped: bytes that left the buffer without being part of a frame with a
    good CRC (before a sync, the 0xA5 of a false start, what flush() and reset() discard).
    oversize: headers whose length exceeded the maximum. unknown_type, bad_payload,
    bad_version: frames with a good CRC that could not be decoded (each counted once, by the
    first check that fails: version, then type, then payload).
    Sequence accounting (§4): frames_lost: numbers that left the reorder window unreceived;
    frames_duplicate: a number received twice; frames_reordered: a number received late but
    within the window; seq_resyncs: a number that jumped back beyond the window (history
    restarted, nothing counted lost); sender_restarts: a STATUS whose uptime_ms went back.
    """

    bytes_received: int = 0
    frames_ok: int = 0
    crc_errors: int = 0
    bytes_skipped: int = 0
    frames_lost: int = 0
    oversize: int = 0
    unknown_type: int = 0
    bad_payload: int = 0
    bad_version: int = 0
    frames_duplicate: int = 0
    frames_reordered: int = 0
    seq_resyncs: int = 0
    sender_restarts: int = 0

    def as_dict(self) -> dict[str, int]:
        return asdict(self)

    def copy(self) -> DecoderStats:
        return replace(self)


class Decoder:
    """Sans-I/O frame decoder: `feed(chunk) -> list[Message]`, in wire order.

    Never raises on input. Keeps fewer than MAX_FRAME bytes between calls. Decoded messages
    carry the frame's seq; telemetry samples are read-only views. With `report_rejected=True`
    (the board side) frames with a good CRC that cannot be decoded come back as `Rejected`, so
    each command can be NACKed; otherwise they are only counted.

    `receiver` is the end this decoder sits at: "host" decodes only board -> host types,
    "board" only host -> board types (a known type travelling the wrong way counts as
    `unknown_type`, docs/protocol.md §6); "any" (the default, for tools) decodes both.

    `unpack` turns runs of telemetry payloads into samples; by default `wire.unpack_telemetry`
    (numpy). `check_run`, if given, tells how many good telemetry frames follow one another
    from a frame that continues the sequence (`RunChecker` says what it must check); the
    decoder then takes that many in one step, with the sequence accounting and counters of
    frame by frame, and anything else one frame at a time. In Python the frame-by-frame loop
    is as quick as any such check, so the default is none; a host that decodes 500 frames a
    second passes compiled ones with the same signatures and results (the gateway does:
    `gateway/_kernels.py`). The framing rules and the sequence accounting stay here either
    way.
    """

    __slots__ = (
        "_buf",
        "_floor",
        "_last_uptime",
        "_max_payload",
        "_next_seq",
        "_report_rejected",
        "_types",
        "_check_run",
        "_unpack",
        "_window",
        "stats",
    )

    def __init__(
        self,
        *,
        report_rejected: bool = False,
        max_payload: int = MAX_PAYLOAD,
        unpack: TelemetryUnpacker = unpack_telemetry,
        check_run: RunChecker | None = None,
        receiver: str = "any",
    ) -> None:
        if not 0 < max_payload <= MAX_PAYLOAD:
            raise ValueError(f"max_payload must be in 1..{MAX_PAYLOAD}")
        if receiver not in _RECEIVER_TYPES:
            raise ValueError(f"receiver must be one of {sorted(_RECEIVER_TYPES)}")
        self._unpack = unpack
        self._check_run = check_run
        self._buf = b""
        self._floor = 0  # bytes at the buffer's head already counted in a good frame (0 or 1)
        self._next_seq = -1  # the seq that continues the sequence; -1: no history
        self._window = _WINDOW_FULL
        self._last_uptime: int | None = None
        self._report_rejected = report_rejected
        self._max_payload = max_payload
        self._types = _RECEIVER_TYPES[receiver]
        self.stats = DecoderStats()

    @property
    def pending(self) -> int:
        """Bytes held back, waiting for the rest of a frame (< MAX_FRAME)."""
        return len(self._buf)

    def reset(self) -> None:
        """The link was reopened: discard the buffered bytes (counted in bytes_skipped) and
        the sequence history (numbers still missing in the window count as lost). Counters
        and the last STATUS uptime stay, so a board that restarted while the link was down
        is still recognised (docs/protocol.md §4)."""
        self.stats.bytes_skipped += len(self._buf) - self._floor
        self._buf = b""
        self._floor = 0
        self._close_window()
        self._next_seq = -1

    def feed(self, data: bytes | bytearray | memoryview) -> list[Message]:
        """Add received bytes; return every message they complete, in wire order."""
        chunk = bytes(data)
        self.stats.bytes_received += len(chunk)
        return self._consume(self._buf + chunk if self._buf else chunk)

    def flush(self) -> list[Message]:
        """End of stream: give up on the incomplete frame at the head of the buffer and
        decode any complete frames behind it; then count the numbers still missing from the
        reorder window as lost. The buffer is empty afterwards."""
        out: list[Message] = []
        while self._buf:
            if self._floor:
                self._floor -= 1
            else:
                self.stats.bytes_skipped += 1
            out += self._consume(self._buf[1:])
        self._close_window()
        return out

    # --- sequence accounting (docs/protocol.md §4) ---------------------------------------------

    def _close_window(self) -> None:
        """Count the numbers the window still misses as lost, and mark them accounted."""
        self.stats.frames_lost += _WINDOW - self._window.bit_count()
        self._window = _WINDOW_FULL

    def _sequence(self, seq: int, uptime: int | None) -> None:
        """§4 for one frame with a good CRC that is not simply the next number (or that is a
        STATUS, whose uptime_ms is `uptime`; None for other frames)."""
        stats = self.stats
        expected = self._next_seq
        if expected >= 0:
            behind = (expected - 1 - seq) & 0xFFFF  # 0: the newest number again
            if behind < _WINDOW:
                bit = 1 << behind
                if self._window & bit:
                    stats.frames_duplicate += 1
                else:
                    stats.frames_reordered += 1
                    self._window |= bit
                return  # late frames never move the window nor carry a restart
        if uptime is not None:
            last, self._last_uptime = self._last_uptime, uptime
            if last is not None and uptime < last:  # the sender restarted
                stats.sender_restarts += 1
                expected = -1
        if expected < 0:  # no history: this frame starts it
            self._close_window()
        else:
            ahead = (seq - expected + 1) & 0xFFFF
            if ahead < 0x8000:  # forward: numbers leaving the window unreceived are lost
                if ahead >= _WINDOW:
                    stats.frames_lost += _WINDOW - self._window.bit_count() + ahead - _WINDOW
                    self._window = 1
                else:
                    gone = self._window >> (_WINDOW - ahead)
                    stats.frames_lost += ahead - gone.bit_count()
                    self._window = ((self._window << ahead) | 1) & _WINDOW_FULL
                self._next_seq = (seq + 1) & 0xFFFF
                return
            stats.seq_resyncs += 1  # far behind: not a reorder; the history starts again
            self._close_window()
        self._window = _WINDOW_FULL
        self._next_seq = (seq + 1) & 0xFFFF

    # --- framing (docs/protocol.md §5) ------------------------------------------------------------

    def _consume(self, buf: bytes) -> list[Message]:
        out: list[Message | None] = []
        # (index in out, seq, payload start, batch, frames back to back from there)
        telemetry: list[tuple[int, int, int, int, int]] = []
        stats = self.stats
        find = buf.find
        view = memoryview(buf)
        unpack_header = _HEADER.unpack_from
        unpack_crc = _CRC.unpack_from
        crc_hqx = binascii.crc_hqx
        max_payload = self._max_payload
        types = self._types
        check_run = self._check_run
        floor = self._floor  # buf[:floor] is the last byte of a good frame: never "skipped"
        expected = self._next_seq
        window = self._window
        size = len(buf)
        pos = 0
        skipped = crc_errors = oversize = lost = 0
        rejected: list[tuple[int, int, int, NackReason]] = []  # (index in out, type, seq, why)

        while True:
            start = find(SYNC, pos)
            if start < 0:
                # Keep a trailing first sync byte: it may start a frame.
                keep = size - 1 if size > pos and buf[-1] == _SYNC0 else size
                if keep > pos:
                    skipped += keep - pos - (pos < floor)
                pos = keep
                break
            if start > pos:
                skipped += start - pos - (pos < floor)
            pos = start
            if size - start < HEADER_SIZE:
                break
            version, msg_type, seq, length = unpack_header(buf, start + 2)
            if length > max_payload:
                oversize += 1
                skipped += start >= floor
                pos = start + 1
                continue
            if (
                check_run is not None
                and seq == expected
                and msg_type == _TELEMETRY
                and version == PROTOCOL_VERSION
                and msg_type in types
                and length in _BATCH_OF_LENGTH
                and size - start >= _RUN_MIN * (length + _FRAMING)
            ):
                run = check_run(buf, start, length, seq)
                if run:  # `run` good telemetry frames back to back, numbered on from `seq`
                    gone = window >> (_WINDOW - run) if run < _WINDOW else window
                    lost += min(run, _WINDOW) - gone.bit_count()
                    window = ((window << run) | ((1 << run) - 1)) & _WINDOW_FULL
                    expected = (seq + run) & 0xFFFF
                    telemetry.append(
                        (len(out), seq, start + HEADER_SIZE, _BATCH_OF_LENGTH[length], run)
                    )
                    out.extend([None] * run)
                    pos = start + run * (length + _FRAMING)
                    continue
            end = start + HEADER_SIZE + length + CRC_SIZE
            if end > size:
                break
            body_end = end - CRC_SIZE
            if crc_hqx(view[start + 2 : body_end], CRC_INIT) != unpack_crc(buf, body_end)[0]:
                crc_errors += 1
                skipped += start >= floor
                pos = start + 1  # rescan from the byte after the false start
                continue
            # A frame with a good CRC: it counts in the sequence whatever its contents.
            if seq == expected and msg_type != _STATUS:
                if window < _WINDOW_TOP:  # the number leaving the window never came
                    lost += 1
                window = ((window << 1) | 1) & _WINDOW_FULL
                expected = (seq + 1) & 0xFFFF
            else:
                uptime = None
                if msg_type == _STATUS and length == _STATUS_SIZE and version == PROTOCOL_VERSION:
                    uptime = unpack_uptime(buf, start + HEADER_SIZE + STATUS_UPTIME_OFFSET)[0]
                self._next_seq, self._window = expected, window
                self._sequence(seq, uptime)
                expected, window = self._next_seq, self._window
            # §5 rule 4: a frame that lost its last byte takes the next frame's 0xA5 as its
            # own; so when the last byte is 0xA5 the search resumes on it (counted once).
            if buf[end - 1] == _SYNC0:
                pos, floor = end - 1, end
            else:
                pos = end
            payload_start = start + HEADER_SIZE
            if version != PROTOCOL_VERSION:
                rejected.append((len(out), msg_type, seq, NackReason.BAD_VERSION))
                out.append(None)
                continue
            if msg_type not in types:
                rejected.append((len(out), msg_type, seq, NackReason.UNKNOWN_TYPE))
                out.append(None)
                continue
            if msg_type == _TELEMETRY:
                batch = _BATCH_OF_LENGTH.get(length, 0)
                if not batch:
                    rejected.append((len(out), msg_type, seq, NackReason.BAD_LENGTH))
                elif buf[payload_start + 6] & _MODE_BITS > _MAX_MODE_BITS or (
                    buf[payload_start + 4] == 0 and buf[payload_start + 5] == 0 and batch > 1
                ):  # an undefined mode (6, 7), or a period of 0 for more than one sample
                    rejected.append((len(out), msg_type, seq, NackReason.BAD_VALUE))
                else:
                    telemetry.append((len(out), seq, payload_start, batch, 1))
                out.append(None)
                continue
            if length != PAYLOAD_SIZE[msg_type]:  # type: ignore[index]
                rejected.append((len(out), msg_type, seq, NackReason.BAD_LENGTH))
                out.append(None)
                continue
            try:
                out.append(PAYLOAD_DECODERS[msg_type](buf[payload_start:body_end], seq))
            except (ValueError, TypeError, struct.error):  # an undefined value
                rejected.append((len(out), msg_type, seq, NackReason.BAD_VALUE))
                out.append(None)

        self._buf = buf[pos:]
        self._floor = max(0, floor - pos)
        self._next_seq, self._window = expected, window
        if telemetry:
            self._fill_telemetry(buf, telemetry, out)
        stats.bytes_skipped += skipped
        stats.crc_errors += crc_errors
        stats.oversize += oversize
        stats.frames_lost += lost
        for index, msg_type, seq, reason in rejected:
            if reason is NackReason.BAD_VERSION:
                stats.bad_version += 1
            elif reason is NackReason.UNKNOWN_TYPE:
                stats.unknown_type += 1
            else:
                stats.bad_payload += 1
            if self._report_rejected:
                out[index] = Rejected(msg_type, reason, seq)
        messages = [m for m in out if m is not None] if rejected else out
        stats.frames_ok += len(messages) - (len(rejected) if self._report_rejected else 0)
        return messages  # type: ignore[return-value]

    def _fill_telemetry(
        self, buf: bytes, runs: list[tuple[int, int, int, int, int]], out: list[Message | None]
    ) -> None:
        """Unpack every telemetry frame of one feed at once (one `unpack` call per stretch of
        frames with the same batch size) and put the messages in their places in `out`."""
        unpack = self._unpack
        first = 0
        count = len(runs)
        while first < count:
            batch = runs[first][3]
            last = first + 1
            while last < count and runs[last][3] == batch:
                last += 1
            group = runs[first:last]
            length = BATCH_HEADER_SIZE + SAMPLE_WIRE_SIZE * batch
            framed = length + _FRAMING
            frames = sum([run[4] for run in group])
            start = group[0][2]
            if group[-1][2] + group[-1][4] * framed - start == frames * framed:
                # Back to back in the buffer (the usual case): read them where they are.
                samples = unpack(buf, frames, batch, start, framed)
            else:
                blob = b"".join([
                    buf[at : at + length]
                    for _, _, run_start, _, n in group
                    for at in range(run_start, run_start + n * framed, framed)
                ])  # fmt: skip
                samples = unpack(blob, frames, batch, 0, length)
            rows = iter(samples)
            for index, seq, _, _, n in group:
                if n == 1:  # a frame taken on its own
                    msg = _new_telemetry(Telemetry)
                    _set_samples(msg, next(rows))
                    _set_seq(msg, seq)
                    out[index] = msg
                    continue
                # the rows of this run (strict=False: `rows` goes on into the next run)
                numbered = zip(range(index, index + n), range(seq, seq + n), rows, strict=False)
                for at, number, row in numbered:
                    msg = _new_telemetry(Telemetry)
                    _set_samples(msg, row)
                    _set_seq(msg, number & 0xFFFF)
                    out[at] = msg
            first = last

    def __repr__(self) -> str:
        s = self.stats
        return (
            f"Decoder(frames_ok={s.frames_ok}, crc_errors={s.crc_errors}, "
            f"bytes_skipped={s.bytes_skipped}, frames_lost={s.frames_lost}, "
            f"oversize={s.oversize}, unknown_type={s.unknown_type}, "
            f"bad_payload={s.bad_payload}, bad_version={s.bad_version}, "
            f"frames_duplicate={s.frames_duplicate}, frames_reordered={s.frames_reordered}, "
            f"seq_resyncs={s.seq_resyncs}, sender_restarts={s.sender_restarts}, "
            f"pending={len(self._buf)})"
        )
