"""Read and write triangle meshes and point clouds: PLY, OBJ, STL, and XYZ point clouds.

numpy only, so batch runs, the benchmark and tests need neither Blender nor
trimesh. Files are read in their own coordinates (no axis conversion), so a
mesh and a landmark file written in the same frame always agree. Polygons are
fan-triangulated; PLY and OBJ keep their vertex order (vertex ids matter for
landmark annotations); STL, which stores triangle soup, gets identical corners
merged (in np.unique's order). PLY is core/ply.py; an OBJ is read in whole-file
numpy steps where its layout allows (most files) and line by line otherwise.
Scanner files run to millions of faces: `tools/read_speed.py` times each reader.
"""
from __future__ import annotations

import itertools
import os
import re
import struct
import warnings
from dataclasses import dataclass
from typing import Optional

import numpy as np

from .errors import FileFormatError
from .ply import fan_triangulate, read_ply, write_ply

__all__ = ["MESH_EXTENSIONS", "Mesh", "read_mesh", "write_ply"]

MESH_EXTENSIONS = (".ply", ".obj", ".stl", ".xyz")


@dataclass
class Mesh:
    """Vertices (n, 3) float64 and triangles (m, 3) int64, or None for a point cloud."""

    vertices: np.ndarray
    faces: Optional[np.ndarray] = None

    @property
    def is_point_cloud(self) -> bool:
        return self.faces is None or len(self.faces) == 0


def read_mesh(path: str) -> Mesh:
    """Read a PLY, OBJ, STL or XYZ file; raise FileFormatError with the reason if it cannot."""
    ext = os.path.splitext(path)[1].lower()
    readers = {".ply": _read_ply, ".obj": _read_obj, ".stl": _read_stl, ".xyz": _read_xyz}
    if ext not in readers:
        raise FileFormatError(f"{path}: unsupported mesh format {ext or '(no extension)'}; "
                              "use PLY, OBJ, STL or XYZ")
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


def _read_ply(data: bytes) -> Mesh:
    return Mesh(*read_ply(data))


# --------------------------------------------------------------------------- OBJ

def _read_obj(data: bytes) -> Mesh:
    if data.startswith(b"\xef\xbb\xbf"):          # a UTF-8 byte-order mark (Windows tools)
        data = data[3:]
    fast = _obj_arrays(data)
    V, ids, counts, seen = fast if fast is not None else _obj_lines(data)
    # a negative id counts back from the vertices read so far; 0 is no vertex (it stays out of
    # range and is refused)
    before = np.repeat(seen, counts)
    return Mesh(V, fan_triangulate(np.where(ids > 0, ids - 1, before + ids), counts))


_AFTER_SLASH = re.compile(rb"/\S*")      # a corner's /vt/vn part: the vertex id is before it


def _obj_arrays(data: bytes):
    """The usual OBJ in whole-file steps: (vertices, face corner ids as written, corners per
    face, vertices read before each face), or None for what only _obj_lines reads (tabs,
    indented or continued lines, 'v' lines of mixed lengths, anything that does not parse)."""
    if b"\t" in data or b"\\\n" in data or b"\\\r\n" in data:
        return None
    lines = data.split(b"\n")
    head = np.array([ln[:2] for ln in lines], dtype="S2")
    if np.any(head.view(np.uint8).reshape(-1, 2)[:, 0] == ord(" ")):
        return None
    is_v, is_f = head == b"v ", head == b"f "
    vl = list(itertools.compress(lines, is_v))
    width = {len(ln.split()) for ln in vl} or {4}
    if len(width) != 1 or min(width) < 4:
        return None
    fl = list(itertools.compress(lines, is_f))
    counts = np.array([len(ln.split()) - 1 for ln in fl], dtype=np.int64)
    with warnings.catch_warnings():
        warnings.simplefilter("error")          # numpy warns, then returns what it could read
        try:
            V = np.fromstring(b" ".join(ln[2:] for ln in vl), sep=" ")
            ids = np.fromstring(_AFTER_SLASH.sub(b"", b" ".join(ln[2:] for ln in fl)),
                                dtype=np.int64, sep=" ")
        except (ValueError, DeprecationWarning):
            return None
    if len(V) != len(vl) * (min(width) - 1) or len(ids) != int(counts.sum()):
        return None
    V = V.reshape(len(vl), -1)[:, :3]
    seen = np.cumsum(is_v)[is_f].astype(np.int64)
    return V, ids, counts, seen


def _obj_lines(data: bytes):
    """_obj_arrays line by line, for every OBJ: any whitespace between tokens and before a
    keyword, and a backslash at a line's end continuing it."""
    text = data.decode("utf-8", "replace").replace("\\\r\n", " ").replace("\\\n", " ")
    verts, polys, seen = [], [], []
    for line in text.splitlines():
        head = line[:2]
        if head == "v " or head == "v\t":
            verts.append(line.split()[1:4])
        elif head == "f " or head == "f\t":
            polys.append(line.split()[1:])
            seen.append(len(verts))
        elif line[:1] in (" ", "\t"):
            tok = line.split()
            if tok and tok[0] == "v":
                verts.append(tok[1:4])
            elif tok and tok[0] == "f":
                polys.append(tok[1:])
                seen.append(len(verts))
    short = next((i for i, v in enumerate(verts) if len(v) < 3), None)
    if short is not None:
        raise FileFormatError(f"vertex {short + 1} ('v' line) has fewer than 3 coordinates")
    V = np.array(verts, dtype=np.float64).reshape(-1, 3)
    counts = np.array([len(p) for p in polys], dtype=np.int64)
    ids = np.array([int(t.partition("/")[0]) for p in polys for t in p], dtype=np.int64)
    return V, ids, counts, np.array(seen, dtype=np.int64)


