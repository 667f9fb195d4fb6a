"""A stage never imports a later stage; the spine never imports a stage; nothing but the CLI imports the pipeline.

Order: capture < reconstruct < condition < generate; evaluate stands apart (it
may read condition packages through the spine). The pipeline (pipeline/, hoicap.pipeline) chains the stages:
it may import every one, and no stage imports it. The batch runner (batch/, hoicap.batch) runs the pipeline
on many inputs: it may import the stages and the pipeline, and nothing but the CLI imports it. The CLI
(hoicap/cli) mounts the stages' commands and collects their probes for ``hoicap env``: the one part of the
spine that imports them.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
ORDER = ["capture", "reconstruct", "condition", "generate"]
STAGES = [*ORDER, "evaluate"]
PIPELINE = "pipeline"
BATCH = "batch"
#: the one file of a stage that may run the pipeline: the generator's training-data recipe
#: (``python -m hoicap.generate.prepare --scan-seeds``) makes clips by scanning synthetic captures with
#: ``run_scan``, as a user would; the generator itself (model, sampler, training) never imports it
RECIPES = {"generate/prepare.py": {PIPELINE}}
#: the folders above the stages and what each may import
ABOVE = {PIPELINE: {*STAGES, PIPELINE}, BATCH: {*STAGES, PIPELINE, BATCH}}


def _allowed(stage: str) -> set[str]:
    if stage in ABOVE:
        return ABOVE[stage]
    if stage == "evaluate":
        return {"evaluate"}
    return set(ORDER[: ORDER.index(stage) + 1])


def _imported_stages(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    found = set()
    for node in ast.walk(tree):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        for name in names:
            parts = name.split(".")
            if parts[0] == "hoicap" and len(parts) > 1 and parts[1] in (*STAGES, *ABOVE):
                found.add(parts[1])
            elif parts[0] in (*STAGES, *ABOVE):  # a bare `import capture` would also be a layering breach
                found.add(parts[0])
    return found


def violations() -> list[str]:
    bad = []
    for stage in (*STAGES, *ABOVE):
        for path in (ROOT / stage).rglob("*.py"):
            extra = _imported_stages(path) - _allowed(stage) - RECIPES.get(path.relative_to(ROOT).as_posix(), set())
            if extra:
                bad.append(f"{path.relative_to(ROOT)} imports later/other stages {sorted(extra)}")
    for path in (ROOT / "hoicap").rglob("*.py"):
        if path.relative_to(ROOT / "hoicap").parts[0] == "cli":
            continue  # the CLI mounts every stage's commands and collects their probes
        extra = _imported_stages(path)
        if extra:
            bad.append(f"{path.relative_to(ROOT)} (spine) imports stages {sorted(extra)}")
    return bad


def test_no_stage_imports_a_later_stage():
    assert violations() == []


def test_the_check_catches_a_breach(tmp_path, monkeypatch):
    fake = tmp_path / "capture"
    fake.mkdir()
    (fake / "bad.py").write_text("from hoicap.reconstruct import x\nimport hoicap.generate.model\n")
    assert _imported_stages(fake / "bad.py") == {"reconstruct", "generate"}
    (fake / "chain.py").write_text("from hoicap.pipeline.scan import run_scan\n")  # a stage calling the pipeline
    assert _imported_stages(fake / "chain.py") == {"pipeline"}
    monkeypatch.setattr(__import__(__name__), "ROOT", tmp_path, raising=False)
    globals()["ROOT"] = tmp_path
    try:
        (tmp_path / "hoicap").mkdir()
        (tmp_path / "hoicap" / "env.py").write_text("import hoicap.reconstruct\n")  # no file is exempt by name
        found = violations()
        assert any("capture/bad.py" in v for v in found) and any("capture/chain.py" in v for v in found)
        assert any("hoicap/env.py" in v for v in found)
    finally:
        globals()["ROOT"] = Path(__file__).resolve().parents[2]
