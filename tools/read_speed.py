"""How long does reading a big scan file take? (core.meshio.read_mesh, as the batch reads)

Writes, in a temporary folder, the kinds of file a scanner exports at a size where reading
shows: a quad mesh of N x N vertices as binary PLY, ASCII PLY and OBJ (with texture
coordinates, `f v/vt` faces), and the same surface triangulated as binary and ASCII STL
(a triangle soup whose corners the reader merges). Prints the seconds per file (best of 3):

    .venv/bin/python tools/read_speed.py [--grid 450]
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from footlandmarks.core.meshio import read_mesh  # noqa: E402


def quad_grid(n):
    """A wavy n x n vertex sheet: float32 vertices and its (n-1)^2 quads."""
    u, v = np.meshgrid(np.linspace(0, 0.3, n), np.linspace(0, 0.1, n))
    V = np.stack([u.ravel(), v.ravel(), 0.01 * np.sin(40 * u.ravel())], axis=1).astype("<f4")
    i = np.arange(n * n).reshape(n, n)
    Q = np.stack([i[:-1, :-1].ravel(), i[:-1, 1:].ravel(), i[1:, 1:].ravel(), i[1:, :-1].ravel()], 1)
    return V, Q


def write_files(folder, V, Q):
    head = ("ply\nformat {} 1.0\nelement vertex %d\nproperty float x\nproperty float y\n"
            "property float z\nelement face %d\nproperty list uchar int vertex_indices\n"
            "end_header\n") % (len(V), len(Q))
    rec = np.empty(len(Q), dtype=[("n", "u1"), ("v", "<i4", (4,))])
    rec["n"], rec["v"] = 4, Q
    paths = {"binary PLY (quads)": os.path.join(folder, "quads.ply"),
             "ASCII PLY (quads)": os.path.join(folder, "quads_ascii.ply"),
             "OBJ (quads, v/vt)": os.path.join(folder, "quads.obj"),
             "binary STL (triangles)": os.path.join(folder, "triangles.stl"),
             "ASCII STL (triangles)": os.path.join(folder, "triangles_ascii.stl")}
    with open(paths["binary PLY (quads)"], "wb") as f:
        f.write(head.format("binary_little_endian").encode() + V.tobytes() + rec.tobytes())
    with open(paths["ASCII PLY (quads)"], "w") as f:
        f.write(head.format("ascii"))
        np.savetxt(f, V, fmt="%.6f")
        np.savetxt(f, np.c_[np.full(len(Q), 4), Q], fmt="%d")
    with open(paths["OBJ (quads, v/vt)"], "w") as f:
        np.savetxt(f, V, fmt="v %.6f %.6f %.6f")
        f.write("vt 0 0\n")
        np.savetxt(f, Q + 1, fmt="f %d/1 %d/1 %d/1 %d/1")
    T = np.concatenate([Q[:, [0, 1, 2]], Q[:, [0, 2, 3]]])
    stl = np.zeros(len(T), [("n", "<f4", (3,)), ("v", "<f4", (3, 3)), ("a", "<u2")])
    stl["v"] = V[T]
    with open(paths["binary STL (triangles)"], "wb") as f:
        f.write(b"\0" * 80 + np.array([len(T)], "<u4").tobytes() + stl.tobytes())
    with open(paths["ASCII STL (triangles)"], "w") as f:
        f.write("solid sheet\n")
        facet = ("facet normal 0 0 1\n outer loop\n" + "  vertex %.7g %.7g %.7g\n" * 3
                 + " endloop\nendfacet")
        np.savetxt(f, V[T].reshape(len(T), 9), fmt=facet)
        f.write("endsolid sheet\n")
    return paths


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--grid", type=int, default=450, help="vertices per side (default 450: "
                    "202,500 vertices, 201,601 quads, 403,202 triangles)")
    args = ap.parse_args(argv)
    V, Q = quad_grid(args.grid)
    print(f"{len(V):,} vertices, {len(Q):,} quads ({2 * len(Q):,} triangles)")
    with tempfile.TemporaryDirectory() as folder:
        for what, path in write_files(folder, V, Q).items():
            best = np.inf
            for _ in range(3):
                t0 = time.perf_counter()
                m = read_mesh(path)
                best = min(best, time.perf_counter() - t0)
            size = os.path.getsize(path) / 2**20
            print(f"  {what:24s} {size:6.1f} MiB  {best:6.2f} s  -> {len(m.vertices):,} vertices, "
                  f"{len(m.faces):,} triangles")
    return 0


if __name__ == "__main__":
    sys.exit(main())
