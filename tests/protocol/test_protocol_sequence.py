"""Sequence accounting (docs/protocol.md §4) and the 0xA5 truncation rescue (§5 rule 4).

A reorder, a duplicate, a sender restart and a reconnect count no loss; a gap counts once its
frames have left the 32-frame reorder window (or at flush). A model of the §4 rules written
from the text, with a set of received numbers instead of a bit window, must agree with the
decoder on every counter for random sequences.
"""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from protocol import BoardMode, Decoder, Fault, Heartbeat, Status, encode_frame

STREAM_0XA5 = bytes.fromhex(
    "a55a0184000004000000000080ab"
    "a55a0184010004004600000056"  # seq 1 without its last byte, 0xa5
    "a55a018402000400020000004ec9"
    "a55a0184030004000300000029f8"
)


def status(uptime_ms: int) -> Status:
    return Status(
        mode=BoardMode.DISARMED,
        faults=Fault.NONE,
        armed=False,
        loop_overruns=0,
        supply_v=24.0,
        temperature_c=30.0,
        firmware_version=(1, 0, 0),
        sample_rate_hz=5000,
        batch_size=10,
        uptime_ms=uptime_ms,
    )


def heartbeats(seqs: list[int]) -> bytes:
    return b"".join(encode_frame(Heartbeat(i), seq) for i, seq in enumerate(seqs))


def decode(data: bytes, decoder: Decoder | None = None) -> tuple[list[int], Decoder]:
    decoder = decoder or Decoder()
    messages = decoder.feed(data) + decoder.flush()
    return [m.seq for m in messages], decoder


def test_a_reorder_counts_no_loss() -> None:
    seqs, decoder = decode(heartbeats([0, 2, 1, 3]))
    assert seqs == [0, 2, 1, 3]
    s = decoder.stats
    assert (s.frames_lost, s.frames_reordered, s.frames_duplicate) == (0, 1, 0)


def test_the_in_process_race_of_the_issue_counts_no_loss() -> None:
    _, decoder = decode(heartbeats([2684, 2685, 2687, 2686, 2688]))
    assert decoder.stats.frames_lost == 0 and decoder.stats.frames_reordered == 1


def test_a_duplicate_counts_no_loss() -> None:
    seqs, decoder = decode(heartbeats([0, 1, 1, 2, 0]))
    assert seqs == [0, 1, 1, 2, 0]
    s = decoder.stats
    assert (s.frames_lost, s.frames_duplicate, s.frames_reordered) == (0, 2, 0)


def test_a_gap_counts_once_it_leaves_the_window() -> None:
    decoder = Decoder()
    decoder.feed(heartbeats([*range(0, 5), *range(8, 37)]))  # 5, 6, 7 missing
    assert decoder.stats.frames_lost == 0  # the window holds 5 .. 36: they may come yet
    decoder.feed(encode_frame(Heartbeat(0), 37))
    assert decoder.stats.frames_lost == 1  # 5 left the window without arriving
    decoder.feed(heartbeats([38, 39]))
    assert decoder.stats.frames_lost == 3
    decoder.flush()
    assert decoder.stats.frames_lost == 3


def test_a_long_outage_is_counted_exactly_across_the_wrap() -> None:
    _, decoder = decode(heartbeats([65000, 65001, 1000]))
    assert decoder.stats.frames_lost == (1000 - 65001 - 1) % 65536


def test_a_board_restart_seen_in_its_status_counts_no_loss() -> None:
    for old in (30_000, 40_000, 65_535):
        frames = encode_frame(status(500_000), old - 1) + heartbeats([old])
        frames += encode_frame(status(3), 0) + heartbeats([1, 2, 3])
        seqs, decoder = decode(frames)
        assert seqs == [old - 1, old, 0, 1, 2, 3]
        s = decoder.stats
        assert (s.frames_lost, s.sender_restarts, s.seq_resyncs) == (0, 1, 0), old


def test_a_restart_whose_status_was_lost_is_a_resync_not_a_loss() -> None:
    seqs, decoder = decode(heartbeats([29_998, 29_999, 30_000, 1, 2, 3]))
    assert decoder.stats.frames_lost == 0 and decoder.stats.seq_resyncs == 1


def test_a_late_status_is_not_a_restart() -> None:
    data = encode_frame(status(100), 0) + encode_frame(status(200), 2)
    data += encode_frame(status(150), 1) + encode_frame(status(300), 3)
    _, decoder = decode(data)
    s = decoder.stats
    assert (s.sender_restarts, s.frames_reordered, s.frames_lost) == (0, 1, 0)


