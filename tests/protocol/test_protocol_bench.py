"""The protocol benchmark runs and prints its four result lines (no timing is asserted)."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[2] / "benchmarks" / "bench_protocol.py"


def test_benchmark_prints_its_lines(capsys: pytest.CaptureFixture[str]) -> None:
    spec = importlib.util.spec_from_file_location("bench_protocol_under_test", BENCH)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert module.main(["--seconds", "0.2", "--repeats", "1"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 4
    assert re.fullmatch(
        r"protocol\.decode samples_per_s=\d+ naive_samples_per_s=\d+ ratio=\d+\.\d\d", lines[0]
    )
    assert re.fullmatch(r"protocol\.decode_numpy samples_per_s=\d+ ratio=\d+\.\d\d", lines[1])
    match = re.fullmatch(r"protocol\.decode_c samples_per_s=(\d+)", lines[2])
    assert match and int(match.group(1)) > 0  # gcc is on the machine: the C decoder ran
    assert re.fullmatch(r"protocol\.encode samples_per_s=\d+", lines[3])
