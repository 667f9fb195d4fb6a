"""Physical metrics on analytic shapes: a sphere pushed into a box."""

import math

import numpy as np
import pytest

o3d = pytest.importorskip("open3d")

from hoicap.errors import InputError  # noqa: E402
from hoicap.evaluate.metrics.physical import (  # noqa: E402
    TriMesh,
    contact_ratio,
    penetration_depth_cm,
    penetration_volume_cm3,
    physical_metrics,
)


def _mesh(m) -> TriMesh:
    return TriMesh(np.asarray(m.vertices), np.asarray(m.triangles))


def _box() -> TriMesh:
    return _mesh(o3d.geometry.TriangleMesh.create_box(0.1, 0.1, 0.1))  # 10 cm cube, top face at z = 0.1 m


def _sphere(z: float, r: float = 0.03) -> TriMesh:
    s = o3d.geometry.TriangleMesh.create_sphere(r, resolution=40)  # poles on the z axis
    s.translate((0.05, 0.05, z))
    return _mesh(s)


def test_sphere_in_box_depth_and_volume():
    r, h = 0.03, 0.01  # the sphere dips 1 cm below the top face
    sphere = _sphere(0.1 + r - h)
    assert penetration_depth_cm(sphere.vertices, _box()) == pytest.approx(1.0, abs=1e-4)
    cap = math.pi * (h * 100) ** 2 * (3 * r * 100 - h * 100) / 3  # spherical cap, cm^3
    assert penetration_volume_cm3(sphere, _box()) == pytest.approx(cap, rel=0.02)


def test_separated_and_contact():
    far = _sphere(0.2)
    assert penetration_depth_cm(far.vertices, _box()) == 0.0
    assert penetration_volume_cm3(far, _box()) == 0.0
    # 10 points 2 mm above the top face, 30 points 2 cm above: contact ratio 1/4
    pts = np.array([[0.05, 0.05, 0.102]] * 10 + [[0.05, 0.05, 0.12]] * 30)
    assert contact_ratio(pts, _box()) == pytest.approx(0.25)
    assert contact_ratio(np.array([[0.05, 0.05, 0.05]]), _box()) == 1.0  # inside counts as contact


def test_sequence_aggregation():
    seq = [_sphere(0.2), _sphere(0.125), _sphere(0.115)]  # depth 0, 0.5 cm, 1.5 cm
    out = physical_metrics([s.vertices for s in seq], _box(), hand_meshes=seq)
    assert out["penetration_depth_cm"] == pytest.approx(1.5, abs=1e-4)
    assert out["per_frame"]["penetration_depth_cm"][0] == 0.0
    assert out["penetration_volume_cm3_max"] == pytest.approx(out["per_frame"]["penetration_volume_cm3"][2])
    assert out["penetration_volume_cm3"] == pytest.approx(np.mean(out["per_frame"]["penetration_volume_cm3"]))


def test_failures_raise_instead_of_returning_zero():
    box = _box()
    open_box = TriMesh(box.vertices, box.faces[:-1])
    with pytest.raises(InputError, match="not closed"):
        penetration_depth_cm(np.zeros((3, 3)), open_box)
    with pytest.raises(InputError, match="NaN"):
        contact_ratio(np.array([[np.nan, 0, 0]]), box)
    with pytest.raises(InputError, match=r"\[N > 0, 3\]"):
        penetration_depth_cm(np.zeros((0, 3)), box)
    with pytest.raises(InputError, match="out of range"):
        penetration_depth_cm(np.zeros((3, 3)), TriMesh(box.vertices, box.faces + 100))
    with pytest.raises(InputError, match="in metres"):
        penetration_volume_cm3(TriMesh(box.vertices * 100, box.faces), TriMesh(box.vertices * 100, box.faces))
    with pytest.raises(InputError, match="at least one frame"):
        physical_metrics([], box)
