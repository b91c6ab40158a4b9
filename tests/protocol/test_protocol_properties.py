"""Property tests: what bad input gets (docs/protocol.md §5), over many thousands of streams.

Streams are real frames with garbage between them, corrupted frames, random chunkings and
random bytes. The claims: the decoder never raises; it returns exactly the frames that were not
touched, in order, with their seq; it never returns a frame whose CRC failed; every byte fed is
accounted for (in a good frame, skipped, or pending); the buffer stays below one frame.

Some properties run derandomized: a corrupted frame's false start passes a 16-bit CRC with
probability 2**-16, so over millions of random streams a spurious frame *will* eventually appear
(that is the CRC's design limit, not a decoder bug). A fixed example sequence keeps CI stable.
"""

from __future__ import annotations

import dataclasses
import random

import numpy as np
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from protocol_helpers import (
    any_message,
    build_garbage,
    build_message,
    build_telemetry,
    chunked,
    garbage_specs,
    message_specs,
    with_seq,
)

from protocol import (
    MAX_FRAME,
    Decoder,
    Encoder,
    Message,
    Rejected,
    Telemetry,
    encode_frame,
    make_samples,
)


def fast(examples: int) -> settings:
    return settings(
        max_examples=examples, deadline=None, suppress_health_check=[HealthCheck.too_slow]
    )


def stable(examples: int) -> settings:
    return settings(fast(examples), derandomize=True, database=None)


def frames_of(messages: list[Message], start_seq: int = 0) -> tuple[list[bytes], list[Message]]:
    encoder = Encoder(start_seq)
    frames = [encoder.encode(m) for m in messages]
    expected = [with_seq(m, (start_seq + i) & 0xFFFF) for i, m in enumerate(messages)]
    return frames, expected


def feed_all(decoder: Decoder, chunks: list[bytes]) -> list[Message]:
    out: list[Message] = []
    for chunk in chunks:
        out += decoder.feed(chunk)
        assert decoder.pending < MAX_FRAME
    return out + decoder.flush()


def messages_of(specs: list[tuple[int, int]]) -> list[Message]:
    return [build_message(kind, seed) for kind, seed in specs]


def garbage_of(specs: list[tuple[int, int]]) -> list[bytes]:
    return [build_garbage(kind, seed) for kind, seed in specs]


@fast(3000)
@given(data=st.binary(max_size=3000), cuts=st.lists(st.integers(0, 3000), max_size=20))
def test_random_bytes_never_raise_and_are_accounted_for(data: bytes, cuts: list[int]) -> None:
    decoder = Decoder(report_rejected=True)
    messages = feed_all(decoder, chunked(data, cuts))
    s = decoder.stats
    assert s.bytes_received == len(data)
    good_bytes = sum(len(encode_frame(m, m.seq)) for m in messages if _encodable(m))
    assert s.bytes_skipped + good_bytes <= len(data)
    for m in messages:
        if _encodable(m):  # anything returned really was a frame with a good CRC in the input
            assert encode_frame(m, m.seq) in data


@stable(2000)
@given(specs=st.lists(garbage_specs, max_size=60), cuts=st.lists(st.integers(0, 3000), max_size=20))
def test_frame_like_garbage_alone_yields_nothing(
    specs: list[tuple[int, int]], cuts: list[int]
) -> None:
    data = b"".join(garbage_of(specs))
    # Derandomized: with thousands of plausible false starts per run, one of them passing the
    # 16-bit CRC by chance is expected every few runs (see the module docstring).
    decoder = Decoder(report_rejected=True)
    assert feed_all(decoder, chunked(data, cuts)) == []
    assert decoder.stats.bytes_skipped == len(data) and decoder.pending == 0


def _encodable(m: Message) -> bool:
    return not isinstance(m, Rejected)


@stable(4000)
@given(
    specs=st.lists(message_specs, min_size=1, max_size=8),
    gaps=st.lists(garbage_specs, min_size=9, max_size=9),
    cuts=st.lists(st.integers(0, 4000), max_size=12),
    start_seq=st.integers(0, 0xFFFF),
)
def test_garbage_between_frames_loses_nothing(
    specs: list[tuple[int, int]], gaps: list[tuple[int, int]], cuts: list[int], start_seq: int
) -> None:
    frames, expected = frames_of(messages_of(specs), start_seq)
    junk = garbage_of(gaps)
    data = junk[0] + b"".join(f + g for f, g in zip(frames, junk[1:], strict=False))
    decoder = Decoder()
    got = feed_all(decoder, chunked(data, cuts))
    assert got == expected
    s = decoder.stats
    assert s.frames_ok == len(expected) and s.frames_lost == 0
    assert s.bytes_skipped == len(data) - sum(map(len, frames))
    assert s.bytes_received == len(data)


CORRUPTIONS = ["flip", "truncate", "length", "length65535", "drop", "insert"]


def corrupt(frame: bytes, how: str, where: int, bit: int) -> bytes:
    data = bytearray(frame)
    i = where % len(data)
    if how == "flip":
        data[i] ^= 1 << bit
    elif how == "truncate":
        del data[max(i, 1) :]
    elif how == "length":
        data[6:8] = (where % 1025).to_bytes(2, "little")
    elif how == "length65535":
        data[6:8] = b"\xff\xff"
    elif how == "drop":
        del data[i]
    else:  # inside the frame: after the first sync byte, before the last CRC byte
        data.insert(1 + where % (len(data) - 1), bit * 31 % 256)
    return bytes(data)


