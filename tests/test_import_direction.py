"""The packages import one way: protocol ← estimator ← simulator ← evaluation ← gateway.

Every ``import`` in every module of a package (at the top or inside a function: a lazy import
is still a dependency) may name only its own package or one to its left. A harness that needs
the simulator belongs in ``evaluation``, not in the estimator (docs/estimator.md).
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ORDER = ("protocol", "estimator", "simulator", "evaluation", "gateway")
ROOT = Path(__file__).resolve().parents[1]


def upward_imports(package: str, root: Path = ROOT) -> list[str]:
    """``"file:line imports name"`` for every import in ``package`` of a package to its right."""
    rank = ORDER.index(package)
    above = set(ORDER[rank + 1:])
    found = []
    for path in sorted((root / package).rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for name in names:
                if name.split(".")[0] in above:
                    found.append(f"{path.relative_to(root)}:{node.lineno} imports {name}")
    return found


@pytest.mark.parametrize("package", ORDER)
def test_no_package_imports_upward(package: str) -> None:
    assert upward_imports(package) == []


def test_the_check_sees_a_lazy_upward_import(tmp_path: Path) -> None:
    """The checker itself: an import of the simulator inside an estimator function is found."""
    pkg = tmp_path / "estimator"
    pkg.mkdir()
    (pkg / "ok.py").write_text("from protocol import calibration\nimport numpy\n")
    (pkg / "bad.py").write_text("def f():\n    from simulator.offline import simulate\n")
    assert upward_imports("estimator", tmp_path) == [
        "estimator/bad.py:2 imports simulator.offline"]
