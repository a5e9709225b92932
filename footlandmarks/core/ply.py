"""PLY files: read (ASCII and binary, any element layout, polygons fan-triangulated) and write.

numpy only. Faces of one size (all triangles, all quads) are read as one array; mixed sizes
are walked record by record for their offsets and then gathered in one go.
"""
from __future__ import annotations

import struct

import numpy as np

from .errors import FileFormatError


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


_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}


def read_ply(data: bytes):
    """(vertices (n, 3) float64, triangles (m, 3) int64 or None) of a PLY file's bytes."""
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
        if name == "vertex":
            raise FileFormatError("the vertex element has a list property; write the vertices "
                                  "without it (x, y, z and scalar properties only)")
        ids, counts, pos = _binary_lists(body, pos, count, props, order, name)
        if name == "face" and ids is not None:
            faces = fan_triangulate(ids, counts)
    if vertices is None:
        raise FileFormatError("no vertex element")
    return vertices, faces


def _index_list(props):
    """Position of the vertex-index list among an element's properties, or None."""
    for i, (pname, t) in enumerate(props):
        if isinstance(t, tuple) and pname in ("vertex_indices", "vertex_index"):
            return i
    return None


def _binary_lists(body, pos, count, props, order, name):
    """Read an element whose records hold lists: (the vertex-index lists' ids flattened, each
    record's corner count, the end of the element); ids None without such a list. Records whose
    lists all have the first record's lengths (all triangles, all quads) are read as one array;
    mixed ones are walked record by record."""
    which = _index_list(props)
    if count == 0:
        return None, None, pos
    steps = _list_steps(props, order)
    first = _walk_binary(body, pos, 1, steps, name)[2]
    fields = []
    for i, (_, t) in enumerate(props):
        if isinstance(t, tuple):
            fields += [(f"n{i}", order + t[1]), (f"v{i}", order + t[2], (first[i],))]
        else:
            fields.append((f"s{i}", order + t))
    rec = np.dtype(fields)
    if len(body) - pos >= rec.itemsize * count:
        arr = np.frombuffer(body, dtype=rec, count=count, offset=pos)
        if all(np.all(arr[f"n{i}"] == first[i]) for i in first):
            end = pos + rec.itemsize * count
            if which is None:
                return None, None, end
            ids = arr[f"v{which}"].reshape(count, -1).astype(np.int64)
            return ids.ravel(), np.full(count, ids.shape[1], np.int64), end
    starts, lens, _, end = _walk_binary(body, pos, count, steps, name, which)
    if which is None:
        return None, None, end
    it = np.dtype(order + steps[which][2])
    within = np.arange(int(lens.sum())) - np.repeat(np.cumsum(lens) - lens, lens)
    offsets = np.repeat(starts, lens) + within * it.itemsize
    raw = np.frombuffer(body, np.uint8)[offsets[:, None] + np.arange(it.itemsize)]
    return raw.view(it).ravel().astype(np.int64), lens, end


def _list_steps(props, order):
    """Per property: (struct of its list count, item size, item type), or (None, size, type)."""
    steps = []
    for _, t in props:
        if isinstance(t, tuple):
            _, ct, it = t
            steps.append((struct.Struct(order + _STRUCT[ct]), np.dtype(it).itemsize, it))
        else:
            steps.append((None, np.dtype(t).itemsize, t))
    return steps


def _walk_binary(body, pos, count, steps, name, which=None):
    """Walk `count` records from byte `pos`: (each record's byte start of list `which`, its
    length, {list property: its length in the last record}, the end of the records)."""
    starts = np.zeros(count, np.int64)
    lens = np.zeros(count, np.int64)
    last = {}
    try:
        for r in range(count):
            for i, (fmt, size, _) in enumerate(steps):
                if fmt is None:
                    pos += size
                    continue
                n = fmt.unpack_from(body, pos)[0]
                pos += fmt.size
                if i == which:
                    starts[r], lens[r] = pos, n
                last[i] = n
                pos += size * n
    except struct.error:
        pos = len(body) + 1
    if pos > len(body):
        raise FileFormatError(f"the file ends inside its '{name}' data (truncated?)")
    return starts, lens, last, pos


