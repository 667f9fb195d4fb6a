"""The generate stage's shape: short functions, a light CLI module, no experiment left in the package."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
MAX_LINES = 80


def test_no_function_of_the_stage_or_its_bench_is_longer_than_80_lines() -> None:
    long = []
    for path in [*(ROOT / "generate").rglob("*.py"), ROOT / "bench" / "bench_generate.py",
                 ROOT / "evaluate" / "metrics" / "motion.py"]:
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                n = node.end_lineno - node.lineno + 1
                if n > MAX_LINES:
                    long.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.name} ({n} lines)")
    assert long == []


def test_the_cli_module_imports_neither_torch_nor_numpy() -> None:
    """Mounting the commands stays cheap: TrainConfig (the CLI's defaults) lives in the torch-free config module."""
    code = "import sys, hoicap.generate.cli; print(sorted(m for m in ('torch', 'numpy') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_the_dropped_experiments_are_not_in_the_package() -> None:
    src = "\n".join(p.read_text() for p in (ROOT / "generate").rglob("*.py"))
    for name in ("def warp_prior", "def shift_reference", "def prepare_swaps", "def grown", "ref_shift",
                 "follow_swaps", "control_blocks: Annotated"):
        assert name not in src, name
    assert (ROOT / "research" / "generate" / "README.md").is_file()
