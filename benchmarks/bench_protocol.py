"""Protocol throughput: encode and decode 60 s of 5 kHz telemetry (300 000 samples).

Run as `stabplat bench protocol [--seconds S] [--batch N] [--repeats R] [--chunk B] [--block]
[--wall]`. Prints

    protocol.decode samples_per_s=N naive_samples_per_s=M ratio=R
    protocol.decode_numpy samples_per_s=N ratio=R
    protocol.decode_c samples_per_s=N
    protocol.encode samples_per_s=N

each the median over the repeats. The decode side feeds one bytes buffer (telemetry plus a
10 Hz status stream, as the board sends it) to one decoder in fixed-size chunks (4 KiB by
default), every decoder the same bytes in the same chunks. The naive reference decodes them
in the same run the obvious way: per frame one `struct` unpack of the whole frame and one
`binascii.crc_hqx`, then the nine 12-bit codes of each sample split with Python integer
operations into a tuple per sample (no numpy); `ratio` is a decoder's speed over it, the
figure that travels between machines.

`decode` is the decoder the gateway runs (`gateway._kernels.host_decoder()`, the one its
reader thread feeds): `protocol.Decoder` with the compiled run check (a read's back-to-back
telemetry frames checked, CRC included, in one call) and the compiled unpacker; framing
rules, sequence accounting and counters are the same Python code as without them.
`decode_numpy` is `protocol.Decoder()` as it comes, no numba (frame by frame, numpy
unpacking). `decode_c` is the C reference decoder (protocol/c/, built with the host's cc
through ctypes) on the same bytes, when a compiler is there. Encoding is one
`Encoder.encode(Telemetry)` per batch, or with --block one `Encoder.encode_telemetry` per
second of samples (the vectorised path).

Times are CPU seconds of this process (`time.process_time`), i.e. samples per second of one
busy core, so other jobs on a shared machine do not distort the figure much; `--wall` uses
the wall clock instead (the two agree on an idle machine). The decoders take turns within
each repeat, so a busy spell hits them alike.
"""

from __future__ import annotations

import argparse
import binascii
import statistics
import struct
import sys
import time
from collections.abc import Callable

import numpy as np

from protocol import (
    MAX_BATCH,
    BoardMode,
    Decoder,
    Encoder,
    Fault,
    Status,
    Telemetry,
    make_samples,
    raw,
)

Clock = Callable[[], float]


