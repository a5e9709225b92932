"""Read and write triangle meshes and point clouds: PLY, OBJ, STL.

numpy only, so batch runs, the benchmark and tests need neither Blender nor
trimesh. Files are read in their own coordinates (no axis conversion), so a
mesh and a landmark file written in the same frame always agree. Polygons are
fan-triangulated; PLY and OBJ keep their vertex order (vertex ids matter for
landmark annotations); STL, which stores triangle soup, gets identical corners
merged.
"""
from __future__ import annotations

import os
import struct
from dataclasses import dataclass
from typing import Optional

import numpy as np

from .errors import FileFormatError

MESH_EXTENSIONS = (".ply", ".obj", ".stl")


@dataclass
class Mesh:
    """Vertices (n, 3) float64 and triangles (m, 3) int64, or None for a point cloud."""

    vertices: np.ndarray
    faces: Optional[np.ndarray] = None

    @property
    def is_point_cloud(self) -> bool:
        return self.faces is None or len(self.faces) == 0


def read_mesh(path: str) -> Mesh:
    """Read a PLY, OBJ or STL file; raise FileFormatError with the reason if it cannot."""
    ext = os.path.splitext(path)[1].lower()
    readers = {".ply": _read_ply, ".obj": _read_obj, ".stl": _read_stl}
    if ext not in readers:
        raise FileFormatError(
            f"{path}: unsupported mesh format {ext or '(no extension)'}; use PLY, OBJ or STL")
    if not os.path.isfile(path):
        what = "a folder, not a file" if os.path.isdir(path) else "no such file"
        raise FileFormatError(f"{path}: {what}")
    try:
        with open(path, "rb") as f:
            data = f.read()
        mesh = readers[ext](data)
    except FileFormatError as e:
        raise FileFormatError(f"{path}: {e}") from None
    except (ValueError, IndexError, struct.error, UnicodeDecodeError) as e:
        raise FileFormatError(f"{path}: cannot parse {ext[1:].upper()} file ({e})") from None
    if len(mesh.vertices) == 0:
        raise FileFormatError(f"{path}: the file holds no vertices")
    if mesh.faces is not None and len(mesh.faces):
        if mesh.faces.min() < 0 or mesh.faces.max() >= len(mesh.vertices):
            raise FileFormatError(f"{path}: faces index vertices that do not exist")
    elif mesh.faces is not None:
        mesh.faces = None
    return mesh


def write_ply(path: str, vertices, faces=None) -> None:
    """Write a binary little-endian PLY (float32 coordinates, int32 triangles)."""
    V = np.ascontiguousarray(vertices, dtype="<f4").reshape(-1, 3)
    F = None if faces is None else np.ascontiguousarray(faces, dtype="<i4").reshape(-1, 3)
    header = ["ply", "format binary_little_endian 1.0", "comment footlandmarks",
              f"element vertex {len(V)}", "property float x", "property float y", "property float z"]
    if F is not None:
        header += [f"element face {len(F)}", "property list uchar int vertex_indices"]
    header.append("end_header")
    with open(path, "wb") as f:
        f.write(("\n".join(header) + "\n").encode("ascii"))
        f.write(V.tobytes())
        if F is not None:
            rec = np.empty(len(F), dtype=[("n", "u1"), ("v", "<i4", (3,))])
            rec["n"] = 3
            rec["v"] = F
            f.write(rec.tobytes())


# --------------------------------------------------------------------------- PLY

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}


def _read_ply(data: bytes) -> Mesh:
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise FileFormatError("not a PLY file (no 'ply' magic or no end_header)")
    nl = data.find(b"\n", end)
    body = data[nl + 1:]
    lines = data[:end].decode("ascii", "replace").splitlines()
    fmt = None
    elements = []  # [name, count, [(prop_name, type) or (prop_name, ('list', count_t, item_t))]]
    for line in lines[1:]:
        tok = line.split()
        if not tok:
            continue
        if tok[0] == "format":
            fmt = tok[1]
        elif tok[0] == "element":
            elements.append([tok[1], int(tok[2]), []])
        elif tok[0] == "property":
            if not elements:
                raise FileFormatError("property before any element")
            if tok[1] == "list":
                elements[-1][2].append((tok[4], ("list", _ply_t(tok[2]), _ply_t(tok[3]))))
            else:
                elements[-1][2].append((tok[2], _ply_t(tok[1])))
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise FileFormatError(f"unknown PLY format {fmt!r}")
    if fmt == "ascii":
        return _read_ply_ascii(body, elements)
    order = "<" if fmt == "binary_little_endian" else ">"
    return _read_ply_binary(body, elements, order)


def _ply_t(name):
    if name not in _PLY_TYPES:
        raise FileFormatError(f"unknown PLY property type {name!r}")
    return _PLY_TYPES[name]


def _xyz_columns(props):
    names = [p[0] for p in props]
    for axis in "xyz":
        if axis not in names:
            raise FileFormatError(f"vertex element has no '{axis}' property")
    return [names.index(a) for a in "xyz"]


