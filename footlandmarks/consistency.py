"""Left/right consistency on real scans: python -m footlandmarks.consistency

A check that needs no ground truth: one person's left and right foot are
nearly mirror images, so the landmarks predicted on the right foot, mirrored
and moved onto the left foot, should land where the left foot's landmarks are.
The move comes from the surfaces alone (the mirrored right scan registered to
the left scan by scaled rigid ICP), never from the landmarks being compared.

    python -m footlandmarks.consistency                       # the two shared dupontgu scans
    python -m footlandmarks.consistency --left L.stl --right R.stl --template T.obj --landmarks T.json

Prints the side decided for each scan and, per landmark, the left/right
disagreement in mm (scans in metres unless --units mm).
"""
from __future__ import annotations

import argparse
import os
import sys

import numpy as np

from .core import Options, predict_landmarks
from .core.errors import FootLandmarksError
from .core.geometry import MIRROR, Similarity, normalizing_similarity
from .core.landmarks import read_landmarks
from .core.meshio import read_mesh
from .core.rigid import icp_scaled, multi_start_cpd


def mirror_onto(source: np.ndarray, target: np.ndarray, seed: int = 0) -> Similarity:
    """Similarity taking the mirror image (x -> -x) of source onto target, from the surfaces.

    The returned transform includes the mirror (det R = -1).
    """
    rng = np.random.default_rng(seed)
    S = source @ MIRROR.T
    ns, nt = normalizing_similarity(S), normalizing_similarity(target)
    fit = multi_start_cpd(nt.apply(target), ns.apply(S), rng)
    T, _, _ = icp_scaled(nt.apply(target), ns.apply(S), fit.transform, max_iter=50, trim=0.9)
    return nt.inverse().compose(T).compose(ns).compose(Similarity(1.0, MIRROR, np.zeros(3)))


def left_right_consistency(template_V, template_F, template_lm, left, right, options=None):
    """Predict on both scans; return (left result, right result, {name: disagreement})."""
    opts = options or Options(template_side="left")
    rl = predict_landmarks(template_V, template_lm, left.vertices, template_faces=template_F,
                           target_faces=left.faces, options=opts)
    rr = predict_landmarks(template_V, template_lm, right.vertices, template_faces=template_F,
                           target_faces=right.faces, options=opts)
    M = mirror_onto(right.vertices, left.vertices)
    moved = M.apply(rr.landmark_array)
    disagreement = {n: float(np.linalg.norm(moved[i] - rl.landmark_array[rl.names.index(n)]))
                    for i, n in enumerate(rr.names)}
    return rl, rr, disagreement


def _default_paths():
    from .batch import shared_root
    sh = shared_root()
    return (os.path.join(sh, "data", "scans", "dupontgu_left_foot.stl"),
            os.path.join(sh, "data", "scans", "dupontgu_right_foot.stl"),
            os.path.join(sh, "data", "find_template"))


def main(argv=None) -> int:
    left_d, right_d, find_d = _default_paths()
    ap = argparse.ArgumentParser(prog="python -m footlandmarks.consistency",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--left", default=left_d)
    ap.add_argument("--right", default=right_d)
    ap.add_argument("--template", help="template mesh (default: the FIND template with its keypoints)")
    ap.add_argument("--landmarks", help="template landmarks JSON/CSV (with --template)")
    ap.add_argument("--template-side", default="left", choices=["left", "right"])
    ap.add_argument("--units", default="m", choices=["m", "mm"], help="units of the scans")
    a = ap.parse_args(argv)
    try:
        if a.template:
            t = read_mesh(a.template)
            lm = read_landmarks(a.landmarks) if a.landmarks else None
            if lm is None:
                raise FootLandmarksError("--template needs --landmarks")
        else:
            from .batch import find_template_landmarks
            t = read_mesh(os.path.join(find_d, "template.obj"))
            lm = find_template_landmarks(find_d, t.vertices)
        left, right = read_mesh(a.left), read_mesh(a.right)
        rl, rr, dis = left_right_consistency(t.vertices, t.faces, lm, left, right,
                                             Options(template_side=a.template_side))
    except FootLandmarksError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    to_mm = 1.0 if a.units == "mm" else 1000.0
    print(f"left scan  -> detected {rl.target_side} (side score {rl.side_margin:.2f}), "
          f"{rl.seconds:.1f} s, fit residual {rl.fit_residual * to_mm:.2f} mm")
    print(f"right scan -> detected {rr.target_side} (side score {rr.side_margin:.2f}), "
          f"{rr.seconds:.1f} s, fit residual {rr.fit_residual * to_mm:.2f} mm")
    print("left/right disagreement per landmark (mirrored right vs left), mm:")
    for n, d in dis.items():
        print(f"  {n:16s} {d * to_mm:6.2f}")
    vals = np.array(list(dis.values())) * to_mm
    print(f"mean {vals.mean():.2f} mm, median {np.median(vals):.2f} mm, max {vals.max():.2f} mm")
    for w in rl.warnings + rr.warnings:
        print(f"warning: {w}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
