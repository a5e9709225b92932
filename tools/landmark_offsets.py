"""How much of each landmark's error is an offset common to all cases?

Registers the template onto every case of a footbench suite, maps predictions and
truth back into the template's frame (the inverse of the rigid stage's similarity, so
scans in any pose and units compare), and prints per landmark the mean error and the
length of the mean error vector (the systematic part). Then the suite's mean / median
with those offsets taken out, leave-one-case-out: an oracle bound (the offsets come
from the ground truth), not something a method can do.

    .venv/bin/python tools/landmark_offsets.py ../shared/footbench/standard [--cases N] [--seed S]
"""
from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from footlandmarks import suite  # noqa: E402
from footlandmarks.core import predict_landmarks  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("suite")
    ap.add_argument("--cases", type=int, default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--resolution", default="5k")
    a = ap.parse_args(argv)
    tm, lm = suite.source_template(a.suite, a.resolution)
    names = list(lm)
    with open(os.path.join(a.suite, "source", "template_landmarks.json")) as f:
        to_mm = 1.0 if json.load(f).get("units", "m") == "mm" else 1000.0
    D = []
    for cid, m, truth, mm in suite.iter_cases(a.suite, a.cases):
        r = predict_landmarks(tm.vertices, lm, m.vertices, template_faces=tm.faces,
                              target_faces=m.faces, seed=a.seed)
        back = r.transform.inverse()
        P = back.apply(np.array([r.landmarks[n] for n in names]))
        G = back.apply(np.array([truth["landmarks"][n] for n in names]))
        D.append((P - G) * to_mm)
        print(f"{cid} {np.linalg.norm(D[-1], axis=1).mean():.2f} mm", flush=True)
    D = np.array(D)                                   # cases x landmarks x 3, template frame
    print(f"\n{'landmark':16s} {'mean error':>10s} {'offset':>7s}  (mm, template frame)")
    for i, n in enumerate(names):
        print(f"{n:16s} {np.linalg.norm(D[:, i], axis=1).mean():10.2f} "
              f"{np.linalg.norm(D[:, i].mean(axis=0)):7.2f}")
    e = np.linalg.norm(D, axis=2).mean(axis=1)
    loo = [np.linalg.norm(D[i] - np.delete(D, i, 0).mean(axis=0), axis=1).mean() for i in range(len(D))]
    print(f"\nas predicted: {e.mean():.2f} / {np.median(e):.2f} mm mean / median over cases")
    print(f"offsets taken out (oracle, leave-one-case-out): {np.mean(loo):.2f} / {np.median(loo):.2f}")


if __name__ == "__main__":
    main()
