"""``--masks FOLDER``: label names come from the mask stage's folder, or are made up front for bare label maps."""

from __future__ import annotations

import json

import numpy as np

from hoicap import io as hio
from hoicap.reconstruct.labels import FolderLabels


def _maps(folder, labels):
    folder.mkdir()
    for i, lab in enumerate(labels):
        m = np.zeros((6, 8), np.uint8)
        m[2:4, 2:5] = lab
        hio.write_gray(folder / f"{i:06d}.png", m)


def test_folder_written_by_the_mask_stage(tmp_path):
    _maps(tmp_path / "m", [1, 4])
    (tmp_path / "m" / "quality.json").write_text(json.dumps(
        {"format": "hoicap.masks", "schema_version": 1, "label_names": {"1": "left_hand", "4": "mug"}}))
    src = FolderLabels(tmp_path / "m", ["000000", "000001"], (8, 6))
    assert src.label_names[4] == "mug"
    assert src.labels_for_frame(1)[3, 3] == 4


def test_bare_folder_names_every_label_before_any_frame_is_read(tmp_path):
    _maps(tmp_path / "m", [2, 7])
    src = FolderLabels(tmp_path / "m", ["000000", "000001"], (8, 6))
    assert src.label_names == {1: "left_hand", 2: "right_hand", 7: "label_7"}
