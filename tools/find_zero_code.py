"""How far footbench's ground truth sits from the template before any shape change.

footbench makes every target by pushing the FIND template through the FIND
deformation field with a random shape and pose code around the latent mean.
This script pushes it through the field at the mean itself (codes 0, scale 1,
no pose, no noise) and reports (1) how far that moves the template's vertices
and landmarks, split into the part along the surface (tangential, invisible to
any geometric registration) and across it, and (2) the landmark error of
footlandmarks on that zero-code foot (decimated to 5k like footbench meshes).

It needs the generator's dependencies (numpy, scipy, trimesh, onnxruntime,
fast-simplification), e.g. the venv made for make_footbench.py:

    PYTHONPATH=. /path/to/generator-venv/bin/python tools/find_zero_code.py
"""
from __future__ import annotations

import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, ".."))
from footlandmarks.batch import shared_root  # noqa: E402  (../shared, or FOOTLANDMARKS_SHARED)

FOOTBENCH = os.path.join(shared_root(), "footbench")
if not os.path.isdir(FOOTBENCH):
    sys.exit(f"footbench not found at {FOOTBENCH}; set FOOTLANDMARKS_SHARED")
sys.path.insert(0, FOOTBENCH)

import make_footbench as mf  # noqa: E402
import trimesh  # noqa: E402

from footlandmarks import suite  # noqa: E402
from footlandmarks.core import predict_landmarks  # noqa: E402


def main():
    field = mf.FindField()
    V0, F0, ids = mf.load_template()
    V = field.displace(V0.astype(np.float32), (0, 0, 0), (0, 0, 0)).astype(np.float64)
    d = (V - V0) * 1000.0
    N = trimesh.Trimesh(V0, F0, process=False).vertex_normals
    dn = np.einsum("ij,ij->i", d, N)
    tang = np.linalg.norm(d - dn[:, None] * N, axis=1)
    print(f"FIND at the latent mean vs the template: mean displacement "
          f"{np.linalg.norm(d, axis=1).mean():.2f} mm, tangential {tang.mean():.2f} mm, "
          f"normal {np.abs(dn).mean():.2f} mm")
    Vd, Fd = mf.decimate(V, F0, 5000)
    tm, tl = suite.source_template(os.path.join(FOOTBENCH, "standard"), "5k")
    r = predict_landmarks(tm.vertices, tl, Vd, template_faces=tm.faces, target_faces=Fd)
    truth = V[ids]
    print(f"{'landmark':16s} {'tangential':>10s} {'normal':>7s} {'our error':>9s}  (mm)")
    errs = []
    for n, i in zip(mf.NAMES, ids):
        e = float(np.linalg.norm(r.landmarks[n] - truth[mf.NAMES.index(n)]) * 1000.0)
        errs.append(e)
        print(f"{n:16s} {tang[i]:10.2f} {dn[i]:7.2f} {e:9.2f}")
    print(f"footlandmarks on the zero-code foot: mean landmark error {np.mean(errs):.2f} mm")


if __name__ == "__main__":
    main()