def damage(frame: bytes, spec: int) -> bytes:
    """Corrupt a frame as `spec` says: 0 leaves it alone; an odd spec chooses a corruption,
    a position and a bit with a generator seeded by it; an even one leaves it alone too."""
    if spec % 2 == 0:
        return frame
    r = random.Random(spec)
    return corrupt(frame, r.choice(CORRUPTIONS), r.randrange(2000), r.randrange(8))


@stable(4000)
@given(
    specs=st.lists(message_specs, min_size=1, max_size=8),
    damages=st.lists(st.integers(0, 2**32 - 1), min_size=8, max_size=8),
    cuts=st.lists(st.integers(0, 4000), max_size=12),
)
def test_only_touched_frames_are_lost(
    specs: list[tuple[int, int]], damages: list[int], cuts: list[int]
) -> None:
    frames, expected = frames_of(messages_of(specs))
    stream = [damage(frame, spec) for frame, spec in zip(frames, damages, strict=False)]
    whole = [changed == frame for frame, changed in zip(frames, stream, strict=False)]
    # Lost only its last byte, a 0xA5: the next frame's first sync byte completes it and §5
    # rule 4 hands that byte back, so both come out.
    rescued = [
        changed == frame[:-1] and frame[-1] == 0xA5 and b"".join(stream[i + 1 :])[:1] == b"\xa5"
        for i, (frame, changed) in enumerate(zip(frames, stream, strict=False))
    ]
    kept = [m for m, w, r in zip(expected, whole, rescued, strict=False) if w or r]
    data = b"".join(stream)
    # Damages that cancel out (a frame cut to its first byte, the next one missing its first
    # byte) rebuild a frame whole: the decoder rightly delivers it; this model cannot say so.
    touched = zip(frames, whole, rescued, strict=False)
    assume(all(w or r or frame not in data for frame, w, r in touched))
    good_bytes = 0  # bytes of frames with a good CRC, a shared 0xA5 counted once
    for i, frame in enumerate(frames[: len(stream)]):
        if whole[i]:
            good_bytes += len(frame)
        elif rescued[i]:
            good_bytes += len(frame) - (i + 1 < len(stream) and (whole[i + 1] or rescued[i + 1]))
    decoder = Decoder()
    got = feed_all(decoder, chunked(data, cuts))
    assert got == kept
    s = decoder.stats
    assert s.frames_ok == len(kept)
    # Lost frames are counted from seq gaps between the frames that did arrive.
    seqs = [m.seq for m in kept]
    assert s.frames_lost == (seqs[-1] - seqs[0] + 1 - len(seqs) if seqs else 0)
    assert s.bytes_skipped == len(data) - good_bytes


@stable(150)
@given(specs=st.lists(message_specs, min_size=1, max_size=4), junk=garbage_specs)
def test_split_at_every_byte_boundary(specs: list[tuple[int, int]], junk: tuple[int, int]) -> None:
    frames, expected = frames_of(messages_of(specs))
    data = build_garbage(*junk) + b"".join(frames)
    for cut in range(len(data) + 1):
        decoder = Decoder()
        got = decoder.feed(data[:cut]) + decoder.feed(data[cut:])
        assert got + decoder.flush() == expected
        assert decoder.pending == 0


@stable(500)
@given(specs=st.lists(message_specs, min_size=1, max_size=6), junk=garbage_specs)
def test_one_byte_at_a_time_equals_all_at_once(
    specs: list[tuple[int, int]], junk: tuple[int, int]
) -> None:
    frames, expected = frames_of(messages_of(specs))
    data = build_garbage(*junk) + b"".join(frames)
    whole = Decoder()
    single = Decoder()
    assert whole.feed(data) + whole.flush() == expected
    one_by_one = [m for i in range(len(data)) for m in single.feed(data[i : i + 1])]
    assert one_by_one + single.flush() == expected
    assert whole.stats == dataclasses.replace(single.stats)


@fast(3000)
@given(msg=any_message, seq=st.integers(0, 0xFFFF))
def test_every_message_round_trips(msg: Message, seq: int) -> None:
    data = encode_frame(msg, seq)
    decoder = Decoder()
    (decoded,) = decoder.feed(data)
    assert decoded == with_seq(msg, seq)
    assert encode_frame(decoded, seq) == data
    assert decoder.stats.frames_ok == 1 and decoder.stats.bytes_skipped == 0


@fast(500)
@given(specs=st.lists(message_specs, min_size=2, max_size=40), start=st.integers(0, 0xFFFF))
def test_glued_frames_in_one_chunk(specs: list[tuple[int, int]], start: int) -> None:
    frames, expected = frames_of(messages_of(specs), start)
    decoder = Decoder()
    assert decoder.feed(b"".join(frames)) == expected
    assert decoder.stats.frames_lost == 0 and decoder.stats.bytes_skipped == 0


@fast(400)
@given(
    seed=st.integers(0, 2**32 - 1),
    batch=st.integers(1, 39),
    frames=st.integers(0, 12),
    start=st.integers(0, 0xFFFF),
)
def test_block_encoding_equals_frame_by_frame(
    seed: int, batch: int, frames: int, start: int
) -> None:
    blocks = [build_telemetry(seed + i, batch).samples for i in range(frames)]
    samples = np.concatenate(blocks) if blocks else make_samples(0)
    single = Encoder(start)
    expected = b"".join(single.encode(Telemetry(b)) for b in blocks)
    bulk = Encoder(start)
    assert bulk.encode_telemetry(samples, batch) == expected
    assert (bulk.last_seq, bulk.next_seq) == (single.last_seq, single.next_seq)
