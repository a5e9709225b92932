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
    (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\n"
     b"property list uchar float uv\nend_header\n0 0 0 2 1 1\n", ".ply", "vertex element has a list"),
    (b"solid t\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nendloop\nendfacet\n", ".stl",
     "without three vertices"),
    (b"v 0 0 0\nv 1 0\nv 0 1 0\nf 1 2 3\n", ".obj", "vertex 2 .* fewer than 3"),
    (b"solid t\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 0 one 0\nendloop\n"
     b"endfacet\n", ".stl", "not numbers"),
    (b"", ".stl", "neither a binary STL"),
    (b"hello", ".pcd", "unsupported"),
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


def _fan_reference(polys):
    return [[p[0], p[k], p[k + 1]] for p in polys for k in range(1, len(p) - 1)]


def _ply_mixed(path, V, polys, fmt):
    """A PLY whose faces mix triangles, quads, pentagons and a two-corner face, with a face
    property before the index list and a float texcoord list after it (as MeshLab writes)."""
    head = ["ply", f"format {fmt} 1.0", f"element vertex {len(V)}", "property float x",
            "property float y", "property float z", f"element face {len(polys)}",
            "property uchar flags", "property list uchar int vertex_indices",
            "property list uchar float texcoord", "end_header"]
    o = ">" if fmt == "binary_big_endian" else "<"
    if fmt == "ascii":
        rows = [" ".join(f"{x:.6f}" for x in v) for v in V]
        rows += [f"7 {len(p)} " + " ".join(map(str, p)) + " 2 0.5 0.25" for p in polys]
        body = ("\n".join(rows) + "\n").encode()
    else:
        body = np.asarray(V, o + "f4").tobytes()
        for p in polys:
            body += (bytes([7, len(p)]) + np.asarray(p, o + "i4").tobytes() + bytes([2])
                     + np.asarray([0.5, 0.25], o + "f4").tobytes())
    path.write_bytes(("\n".join(head) + "\n").encode() + body)


@pytest.mark.parametrize("fmt", ["ascii", "binary_little_endian", "binary_big_endian"])
def test_ply_faces_of_mixed_sizes_and_extra_properties(tmp_path, fmt):
    V = np.arange(24, dtype=float).reshape(8, 3)
    mixed = [[0, 1, 2], [0, 2, 3, 4], [1, 2], [3, 4, 5, 6, 7], [7, 6, 5]]
    _ply_mixed(tmp_path / "mixed.ply", V, mixed, fmt)
    m = read_mesh(str(tmp_path / "mixed.ply"))
    assert np.allclose(m.vertices, V) and m.faces.tolist() == _fan_reference(mixed)
    quads = [[0, 1, 2, 3], [4, 5, 6, 7], [7, 6, 5, 4]]      # one size: read as one table
    _ply_mixed(tmp_path / "quads.ply", V, quads, fmt)
    assert read_mesh(str(tmp_path / "quads.ply")).faces.tolist() == _fan_reference(quads)
    data = (tmp_path / "mixed.ply").read_bytes()
    (tmp_path / "cut.ply").write_bytes(data[:-12])
    with pytest.raises(FileFormatError, match="truncated|cannot parse"):
        read_mesh(str(tmp_path / "cut.ply"))


def test_obj_with_tabs_indents_continued_lines_and_crlf(tmp_path):
    (tmp_path / "t.obj").write_bytes(
        b"# exported\r\nv\t0 0 0\r\n  v 1 0 0\r\nv 1 1 0 0.5 0.5 0.5\r\nv 0 1 \\\r\n 0\r\n"
        b"vt 0 0\r\nvn 0 0 1\r\ng part\r\nf\t1/1/1 2/1/1 3/1/1 4/1/1\r\n\tf -4 -2 -3\r\nl 1 2\r\n")
    m = read_mesh(str(tmp_path / "t.obj"))
    assert m.vertices.tolist() == [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]]
    assert m.faces.tolist() == [[0, 1, 2], [0, 2, 3], [0, 2, 1]]


def test_stl_ascii_in_capitals_and_binary_with_padding(tmp_path):
    (tmp_path / "c.stl").write_bytes(
        b"SOLID part\r\n FACET NORMAL 0 0 1\r\n  OUTER LOOP\r\n   VERTEX 0 0 0\r\n   VERTEX 1 0 0\r\n"
        b"   VERTEX 0 1 0\r\n  ENDLOOP\r\n ENDFACET\r\nENDSOLID part\r\n")
    m = read_mesh(str(tmp_path / "c.stl"))
    assert m.vertices.shape == (3, 3) and m.faces.shape == (1, 3)
    tris = np.array([[[0, 0, 0], [1, 0, 0], [1, 1, 0]], [[0, 0, 0], [1, 1, 0], [0, 1, 0]]], "<f4")
    rec = np.zeros(2, [("n", "<f4", (3,)), ("v", "<f4", (3, 3)), ("a", "<u2")])
    rec["v"] = tris
    binary = b"solid but binary".ljust(80, b" ") + np.array([2], "<u4").tobytes() + rec.tobytes()
    for tail in (b"", b"\x00" * 7):
        (tmp_path / "b.stl").write_bytes(binary + tail)
        m = read_mesh(str(tmp_path / "b.stl"))
        assert m.vertices.shape == (4, 3) and m.faces.shape == (2, 3)
        assert np.array_equal(m.vertices[m.faces], tris.astype(float))


