"""The MCAP writer's own process: ``python -P gateway/mcap_writer.py OUT.mcap``, fed on stdin.

``gateway.mcap_sink.McapSink`` starts it and sends it the messages it has encoded; this
process does what is left: the ``mcap`` writer's records, chunking, zstd, CRCs and the file.
So none of that runs on the gateway's interpreter, where it would hold the interpreter lock the
reader thread needs. Run as a script (not ``-m``): it imports nothing of the gateway package,
only ``mcap``, and starts in a fraction of a second.

On stdin, little-endian: one header, ``u4 length`` then that much JSON::

    {"library": str, "metadata": {str: str},
     "channels": [{"topic": str, "schema_name": str, "schema": str (JSON Schema text)}, ...]}

then any number of messages, each ``u2 channel`` (index into ``channels``), ``u8 log_time``
(Unix ns), ``u4 length`` and that many bytes of JSON. End of input finishes the file (summary,
footer) and exits 0; a malformed input finishes what it has and exits 2. It ignores SIGINT and
runs in its own session, so a Ctrl-C meant for the gateway cannot cut the file short: the
gateway closes the pipe when it stops, and so does its death.
"""

from __future__ import annotations

import json
import signal
import struct
import sys
from typing import IO, Any

__all__ = ["HEADER", "MESSAGE", "main", "write_mcap"]

HEADER = struct.Struct("<I")
MESSAGE = struct.Struct("<HQI")


def _read_exactly(src: IO[bytes], n: int) -> bytes | None:
    """``n`` bytes, or None at a clean end of input (``EOFError`` inside a record)."""
    data = src.read(n)
    if not data:
        return None
    while len(data) < n:
        more = src.read(n - len(data))
        if not more:
            raise EOFError(f"input ended inside a record ({len(data)} of {n} bytes)")
        data += more
    return data


def write_mcap(src: IO[bytes], out: IO[bytes]) -> dict[str, int]:
    """Copy the messages of ``src`` (the format above) into an MCAP file on ``out``; returns
    messages written per topic. Raises ``ValueError`` / ``EOFError`` on malformed input, after
    finishing the file with what came before."""
    from mcap.writer import Writer

    head = _read_exactly(src, HEADER.size)
    if head is None:
        raise EOFError("no header")
    body = _read_exactly(src, HEADER.unpack(head)[0])
    if body is None:
        raise EOFError("no header")
    header: dict[str, Any] = json.loads(body)
    writer = Writer(out)
    writer.start(profile="", library=str(header.get("library", "")))
    channels: list[int] = []
    topics: list[str] = []
    for ch in header["channels"]:
        schema_id = writer.register_schema(
            name=ch["schema_name"], encoding="jsonschema", data=ch["schema"].encode()
        )
        channels.append(
            writer.register_channel(
                topic=ch["topic"],
                message_encoding="json",
                schema_id=schema_id,
                metadata=dict(header.get("metadata", {})),
            )
        )
        topics.append(ch["topic"])
    counts = [0] * len(channels)
    try:
        while (record := _read_exactly(src, MESSAGE.size)) is not None:
            index, log_time, length = MESSAGE.unpack(record)
            if index >= len(channels):
                raise ValueError(f"message for channel {index}, only {len(channels)} declared")
            data = _read_exactly(src, length) if length else b""
            if data is None:
                raise EOFError("input ended before a message's data")
            writer.add_message(
                channel_id=channels[index],
                log_time=log_time,
                publish_time=log_time,
                data=data,
                sequence=counts[index],
            )
            counts[index] += 1
    finally:
        writer.finish()
    return dict(zip(topics, counts, strict=True))


def main(argv: list[str]) -> int:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # stop when the gateway closes the pipe
    if len(argv) != 1:
        print("usage: mcap_writer.py OUT.mcap  (messages on stdin)", file=sys.stderr)
        return 2
    with open(argv[0], "wb") as out:
        try:
            write_mcap(sys.stdin.buffer, out)
        except (ValueError, EOFError, KeyError) as exc:
            print(f"mcap writer: {exc}; the file holds what came before", file=sys.stderr)
            return 2
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