# --------------------------------------------------------------------------- STL

def _read_stl(data: bytes) -> Mesh:
    n = struct.unpack("<I", data[80:84])[0] if len(data) >= 84 else 0
    if len(data) >= 84 and len(data) == 84 + 50 * n:
        corners = _stl_binary(data, n)
    else:
        if _STL_FACET.search(data):
            corners = _stl_ascii(data)
        elif n and len(data) > 84 + 50 * n:
            corners = _stl_binary(data, n)      # some exporters pad a binary STL's end
        else:
            raise FileFormatError("neither a binary STL nor an ASCII STL")
    V, inv = _unique_rows(corners)
    F = inv.reshape(-1, 3).astype(np.int64)
    F = F[(F[:, 0] != F[:, 1]) & (F[:, 1] != F[:, 2]) & (F[:, 0] != F[:, 2])]
    return Mesh(V, F if len(F) else None)


_STL_FACET = re.compile(rb"(?i)facet")
_STL_VERTEX = re.compile(rb"(?im)^[ \t]*vertex[ \t]+(\S+[ \t]+\S+[ \t]+\S+)")


def _stl_ascii(data):
    """An ASCII STL's corners: each 'vertex x y z' line (keywords in any case)."""
    found = _STL_VERTEX.findall(data)
    try:
        corners = np.array(b" ".join(found).split(), dtype=np.float64).reshape(-1, 3)
    except ValueError:
        raise FileFormatError("a 'vertex' line whose coordinates are not numbers") from None
    if len(corners) % 3:
        raise FileFormatError("an ASCII STL facet without three vertices")
    return corners


def _stl_binary(data, n):
    rec = np.dtype([("n", "<f4", (3,)), ("v", "<f4", (3, 3)), ("a", "<u2")])
    return np.frombuffer(data, dtype=rec, count=n, offset=84)["v"].reshape(-1, 3)


def _unique_rows(P):
    """np.unique(P, axis=0, return_inverse=True) for float32 or float64 rows, as float64: the
    distinct rows in lexicographic order and each row's index among them. np.unique sorts rows
    as records (11 s for a million-triangle STL); this is one lexsort, on two integer keys for
    float32 (a binary STL's corners): x and y bits packed into one, order-preserving."""
    if len(P) == 0:
        return np.zeros((0, 3)), np.zeros(0, np.int64)
    if P.dtype == np.float32:
        bits = (P + np.float32(0)).view(np.uint32).astype(np.uint64)   # -0 + 0 is +0
        bits = np.where(bits >> 31 == 1, ~bits & 0xFFFFFFFF, bits | 0x80000000)
        order = np.lexsort((bits[:, 2], (bits[:, 0] << 32) | bits[:, 1]))
    else:
        order = np.lexsort(P.T[::-1])
    S = P[order]
    new = np.ones(len(S), dtype=bool)
    new[1:] = np.any(S[1:] != S[:-1], axis=1)
    inv = np.empty(len(P), dtype=np.int64)
    inv[order] = np.cumsum(new) - 1
    return S[new].astype(np.float64), inv


# --------------------------------------------------------------------------- XYZ

def _read_xyz(data: bytes) -> Mesh:
    """A point cloud as text (a scanner's or CloudCompare's ASCII export): one point per line,
    x y z first and anything after (normals, colours) ignored, separated by spaces, tabs or
    commas; lines starting with # or // are comments, and a first line of words a header."""
    lines = [ln for ln in data.replace(b",", b" ").replace(b"\t", b" ").split(b"\n")
             if ln.strip() and not ln.lstrip().startswith((b"#", b"//"))]
    if lines and not _is_number(lines[0].split()[0]):
        lines = lines[1:]                        # "x y z nx ny nz"
    if not lines:
        return Mesh(np.zeros((0, 3)), None)
    widths = np.array([len(ln.split()) for ln in lines])
    short = np.flatnonzero(widths < 3)
    if len(short):
        raise FileFormatError(f"point {short[0] + 1} has fewer than 3 coordinates "
                              f"({lines[short[0]].strip().decode('ascii', 'replace')!r})")
    try:
        if not np.all(widths == widths[0]):
            raise ValueError
        P = np.array(b" ".join(lines).split(), dtype=np.float64).reshape(len(lines), -1)[:, :3]
    except ValueError:                           # rows of several lengths, or words after x y z
        first = [ln.split()[:3] for ln in lines]
        try:
            P = np.array(first, dtype=np.float64)
        except ValueError:
            bad = next(i for i, t in enumerate(first) if not all(map(_is_number, t)))
            raise FileFormatError(f"point {bad + 1} is not three numbers "
                                  f"({lines[bad].strip().decode('ascii', 'replace')!r})") from None
    return Mesh(np.ascontiguousarray(P), None)


def _is_number(token: bytes) -> bool:
    try:
        float(token)
        return True
    except ValueError:
        return False
