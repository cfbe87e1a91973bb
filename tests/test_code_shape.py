"""The code stays readable: no function in lerobot_dfx/ longer than 60 lines (ruff, run by .ci/run, checks the rest:
pyflakes, isort, pyupgrade, mccabe complexity <= 15)."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "lerobot_dfx"
MAX_LINES = 60


def function_lengths(root: Path):
    for path in sorted(root.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                yield f"{path.relative_to(root.parent)}:{node.lineno} {node.name}", node.end_lineno - node.lineno + 1


def test_no_function_is_longer_than_60_lines():
    long = {name: n for name, n in function_lengths(PACKAGE) if n > MAX_LINES}
    assert not long, f"functions over {MAX_LINES} lines: {long}"


def test_the_length_check_sees_long_functions(tmp_path):
    (tmp_path / "pkg").mkdir()
    body = "\n".join(f"    x{i} = {i}" for i in range(MAX_LINES))
    (tmp_path / "pkg" / "m.py").write_text(f"def short():\n    return 1\n\n\ndef long():\n{body}\n")
    lengths = dict(function_lengths(tmp_path / "pkg"))
    assert lengths == {"pkg/m.py:1 short": 2, "pkg/m.py:5 long": MAX_LINES + 1}
