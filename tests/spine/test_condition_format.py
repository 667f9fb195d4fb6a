"""ConditionClip: round trip, hypothesis properties and the bad-input cases."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import hoicap
from hoicap.conventions import CONDITION_POINTS
from hoicap.errors import FormatError, InputError, SchemaVersionError
from hoicap.formats.condition import ConditionClip

from .factories import make_clip


def test_round_trip_exact(tmp_path):
    clip = make_clip(frames=3)
    path = clip.write(tmp_path / "clip.npz")
    back = hoicap.load(path)
    assert isinstance(back, ConditionClip)
    for name in ("points", "labels", "colors", "n_real", "center", "K", "cam_from_world", "timestamps_ns"):
        np.testing.assert_array_equal(getattr(back, name), getattr(clip, name), err_msg=name)
    assert back.scale == clip.scale and back.fps == clip.fps and back.image_size == (32, 24)
    assert back.prompt == "pour water from the kettle"
    assert back.label_names[3] == "kettle"
    assert back.reference == tmp_path / "clip.png" and back.video == tmp_path / "clip.mp4"
    assert back.points.shape == (3, CONDITION_POINTS, 3) and back.points.dtype == np.float32


def test_same_clip_gives_identical_bytes(tmp_path):
    make_clip(seed=3).write(tmp_path / "a.npz")
    make_clip(seed=3).write(tmp_path / "b.npz")
    assert (tmp_path / "a.npz").read_bytes() == (tmp_path / "b.npz").read_bytes()


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    frames=st.integers(1, 3),
    offset=st.tuples(*[st.floats(-5, 5)] * 3),
    extent=st.floats(1e-3, 3.0),
    seed=st.integers(0, 2**16),
)
def test_normalisation_properties(frames, offset, extent, seed):
    rng = np.random.default_rng(seed)
    world = rng.normal(size=(frames, CONDITION_POINTS, 3)) * extent + np.asarray(offset)
    clip = make_clip(frames)
    clip = ConditionClip.from_world(world, **{k: getattr(clip, k) for k in (
        "labels", "colors", "n_real", "K", "cam_from_world", "image_size", "fps", "timestamps_ns",
        "label_names")})
    clip.validate()
    # one normalisation for the whole clip: inside the unit sphere, touching it, centred on the bounding box
    r = np.linalg.norm(clip.points.astype(np.float64), axis=-1)
    assert r.max() <= 1 + 1e-6 and r.max() >= 1 - 1e-5
    lo, hi = clip.points.reshape(-1, 3).min(0), clip.points.reshape(-1, 3).max(0)
    np.testing.assert_allclose((lo + hi) / 2, 0, atol=1e-5)
    # world_points inverts it (float32 storage of normalised points: relative error ~1e-7 of the radius)
    np.testing.assert_allclose(clip.world_points(), world, atol=1e-6 * clip.scale + 1e-9)


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(frames=st.integers(1, 3), seed=st.integers(0, 1000), prompt=st.text(max_size=40))
def test_write_read_preserves_everything(tmp_path_factory, frames, seed, prompt):
    clip = make_clip(frames, seed)
    clip.prompt = prompt
    path = clip.write(tmp_path_factory.mktemp("c") / "x.npz")
    back = ConditionClip.read(path)
    assert back.prompt == prompt
    np.testing.assert_array_equal(back.world_points(), clip.world_points())


def _rewrite(tmp_path, **changes):
    clip = make_clip(2)
    path = clip.write(tmp_path / "clip.npz")
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    for k, v in changes.items():
        if v is None:
            del arrays[k]
        else:
            arrays[k] = v
    np.savez(path, **arrays)
    return path


@pytest.mark.parametrize(("changes", "message"), [
    ({"points": np.zeros((2, 100, 3), np.float32)}, r"field 'points': expected shape \[T, 8192, 3\]"),
    ({"points": np.zeros((2, CONDITION_POINTS, 3), np.float64)}, r"field 'points': expected dtype float32"),
    ({"labels": np.zeros((3, CONDITION_POINTS), np.uint8)},
     r"field 'labels': expected shape \[2, 8192\], got \(3, 8192\)"),
    ({"labels": np.full((2, CONDITION_POINTS), 40, np.uint8)}, r"field 'labels': labels \[40\] are not in"),
    ({"colors": None}, r"field 'colors': missing"),
    ({"scale": np.float64(-1)}, r"field 'scale': must be a finite positive"),
    ({"cam_from_world": np.zeros((2, 4, 4))}, r"field 'cam_from_world': last row"),
    ({"timestamps_ns": np.array([5, 5], np.int64)}, r"field 'timestamps_ns': timestamps must increase"),
    ({"fps": np.float64(0)}, r"field 'fps': must be > 0"),
    ({"K": np.zeros((3, 3))}, r"field 'K'"),
])
def test_bad_fields(tmp_path, changes, message):
    path = _rewrite(tmp_path, **changes)
    with pytest.raises(FormatError, match=message):
        hoicap.load(path)


def test_nan_points(tmp_path):
    pts = make_clip(2).points.copy()
    pts[1, 5, 2] = np.nan
    with pytest.raises(FormatError, match=r"clip.npz: field 'points': holds 1 NaN"):
        hoicap.load(_rewrite(tmp_path, points=pts))


def test_newer_schema_version(tmp_path):
    meta = json.loads(str(np.load(make_clip().write(tmp_path / "c.npz"))["meta"]))
    meta["schema_version"] = 7
    path = _rewrite(tmp_path, meta=np.array(json.dumps(meta)))
    with pytest.raises(SchemaVersionError, match="schema version 7 is newer"):
        hoicap.load(path)


def test_truncated_file(tmp_path):
    path = make_clip().write(tmp_path / "clip.npz")
    path.write_bytes(path.read_bytes()[:1000])
    with pytest.raises(FormatError, match="truncated or corrupt"):
        hoicap.load(path)


def test_not_a_condition_clip(tmp_path):
    np.savez(tmp_path / "other.npz", a=np.zeros(3))
    with pytest.raises(FormatError, match="field 'meta': missing"):
        hoicap.load(tmp_path / "other.npz")


def test_writer_validates_before_writing(tmp_path):
    clip = make_clip()
    clip.points = clip.points[:, :10]
    with pytest.raises(FormatError):
        clip.write(tmp_path / "clip.npz")
    assert not (tmp_path / "clip.npz").exists()
    with pytest.raises(InputError, match="written as .npz"):
        make_clip().write(tmp_path / "clip.h5")


def test_read_meta_checks_the_header_and_leaves_the_arrays_unread(tmp_path):
    clip = make_clip()
    clip.video_name = "clip.mp4"
    path = clip.write(tmp_path / "clip.npz")
    assert ConditionClip.read_meta(path) == ConditionClip.read(path).meta()
    # an array member that only fails when decompressed: read_meta never touches it, read does
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["points"] = np.array([object()], dtype=object)
    np.savez(tmp_path / "bad.npz", **arrays)
    assert ConditionClip.read_meta(tmp_path / "bad.npz")["video"] == clip.meta()["video"]
    with pytest.raises(FormatError, match="field 'points': expected shape"):
        ConditionClip.read(tmp_path / "bad.npz")  # refused from its header, before anything is unpacked
    np.savez(tmp_path / "other.npz", a=np.zeros(3))
    with pytest.raises(FormatError, match="field 'meta': missing"):
        ConditionClip.read_meta(tmp_path / "other.npz")