def test_a_reconnect_resets_the_sequence_but_remembers_the_uptime() -> None:
    decoder = Decoder()
    decoder.feed(encode_frame(status(60_000), 30_000) + heartbeats([30_001]) + b"\xa5\x5a\x01")
    decoder.reset()  # the link was reopened: the partial frame is gone
    assert decoder.pending == 0 and decoder.stats.bytes_skipped == 3
    decoder.feed(heartbeats([12_345, 12_346]))  # the same board, some frames later
    assert decoder.stats.frames_lost == 0
    decoder.reset()
    decoder.feed(encode_frame(status(1), 0) + heartbeats([1]))  # it rebooted meanwhile
    decoder.flush()
    assert decoder.stats.frames_lost == 0 and decoder.stats.sender_restarts == 1


def test_the_truncated_by_0xa5_stream_yields_all_four_frames() -> None:
    seqs, decoder = decode(STREAM_0XA5)
    assert seqs == [0, 1, 2, 3]
    assert decoder.stats.bytes_skipped == 0 and decoder.stats.crc_errors == 0
    one_at_a_time = Decoder()
    out = [m for b in STREAM_0XA5 for m in one_at_a_time.feed(bytes([b]))]
    assert [m.seq for m in out + one_at_a_time.flush()] == [0, 1, 2, 3]
    assert one_at_a_time.stats == decoder.stats


def test_a_frame_ending_in_0xa5_then_garbage_counts_that_byte_once() -> None:
    frame = next(f for f in (encode_frame(Heartbeat(i), 0) for i in range(2000)) if f[-1] == 0xA5)
    seqs, decoder = decode(frame + b"\x01\x02" + encode_frame(Heartbeat(0), 1))
    assert seqs == [0, 1]
    assert decoder.stats.bytes_skipped == 2
    seqs, decoder = decode(frame + b"\x5a\x00\x00")  # a rescue attempt that finds nothing
    assert seqs == [0] and decoder.stats.bytes_skipped == 3


# --- the §4 rules, written from the text with a set of numbers ----------------------------------


def model(frames: list[tuple[int, int | None]]) -> dict[str, int]:
    """(seq, uptime_ms or None) per good frame, then flush -> the §4 counters."""
    counts = dict.fromkeys(
        ("frames_lost", "frames_duplicate", "frames_reordered", "seq_resyncs", "sender_restarts"),
        0,
    )
    newest: int | None = None
    seen: set[int] = set()  # numbers newest-31 .. newest that arrived (or are accounted for)
    last_uptime: int | None = None

    def close() -> None:
        assert newest is not None
        counts["frames_lost"] += sum((newest - k) % 65536 not in seen for k in range(32))

    for seq, uptime in frames:
        if newest is not None and (newest - seq) % 65536 < 32:
            if seq in seen:
                counts["frames_duplicate"] += 1
            else:
                counts["frames_reordered"] += 1
                seen.add(seq)
            continue
        restart = False
        if uptime is not None:
            restart = last_uptime is not None and uptime < last_uptime
            last_uptime = uptime
        if restart:
            counts["sender_restarts"] += 1
            if newest is not None:
                close()
            newest = None
        if newest is not None:
            ahead = (seq - newest) % 65536
            if ahead < 32768:
                for k in range(1, ahead + 1):  # newest+k enters, newest+k-32 leaves
                    leaving = (newest + k - 32) % 65536
                    counts["frames_lost"] += leaving not in seen
                    seen.discard(leaving)
                newest = seq
                seen.add(seq)
                continue
            counts["seq_resyncs"] += 1
            close()
        newest = seq
        seen = {(seq - k) % 65536 for k in range(32)}
    if newest is not None:
        close()
    return counts


@settings(max_examples=150, deadline=None)
@given(
    start=st.integers(0, 0xFFFF),
    steps=st.lists(
        st.one_of(
            st.integers(-40, 40),
            st.sampled_from([-32768, -20000, 20000, 32767, 40000]),
            st.tuples(st.integers(-40, 40), st.integers(0, 5)),  # a STATUS: step, uptime
        ),
        max_size=60,
    ),
)
def test_the_decoder_agrees_with_the_rules_of_section_4(
    start: int, steps: list[int | tuple[int, int]]
) -> None:
    seq, uptime = start, 10
    frames: list[tuple[int, int | None]] = []
    data = b""
    for step in steps:
        if isinstance(step, tuple):
            seq = (seq + step[0]) % 65536
            uptime = uptime + 1 if step[1] else 0  # mostly on, sometimes a restart
            frames.append((seq, uptime))
            data += encode_frame(status(uptime), seq)
        else:
            seq = (seq + step) % 65536
            frames.append((seq, None))
            data += encode_frame(Heartbeat(0), seq)
    _, decoder = decode(data)
    got = decoder.stats.as_dict()
    assert {k: got[k] for k in model(frames)} == model(frames)