def test_stl_corners_merge_as_numpy_unique_does():
    from footlandmarks.core.meshio import _unique_rows
    rng = np.random.default_rng(3)
    for dtype in (np.float32, np.float64):
        P = (rng.integers(-3, 4, (2000, 3)) * 0.25).astype(dtype)
        P[rng.random(2000) < 0.2] *= -1      # -0.0 beside 0.0
        V, inv = _unique_rows(P)
        U, uinv = np.unique(P.astype(np.float64), axis=0, return_inverse=True)
        assert np.array_equal(V, U) and np.array_equal(inv, uinv.ravel())
        assert np.array_equal(V[inv], P.astype(np.float64))


def test_obj_with_colours_normals_and_negative_ids_whole_file_path(tmp_path):
    from footlandmarks.core import meshio
    data = (b"mtllib foot.mtl\r\nv 0 0 0 0.5 0.5 0.5\r\nv 1 0 0 0.5 0.5 0.5\r\nvn 0 0 1\r\n"
            b"v 1 1 0 1 0 0\r\nv 0 1 0 1 0 0\r\nvt 0.5 0.5\r\nf 1//1 2//1 3//1 4//1\r\n"
            b"f -1/1/1 -2/1/1 -3/1/1\r\nv 2 2 2 0 0 0\r\nf -1 -2 -3\r\n")
    assert meshio._obj_arrays(data) is not None           # the whole-file reader takes it
    (tmp_path / "c.obj").write_bytes(data)
    m = read_mesh(str(tmp_path / "c.obj"))
    assert m.vertices.tolist() == [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 2, 2]]
    assert m.faces.tolist() == [[0, 1, 2], [0, 2, 3], [3, 2, 1], [4, 3, 2]]
    mixed = data.replace(b"v 2 2 2 0 0 0", b"v 2 2 2")          # 'v' lines of two lengths
    assert meshio._obj_arrays(mixed) is None                 # left to the line reader
    (tmp_path / "m.obj").write_bytes(mixed)
    assert read_mesh(str(tmp_path / "m.obj")).vertices.tolist() == m.vertices.tolist()
    bad = data.replace(b"f -1 -2 -3", b"f -1 -2 x")           # a corner that is no id
    assert meshio._obj_arrays(bad) is None
    (tmp_path / "b.obj").write_bytes(bad)
    with pytest.raises(FileFormatError, match="cannot parse OBJ"):
        read_mesh(str(tmp_path / "b.obj"))


def test_xyz_point_clouds(tmp_path):
    (tmp_path / "a.xyz").write_bytes(
        b"// exported by a scanner\r\nx y z nx ny nz\r\n0.1 0.2 0.3 0 0 1\r\n1.5\t2.5\t3.5\t0\t0\t1\r\n"
        b"# a comment\r\n\r\n-1,-2,-3,0,1,0\r\n")
    m = read_mesh(str(tmp_path / "a.xyz"))
    assert m.faces is None and m.vertices.tolist() == [[0.1, 0.2, 0.3], [1.5, 2.5, 3.5], [-1, -2, -3]]
    (tmp_path / "b.xyz").write_text("0 0 0\n1 0 0 255 0 0\n0 1 0 red\n")     # rows of several kinds
    assert read_mesh(str(tmp_path / "b.xyz")).vertices.tolist() == [[0, 0, 0], [1, 0, 0], [0, 1, 0]]
    (tmp_path / "c.xyz").write_text("0 0 0\n1 0\n")
    with pytest.raises(FileFormatError, match="point 2 has fewer than 3"):
        read_mesh(str(tmp_path / "c.xyz"))
    (tmp_path / "d.xyz").write_text("0 0 0\n1 0 zero\n")
    with pytest.raises(FileFormatError, match="point 2 is not three numbers"):
        read_mesh(str(tmp_path / "d.xyz"))
    (tmp_path / "e.xyz").write_text("# nothing\n")
    with pytest.raises(FileFormatError, match="holds no vertices"):
        read_mesh(str(tmp_path / "e.xyz"))
