"""Fuzzing every loader (session, scan, clip, mask folder, evaluate's inputs) with seeded mutations of valid
files, each under a 2 GB address-space limit: success or one HoicapError line, never another exception, a hang
or an allocation failure (issue 24). ``bench/fuzz_loaders.py`` runs the full 10,000."""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
import fuzz  # noqa: E402


@pytest.fixture(scope="module")
def corpus(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return fuzz.build_corpus(tmp_path_factory.mktemp("fuzz") / "corpus")


def test_the_corpus_loads(corpus: Path) -> None:
    """Unmutated, every input reads through every reader (so the mutations are what the errors come from)."""
    import shutil

    for kind, loaders in fuzz.LOADERS.items():
        with tempfile.TemporaryDirectory() as d:
            root = Path(d) / kind
            shutil.copytree(next((corpus / kind).iterdir()), root)
            for loader in loaders:
                loader(root)


@pytest.mark.slow
def test_mutated_inputs_fail_cleanly(corpus: Path) -> None:
    rep = fuzz.fuzz(corpus, 250, seed=1)
    assert rep["cases"] == 250
    assert rep["failures"] == [], rep["failures"][:5]
    assert set(rep["outcomes"]) <= {"ok", "hoicap"}
    for kind, counts in rep["by_kind"].items():  # every kind was fuzzed, and the mutations did break things
        assert counts.get("hoicap", 0) >= 10, (kind, counts)


#: seed-0 cases the fuzzer found failing, each a clean error now: raw TypeError / AttributeError from
#: quality.json entries, a video whose codec is unknown, a frames.csv that is not UTF-8, a ragged K in a
#: manifest and in gt.json, an mp4 with corrupt metadata
FOUND = [228, 518, 840, 935, 973, 2026, 5259, 9510]


@pytest.mark.parametrize("case", FOUND)
def test_cases_the_fuzzer_found(corpus: Path, case: int, tmp_path: Path) -> None:
    r = fuzz.run_case(corpus, 0, case, tmp_path)
    assert r["outcome"] in ("ok", "hoicap"), r
