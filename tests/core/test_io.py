"""Mesh and landmark files: read what the project writes, and the shared data."""
import os

import numpy as np
import pytest

from footlandmarks.core.errors import FileFormatError
from footlandmarks.core.landmarks import (landmark_error, read_landmarks, write_landmarks_csv,
                                          write_landmarks_json)
from footlandmarks.core.meshio import read_mesh, write_ply


def test_ply_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    V = rng.random((50, 3))
    F = rng.integers(0, 50, (30, 3))
    write_ply(str(tmp_path / "m.ply"), V, F)
    m = read_mesh(str(tmp_path / "m.ply"))
    assert np.allclose(m.vertices, V, atol=1e-6) and np.array_equal(m.faces, F)
    write_ply(str(tmp_path / "p.ply"), V)
    assert read_mesh(str(tmp_path / "p.ply")).faces is None


def test_ascii_ply_obj_and_stl(tmp_path):
    (tmp_path / "a.ply").write_text(
        "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\n"
        "property float z\nproperty uchar red\nelement face 1\nproperty list uchar int vertex_indices\n"
        "end_header\n0 0 0 1\n1 0 0 1\n1 1 0 1\n0 1 0 1\n4 0 1 2 3\n")
    m = read_mesh(str(tmp_path / "a.ply"))
    assert m.vertices.shape == (4, 3) and m.faces.tolist() == [[0, 1, 2], [0, 2, 3]]
    (tmp_path / "a.obj").write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvn 0 0 1\nf 1//1 2//1 3//1 4//1\nf -1 -2 -3\n")
    m = read_mesh(str(tmp_path / "a.obj"))
    assert m.faces.tolist() == [[0, 1, 2], [0, 2, 3], [3, 2, 1]]
    (tmp_path / "a.stl").write_text(
        "solid t\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 1 1 0\nendloop\nendfacet\n"
        "facet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 1 0\nvertex 0 1 0\nendloop\nendfacet\nendsolid\n")
    m = read_mesh(str(tmp_path / "a.stl"))
    assert m.vertices.shape == (4, 3) and m.faces.shape == (2, 3)     # shared corners merged


def test_shared_data_reads(data_dir, standard_dir):
    t = read_mesh(os.path.join(data_dir, "find_template", "template.obj"))
    assert t.vertices.shape == (44395, 3) and t.faces.shape == (88786, 3)
    s = read_mesh(os.path.join(data_dir, "scans", "dupontgu_left_foot.stl"))
    assert s.faces is not None and 5000 < len(s.vertices) < 8000
    c = read_mesh(os.path.join(standard_dir, "cases", "case_000.ply"))
    assert c.is_point_cloud and len(c.vertices) == 5000


@pytest.mark.parametrize("content, ext, message", [
    (b"not a mesh", ".ply", "not a PLY"),
    (b"ply\nformat binary_little_endian 1.0\nelement vertex 10\nproperty float x\nend_header\n", ".ply",
     "no 'y' property"),
    (b"ply\nformat binary_little_endian 1.0\nelement vertex 10\nproperty float x\nproperty float y\n"
     b"property float z\nend_header\n\x00\x00", ".ply", "truncated"),
    (b"", ".stl", "neither a binary STL"),
    (b"hello", ".xyz", "unsupported"),
])
def test_bad_mesh_files(tmp_path, content, ext, message):
    p = tmp_path / ("bad" + ext)
    p.write_bytes(content)
    with pytest.raises(FileFormatError, match=message):
        read_mesh(str(p))


def test_missing_file(tmp_path):
    with pytest.raises(FileFormatError, match="no such file"):
        read_mesh("/nonexistent/scan.ply")
    (tmp_path / "scans.stl").mkdir()              # a folder that is named like a scan
    with pytest.raises(FileFormatError, match="a folder, not a file"):
        read_mesh(str(tmp_path / "scans.stl"))


def test_landmark_json_and_csv_round_trip(tmp_path):
    lm = {"heel": np.array([0.1, 0.2, 0.3]), "big_toe_tip": np.array([1.0, 2.0, 3.0])}
    write_landmarks_json(str(tmp_path / "l.json"), lm, units="m")
    write_landmarks_csv(str(tmp_path / "l.csv"), lm, {"distance": {"heel": 0.5}})
    for f in ("l.json", "l.csv"):
        back = read_landmarks(str(tmp_path / f))
        assert list(back) == list(lm) and all(np.allclose(back[k], lm[k]) for k in lm)


def test_landmark_csv_without_header_and_bad_rows(tmp_path):
    (tmp_path / "a.csv").write_text("heel,1,2,3\ntoe,4,5,6\n")
    assert list(read_landmarks(str(tmp_path / "a.csv"))) == ["heel", "toe"]
    (tmp_path / "b.csv").write_text("name,x,y,z\nheel,1,2\n")
    with pytest.raises(FileFormatError, match="row 2"):
        read_landmarks(str(tmp_path / "b.csv"))
    (tmp_path / "c.csv").write_text("heel,1,2,3\nheel,1,2,3\n")
    with pytest.raises(FileFormatError, match="twice"):
        read_landmarks(str(tmp_path / "c.csv"))
    (tmp_path / "d.json").write_text("{bad json")
    with pytest.raises(FileFormatError, match="invalid JSON"):
        read_landmarks(str(tmp_path / "d.json"))


def test_landmark_error_metric():
    e, per = landmark_error({"a": [0, 0, 0], "b": [0, 0, 1]}, {"a": [0, 0, 0.001], "b": [0, 0, 1]}, 1000.0)
    assert e == pytest.approx(0.5) and per["a"] == pytest.approx(1.0)
