"""Compile the C reference (protocol/c/*.c) with the host's C compiler and load it (ctypes).

Used by the tests (differential fuzzing against `protocol.Decoder`, every vector both ways)
and by `stabplat bench protocol`. The default build holds each octet in a uint16_t
(`-DSP_OCTET_UINT16`), the representation the board's C28x compiler uses (CHAR_BIT 16), so
the host exercises the code paths the firmware runs; `octet16=False` builds the 8-bit one.
This module only runs the compiler and calls the library; the protocol logic is all in C.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt

__all__ = ["COUNTERS", "SOURCES", "BuildError", "CReference", "compile_library", "load"]

HERE = Path(__file__).resolve().parent
SOURCES = (HERE / "stabplat_protocol.c", HERE / "sp_host_test.c")
HEADER = HERE / "stabplat_protocol.h"
FLAGS = ("-std=c99", "-O2", "-Wall", "-Wextra", "-pedantic", "-Werror", "-shared", "-fPIC")
COUNTERS = (
    "bytes_received", "frames_ok", "crc_errors", "bytes_skipped", "frames_lost", "oversize",
    "unknown_type", "bad_payload", "bad_version", "frames_duplicate", "frames_reordered",
    "seq_resyncs", "sender_restarts",
)  # fmt: skip
_RECEIVERS = {"any": 0, "host": 1, "board": 2}


class BuildError(RuntimeError):
    """No C compiler, or the reference did not compile."""


def compile_library(out_dir: Path, *, octet16: bool = True, compiler: str | None = None) -> Path:
    """Build the shared library into out_dir; returns its path. Raises BuildError."""
    cc = compiler or os.environ.get("CC") or shutil.which("gcc") or shutil.which("cc")
    if not cc:
        raise BuildError("no C compiler (gcc or cc) on PATH")
    out_dir.mkdir(parents=True, exist_ok=True)
    target = out_dir / f"libstabplat_protocol{'16' if octet16 else '8'}.so"
    command = [cc, *FLAGS, *(["-DSP_OCTET_UINT16"] if octet16 else []), "-o", str(target)]
    try:
        done = subprocess.run(
            [*command, *map(str, SOURCES)], capture_output=True, text=True, timeout=120
        )
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise BuildError(f"{cc} failed to run: {exc}") from exc
    if done.returncode != 0:
        raise BuildError(f"{' '.join(command)} failed:\n{done.stderr}")
    return target


class CReference:
    """The loaded library: decode a byte stream, encode a frame, time the decoder."""

    def __init__(self, path: Path, *, octet16: bool = True) -> None:
        self.path = path
        self.octet16 = octet16
        lib = ctypes.CDLL(str(path))
        size_t, ulong_p = ctypes.c_size_t, ctypes.POINTER(ctypes.c_ulong)
        lib.sp_test_decode.restype = size_t
        lib.sp_test_decode.argtypes = [
            ctypes.c_void_p, size_t, size_t, ctypes.c_int, ctypes.c_int, ctypes.c_uint,
            ulong_p, ctypes.c_char_p, size_t,
        ]  # fmt: skip
        lib.sp_test_count_samples.restype = ctypes.c_ulong
        lib.sp_test_count_samples.argtypes = [ctypes.c_void_p, size_t, size_t]
        lib.sp_test_encode.restype = size_t
        lib.sp_test_encode.argtypes = [
            ctypes.c_uint, ctypes.c_uint, ctypes.POINTER(ctypes.c_longlong), size_t,
            ctypes.c_void_p,
        ]  # fmt: skip
        self._lib = lib

    def octets(self, data: bytes) -> npt.NDArray[np.uint8] | npt.NDArray[np.uint16]:
        """Bytes as the library's octet array (one per uint16_t in the 16-bit build)."""
        raw = np.frombuffer(data, dtype=np.uint8)
        return raw.astype(np.uint16) if self.octet16 else raw.copy()

    def decode(
        self,
        data: bytes,
        chunk: int = 0,
        *,
        receiver: str = "any",
        report_rejected: bool = False,
        max_payload: int = 1024,
    ) -> tuple[list[str], dict[str, int]]:
        """Feed data (`chunk` octets at a time, 0: whole) and flush -> (one line per message,
        the §5.1 counters)."""
        octets = self.octets(data)
        counters = (ctypes.c_ulong * len(COUNTERS))()
        cap = 64 + 40 * len(data) + 256 * (len(data) // 40 + 1)
        out = ctypes.create_string_buffer(cap)
        used = self._lib.sp_test_decode(
            octets.ctypes.data, len(data), chunk, _RECEIVERS[receiver], int(report_rejected),
            max_payload, counters, out, cap,
        )  # fmt: skip
        if used >= cap - 1:
            raise RuntimeError("decoder output overflowed its buffer")
        lines = out.value.decode("ascii").splitlines()
        return lines, dict(zip(COUNTERS, (int(c) for c in counters), strict=True))

    def encode(self, msg_type: int, seq: int, values: Sequence[int]) -> bytes:
        """A frame from the wire fields in table order (see sp_host_test.c); b"" if refused."""
        array = (ctypes.c_longlong * len(values))(*values)
        out: npt.NDArray[np.uint16] = np.zeros(1034, dtype=np.uint16)
        if not self.octet16:
            out = out.view(np.uint8)[:1034]  # type: ignore[assignment]
        n = self._lib.sp_test_encode(msg_type, seq, array, len(values), out.ctypes.data)
        if int(out[:n].max(initial=0)) > 0xFF:
            raise AssertionError("the encoder wrote an octet above 0xFF")
        return bytes(out[:n].astype(np.uint8))

    def time_decode(
        self, stream: bytes, chunk: int, clock: Callable[[], float]
    ) -> tuple[int, float]:
        """(telemetry samples, seconds) for decoding stream fed `chunk` octets at a time."""
        octets = self.octets(stream)
        start = clock()
        samples = self._lib.sp_test_count_samples(octets.ctypes.data, len(stream), chunk)
        return int(samples), clock() - start


def load(out_dir: Path | None = None, *, octet16: bool = True) -> CReference:
    """Compile (into out_dir, or a per-source-hash cache folder in the temp dir) and load."""
    if out_dir is None:
        digest = hashlib.sha256()
        for source in (*SOURCES, HEADER):
            digest.update(source.read_bytes())
        out_dir = Path(tempfile.gettempdir()) / f"stabplat-c-{digest.hexdigest()[:16]}"
    name = f"libstabplat_protocol{'16' if octet16 else '8'}.so"
    path = out_dir / name
    if not path.exists():
        path = compile_library(out_dir, octet16=octet16)
    return CReference(path, octet16=octet16)