def _telemetry(seconds: float, batch: int, seed: int = 1) -> list[Telemetry]:
    """Board-like telemetry: mid-scale codes with noise, slowly moving encoders."""
    rng = np.random.default_rng(seed)
    rate = raw.DEFAULT_SAMPLE_RATE_HZ
    period = raw.BOARD_TICK_HZ // rate
    frames = int(seconds * rate) // batch
    n = frames * batch
    samples = make_samples(n)
    samples["ticks"] = (np.arange(n, dtype=np.uint64) * period + 123) & 0xFFFFFFFF
    samples["gyro"] = rng.normal(2048, 30, (n, 3)).clip(0, 4095)
    samples["acc"] = rng.normal(2048, 30, (n, 6)).clip(0, 4095)
    samples["encoder"] = (np.arange(n)[:, None] // 7 + np.array([0, 1000, 30000])) % 65536
    samples["motor"] = rng.normal(0, 3000, (n, 3)).clip(-32767, 32767)
    samples["status"] = (int(BoardMode.ANGLE) << 4) | 0x80
    return [Telemetry(samples[i * batch : (i + 1) * batch]) for i in range(frames)]


def _status() -> Status:
    return Status(
        mode=BoardMode.ANGLE,
        faults=Fault.NONE,
        armed=True,
        loop_overruns=0,
        supply_v=24.0,
        temperature_c=35.5,
        firmware_version=(1, 0, 0),
        sample_rate_hz=raw.DEFAULT_SAMPLE_RATE_HZ,
        batch_size=raw.DEFAULT_BATCH,
        heartbeat_age_ms=20,
    )


def _encode_stream(
    batches: list[Telemetry], status_every: int, clock: Clock
) -> tuple[bytes, float]:
    encoder = Encoder()
    status = _status()
    parts: list[bytes] = []
    start = clock()
    for i, batch in enumerate(batches):
        parts.append(encoder.encode(batch))
        if i % status_every == status_every - 1:
            parts.append(encoder.encode(status))
    elapsed = clock() - start
    return b"".join(parts), elapsed


def _encode_blocks(batches: list[Telemetry], per_block: int, clock: Clock) -> float:
    encoder = Encoder()
    blocks = [
        np.concatenate([b.samples for b in batches[i : i + per_block]])
        for i in range(0, len(batches), per_block)
    ]
    start = clock()
    for block in blocks:
        encoder.encode_telemetry(block, len(batches[0]))
    return clock() - start


class NaiveDecoder:
    """The obvious decoder, as a yardstick: per frame one struct unpack and one crc_hqx."""

    def __init__(self) -> None:
        self._buf = b""
        self._layouts: dict[int, struct.Struct] = {}

    def _layout(self, length: int) -> struct.Struct:
        layout = self._layouts.get(length)
        if layout is None:
            batch = (length - 8) // 26
            body = "IHH" + "7H3H3h" * batch if length >= 34 else f"{length}s"
            layout = self._layouts[length] = struct.Struct("<2xBBHH" + body + "H")
        return layout

    def feed(self, data: bytes) -> list[list[tuple[int, ...]]]:
        """-> the samples of each telemetry frame completed, (ticks, 9 codes, 3 encoders,
        3 motors, status) per sample."""
        buf = self._buf + data
        out: list[list[tuple[int, ...]]] = []
        pos = 0
        while True:
            start = buf.find(b"\xa5\x5a", pos)
            if start < 0 or len(buf) - start < 8:
                pos = len(buf) if start < 0 else start
                break
            length = buf[start + 6] | buf[start + 7] << 8
            end = start + 10 + length
            if length > 1024:
                pos = start + 1
                continue
            if end > len(buf):
                pos = start
                break
            fields = self._layout(length).unpack_from(buf, start)
            if binascii.crc_hqx(buf[start + 2 : end - 2], 0xFFFF) != fields[-1]:
                pos = start + 1
                continue
            pos = end
            if fields[1] != 1 or length < 34 or (length - 8) % 26:
                continue  # not telemetry
            t0, period, batch_status = fields[4:7]
            samples = []
            for k in range((length - 8) // 26):
                w = fields[7 + 13 * k : 20 + 13 * k]
                samples.append((
                    (t0 + k * period) & 0xFFFFFFFF,
                    w[0] & 0xFFF, (w[0] >> 12) | (w[1] & 0xFF) << 4,
                    (w[1] >> 8) | (w[2] & 0xF) << 8, w[2] >> 4 & 0xFFF,
                    w[3] & 0xFFF, (w[3] >> 12) | (w[4] & 0xFF) << 4,
                    (w[4] >> 8) | (w[5] & 0xF) << 8, w[5] >> 4 & 0xFFF, w[6] & 0xFFF,
                    *w[7:13], (batch_status & 0x0FF0) | w[6] >> 12,
                ))  # fmt: skip
            out.append(samples)
        self._buf = buf[pos:]
        return out


def _decode_naive(stream: bytes, chunk: int, clock: Clock) -> tuple[int, float]:
    decoder = NaiveDecoder()
    feed = decoder.feed
    samples = 0
    start = clock()
    for offset in range(0, len(stream), chunk):
        for frame in feed(stream[offset : offset + chunk]):
            samples += len(frame)
    return samples, clock() - start


def _decode(
    stream: bytes, chunk: int, clock: Clock, decoder: Decoder
) -> tuple[int, float, Decoder]:
    feed = decoder.feed
    samples = 0
    start = clock()
    for offset in range(0, len(stream), chunk):
        for msg in feed(stream[offset : offset + chunk]):
            if type(msg) is Telemetry:
                samples += len(msg.samples)
    elapsed = clock() - start
    return samples, elapsed, decoder


def _c_decoder() -> Callable[[bytes, int, Clock], tuple[int, float]] | None:
    """The C reference decoder timed like ours, or None when it cannot be built."""
    try:
        from protocol.c import build  # noqa: PLC0415
    except ImportError:
        return None
    try:
        lib = build.load()
    except build.BuildError:
        return None
    return lib.time_decode


def _gateway_decoder() -> Callable[[], Decoder]:
    """The gateway's decoder, its kernels compiled (or loaded from the cache) before timing."""
    from gateway import _kernels  # noqa: PLC0415

    _kernels.warm_up()
    return _kernels.host_decoder


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="stabplat bench protocol", description=__doc__)
    parser.add_argument("--seconds", type=float, default=60.0, help="telemetry length (s)")
    parser.add_argument("--batch", type=int, default=raw.DEFAULT_BATCH, help="samples/frame")
    parser.add_argument("--repeats", type=int, default=7, help="runs; the median is printed")
    parser.add_argument("--chunk", type=int, default=4096, help="bytes per feed() call")
    parser.add_argument("--block", action="store_true", help="encode a second per call")
    parser.add_argument("--wall", action="store_true", help="time with the wall clock")
    args = parser.parse_args(argv)
    if not 1 <= args.batch <= MAX_BATCH:
        parser.error(f"--batch must be in 1..{MAX_BATCH}")
    if args.seconds <= 0 or args.repeats < 1 or args.chunk < 1:
        parser.error("--seconds, --repeats and --chunk must be positive")
    clock: Clock = time.perf_counter if args.wall else time.process_time

    batches = _telemetry(args.seconds, args.batch)
    total = sum(len(b) for b in batches)
    frames_per_s = max(1, raw.DEFAULT_SAMPLE_RATE_HZ // args.batch)
    status_every = max(1, frames_per_s // 10)  # 10 Hz status

    encode_rates: list[float] = []
    decode_rates: list[float] = []
    stream = b""
    for _ in range(args.repeats):
        stream, elapsed = _encode_stream(batches, status_every, clock)
        if args.block:
            elapsed = _encode_blocks(batches, frames_per_s, clock)
        encode_rates.append(total / elapsed)
    naive_rates: list[float] = []
    c_rates: list[float] = []
    numpy_rates: list[float] = []
    c_decoder = _c_decoder()
    gateway_decoder = _gateway_decoder()
    for _ in range(args.repeats):  # interleaved, so a busy spell hits all alike
        for make, rates in ((gateway_decoder, decode_rates), (Decoder, numpy_rates)):
            decoded, elapsed, decoder = _decode(stream, args.chunk, clock, make())
            s = decoder.stats
            if decoded != total or s.crc_errors or s.bytes_skipped or s.frames_lost:
                print(f"protocol bench: decoded {decoded} of {total} samples: {decoder!r}",
                      file=sys.stderr)  # fmt: skip
                return 1
            rates.append(decoded / elapsed)
        naive, elapsed = _decode_naive(stream, args.chunk, clock)
        if naive != total:
            print(f"protocol bench: the naive decoder got {naive} of {total}", file=sys.stderr)
            return 1
        naive_rates.append(naive / elapsed)
        if c_decoder is not None:
            decoded_c, elapsed = c_decoder(stream, args.chunk, clock)
            if decoded_c != total:
                print(f"protocol bench: the C decoder got {decoded_c} of {total}",
                      file=sys.stderr)
                return 1
            c_rates.append(decoded_c / elapsed)

    ours, naive_rate = statistics.median(decode_rates), statistics.median(naive_rates)
    print(
        f"protocol.decode samples_per_s={ours:.0f} naive_samples_per_s={naive_rate:.0f} "
        f"ratio={ours / naive_rate:.2f}"
    )
    rate = statistics.median(numpy_rates)
    print(f"protocol.decode_numpy samples_per_s={rate:.0f} ratio={rate / naive_rate:.2f}")
    if c_rates:
        print(f"protocol.decode_c samples_per_s={statistics.median(c_rates):.0f}")
    else:
        print("protocol.decode_c samples_per_s=0 (no C compiler)")
    print(f"protocol.encode samples_per_s={statistics.median(encode_rates):.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
