"""How to run examples/: every place that says so names the project's environment
(``.venv/bin/python`` or a ``make`` target that exists), and a Python without the project's
packages gets that instruction instead of a traceback."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = sorted((ROOT / "examples").glob("*.py"))
WHERE_USERS_LOOK = [*sorted((ROOT / "docs").glob("*.md")), *EXAMPLES]


def _targets() -> set[str]:
    text = (ROOT / "Makefile").read_text(encoding="utf-8")
    return set(re.findall(r"^([a-z][\w-]*):", text, re.M))


def test_every_instruction_runs_the_examples_with_the_project_environment() -> None:
    commands = 0
    for path in WHERE_USERS_LOOK:
        text = path.read_text(encoding="utf-8")
        for m in re.finditer(r"([^\s`'\"]*python3?) (examples/[\w./]+)", text):
            assert m.group(1) == ".venv/bin/python", (path.name, m.group(0))
            assert (ROOT / m.group(2)).is_file(), (path.name, m.group(0))
            commands += 1
        for target in re.findall(r"`make (\w[\w-]*)", text) + re.findall(
                r"^\s*make (\w[\w-]*)", text, re.M):
            assert target in _targets(), (path.name, f"make {target}")
    assert commands >= 2 * len(EXAMPLES)  # each example is shown in its docstring and docs/


def test_make_targets_run_each_example_with_the_venv_python() -> None:
    for target, script in (("subscribe", "subscribe_attitude.py"),
                           ("point", "point_platform.py")):
        dry = subprocess.run(["make", "-n", "-B", target, "ARGS=--help"], cwd=ROOT,
                             capture_output=True, text=True, timeout=30, check=True)
        assert f".venv/bin/python examples/{script} --help" in dry.stdout, dry.stdout


def test_a_python_without_zenoh_is_told_which_python_to_use() -> None:
    # -S: no site-packages, as with a system python that never had the project installed
    done = subprocess.run([sys.executable, "-S", "examples/subscribe_attitude.py"], cwd=ROOT,
                          capture_output=True, text=True, timeout=30)
    assert done.returncode == 1
    assert "eclipse-zenoh is not installed" in done.stderr, done.stderr
    assert ".venv/bin/python examples/subscribe_attitude.py" in done.stderr
    assert "Traceback" not in done.stderr