def _read_ply_binary(body, elements, order):
    pos = 0
    vertices, faces = None, None
    for name, count, props in elements:
        has_list = any(isinstance(t, tuple) for _, t in props)
        if not has_list:
            if name == "vertex":
                _xyz_columns(props)
            dt = np.dtype([(p, order + t) for p, t in props])
            if len(body) - pos < dt.itemsize * count:
                raise FileFormatError(f"the file ends inside its '{name}' data (truncated?)")
            arr = np.frombuffer(body, dtype=dt, count=count, offset=pos)
            pos += dt.itemsize * count
            if name == "vertex":
                vertices = np.stack([arr[a].astype(np.float64) for a in "xyz"], axis=1) \
                    if count else np.zeros((0, 3))
            continue
        if name == "face" and len(props) == 1:
            # fast path: every face a triangle with the same count type
            _, (_, ct, it) = props[0]
            rec = np.dtype([("n", order + ct), ("v", order + it, (3,))])
            if count and len(body) - pos >= rec.itemsize * count:
                arr = np.frombuffer(body, dtype=rec, count=count, offset=pos)
                if np.all(arr["n"] == 3):
                    faces = arr["v"].astype(np.int64)
                    pos += rec.itemsize * count
                    continue
        # general path: walk record by record
        polys = []
        for _ in range(count):
            poly = None
            for pname, t in props:
                if isinstance(t, tuple):
                    _, ct, it = t
                    n = int(np.frombuffer(body, order + ct, 1, pos)[0])
                    pos += np.dtype(ct).itemsize
                    vals = np.frombuffer(body, order + it, n, pos)
                    pos += np.dtype(it).itemsize * n
                    if pname in ("vertex_indices", "vertex_index"):
                        poly = vals
                else:
                    pos += np.dtype(t).itemsize
            if name == "face" and poly is not None:
                polys.append(poly)
        if name == "face":
            faces = _triangulate(polys)
    if vertices is None:
        raise FileFormatError("no vertex element")
    return Mesh(vertices, faces)


def _read_ply_ascii(body, elements):
    tokens = body.split()
    pos = 0
    vertices, faces = None, None
    for name, count, props in elements:
        has_list = any(isinstance(t, tuple) for _, t in props)
        if not has_list:
            n = len(props) * count
            arr = np.array(tokens[pos:pos + n], dtype=np.float64).reshape(count, len(props))
            pos += n
            if name == "vertex":
                vertices = arr[:, _xyz_columns(props)]
            continue
        polys = []
        for _ in range(count):
            poly = None
            for pname, t in props:
                if isinstance(t, tuple):
                    n = int(tokens[pos])
                    vals = np.array(tokens[pos + 1:pos + 1 + n], dtype=np.int64)
                    pos += 1 + n
                    if pname in ("vertex_indices", "vertex_index"):
                        poly = vals
                else:
                    pos += 1
            if name == "face" and poly is not None:
                polys.append(poly)
        if name == "face":
            faces = _triangulate(polys)
    if vertices is None:
        raise FileFormatError("no vertex element")
    return Mesh(vertices, faces)


def _triangulate(polys):
    tris = []
    for p in polys:
        p = np.asarray(p, dtype=np.int64)
        if len(p) < 3:
            continue
        for k in range(1, len(p) - 1):
            tris.append((p[0], p[k], p[k + 1]))
    return np.array(tris, dtype=np.int64).reshape(-1, 3) if tris else None


# --------------------------------------------------------------------------- OBJ

def _read_obj(data: bytes) -> Mesh:
    verts, polys = [], []
    for raw in data.decode("utf-8", "replace").splitlines():
        if raw.startswith("v "):
            verts.append(raw.split()[1:4])
        elif raw.startswith("f "):
            idx = [int(tok.split("/")[0]) for tok in raw.split()[1:]]
            n = len(verts)
            polys.append([i - 1 if i > 0 else n + i for i in idx])
    V = np.array(verts, dtype=np.float64).reshape(-1, 3)
    return Mesh(V, _triangulate(polys))


# --------------------------------------------------------------------------- STL

def _read_stl(data: bytes) -> Mesh:
    binary = len(data) >= 84 and 84 + 50 * struct.unpack("<I", data[80:84])[0] == len(data)
    if binary:
        n = struct.unpack("<I", data[80:84])[0]
        rec = np.dtype([("n", "<f4", (3,)), ("v", "<f4", (3, 3)), ("a", "<u2")])
        corners = np.frombuffer(data, dtype=rec, count=n, offset=84)["v"].reshape(-1, 3)
    else:
        text = data.decode("ascii", "replace")
        if "facet" not in text:
            raise FileFormatError("neither a binary STL nor an ASCII STL")
        corners = np.array([ln.split()[1:4] for ln in text.splitlines()
                            if ln.strip().startswith("vertex")], dtype=np.float64)
    corners = corners.astype(np.float64)
    V, inv = np.unique(corners, axis=0, return_inverse=True)
    F = inv.reshape(-1, 3).astype(np.int64)
    F = F[(F[:, 0] != F[:, 1]) & (F[:, 1] != F[:, 2]) & (F[:, 0] != F[:, 2])]
    return Mesh(V, F if len(F) else None)