_STRUCT = {"i1": "b", "u1": "B", "i2": "h", "u2": "H", "i4": "i", "u4": "I", "f4": "f", "f8": "d"}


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
        if name == "vertex":
            raise FileFormatError("the vertex element has a list property; write the vertices "
                                  "without it (x, y, z and scalar properties only)")
        ids, counts, pos = _ascii_lists(tokens, pos, count, props, name)
        if name == "face" and ids is not None:
            faces = fan_triangulate(ids, counts)
    if vertices is None:
        raise FileFormatError("no vertex element")
    return vertices, faces


def _ascii_lists(tokens, pos, count, props, name):
    """The ASCII twin of _binary_lists: (index-list ids flattened, corner counts, end token)."""
    which = _index_list(props)
    if count == 0:
        return None, None, pos
    at_list = [i for i, (_, t) in enumerate(props) if isinstance(t, tuple)]
    first = _walk_ascii(tokens, pos, 1, props, name)[2]
    # the same lengths in every record (all triangles, all quads): one (count, width) table
    width, column = 0, {}
    for i, (_, t) in enumerate(props):
        column[i] = width
        width += 1 + first[i] if i in first else 1
    if len(tokens) - pos >= width * count:
        table = np.array(tokens[pos:pos + width * count]).reshape(count, width)
        if all(np.all(table[:, column[i]] == table[0, column[i]]) for i in at_list):
            end = pos + width * count
            if which is None:
                return None, None, end
            c = column[which] + 1
            ids = table[:, c:c + first[which]].astype(np.int64)
            return ids.ravel(), np.full(count, first[which], np.int64), end
    starts, lens, _, end = _walk_ascii(tokens, pos, count, props, name, which)
    if which is None:
        return None, None, end
    at = np.repeat(starts, lens) + (np.arange(int(lens.sum())) - np.repeat(np.cumsum(lens) - lens, lens))
    ids = np.array(tokens[pos:end])[at - pos].astype(np.int64) if len(at) else np.zeros(0, np.int64)
    return ids, lens, end


def _walk_ascii(tokens, pos, count, props, name, which=None):
    """Walk `count` records from token `pos`: (each record's first token of list `which`, its
    length, {list property: its length in the last record}, the end of the records)."""
    starts = np.zeros(count, np.int64)
    lens = np.zeros(count, np.int64)
    last = {}
    for r in range(count):
        for i, (_, t) in enumerate(props):
            if isinstance(t, tuple):
                if pos >= len(tokens):
                    raise FileFormatError(f"the file ends inside its '{name}' data (truncated?)")
                n = int(tokens[pos])
                if i == which:
                    starts[r], lens[r] = pos + 1, n
                last[i] = n
                pos += 1 + n
            else:
                pos += 1
    if pos > len(tokens):
        raise FileFormatError(f"the file ends inside its '{name}' data (truncated?)")
    return starts, lens, last, pos


def fan_triangulate(ids, counts):
    """Fan-triangulate polygons given as their corner ids flattened and each one's corner
    count: (p0, pk, pk+1) for k = 1 .. n-2, in the polygons' order; polygons of fewer than
    3 corners are dropped. None when no triangle is left."""
    counts = np.asarray(counts, dtype=np.int64)
    ids = np.asarray(ids, dtype=np.int64)
    if len(counts) and np.all(counts == 3):
        return ids.reshape(-1, 3)
    ntri = np.maximum(counts - 2, 0)
    total = int(ntri.sum())
    if total == 0:
        return None
    first = (np.cumsum(counts) - counts)[np.repeat(np.arange(len(counts)), ntri)]
    k = np.arange(total) - np.repeat(np.cumsum(ntri) - ntri, ntri)
    return np.stack([ids[first], ids[first + k + 1], ids[first + k + 2]], axis=1)
