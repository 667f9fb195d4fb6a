"""No function body over 80 lines: a long function is split into named steps (docs/development.md).

The signature does not count (a typer command documents every option in it); the docstring does. KNOWN lists
the functions that were longer when the rule came; each may only shrink, and leaves the list once split (all
were split in the same change: the list is empty).
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
LIMIT = 80
FOLDERS = ("hoicap", "capture", "reconstruct", "condition", "generate", "evaluate", "pipeline", "batch", "bench")
#: "path:function" -> body lines when the rule came in (2026-12-22)
KNOWN: dict[str, int] = {}


def body_lengths(path: Path) -> dict[str, int]:
    """Per function (``name``; nested ones too): lines from its first statement to its end."""
    out: dict[str, int] = {}
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            out[node.name] = max(out.get(node.name, 0), node.end_lineno - node.body[0].lineno + 1)
    return out


def too_long() -> list[str]:
    bad = []
    for folder in FOLDERS:
        for path in sorted((ROOT / folder).rglob("*.py")):
            rel = path.relative_to(ROOT).as_posix()
            for name, n in body_lengths(path).items():
                allowed = KNOWN.get(f"{rel}:{name}", LIMIT)
                if n > allowed:
                    bad.append(f"{rel}:{name} has {n} body lines (at most {allowed})")
    return bad


def test_no_function_body_over_80_lines():
    assert too_long() == []


def test_the_count_skips_the_signature(tmp_path):
    src = "def f(\n" + "".join(f"    a{i}: int = {i},\n" for i in range(100)) + ") -> None:\n    '''Doc.'''\n    pass\n"
    (tmp_path / "m.py").write_text(src)
    assert body_lengths(tmp_path / "m.py") == {"f": 2}
