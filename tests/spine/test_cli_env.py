"""``hoicap env`` collects what each stage's ``probes()`` reports; a broken probe is reported, not raised."""

from __future__ import annotations

import hoicap.evaluate
import hoicap.reconstruct
from hoicap.cli.env import STAGES, backend_report


def test_every_stage_with_optional_backends_exposes_probes():
    import importlib

    with_probes = [s for s in STAGES if hasattr(importlib.import_module(f"hoicap.{s}"), "probes")]
    assert with_probes == ["reconstruct", "evaluate", "generate"]


def test_the_report_lists_a_stage_probe_and_survives_a_broken_one(monkeypatch):
    monkeypatch.setattr(hoicap.evaluate, "probes", lambda: [
        {"name": "toy network", "available": False, "enable": "pip install toy"}])

    def broken() -> list:
        raise RuntimeError("probe exploded")

    monkeypatch.setattr(hoicap.reconstruct, "probes", broken)
    rows = {b.name: b for b in backend_report()}
    toy = rows["toy network"]
    assert (toy.used_by, toy.available, toy.enable) == ("evaluate", False, "pip install toy")
    bad = rows["hoicap.reconstruct probes"]
    assert not bad.available and "probe exploded" in bad.where and bad.enable
