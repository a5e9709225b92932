"""Does a denser scan of the same foot score as well, and what does it cost?

Takes the first N mesh cases of a footbench suite, resamples each mesh as DENSITY random
surface points (0.3 mm noise, like footbench) and registers the 5k template onto the
mesh itself and onto every resampling. Prints the mean landmark error and the median
seconds per form:

    .venv/bin/python tools/dense_scans.py ../shared/footbench/standard --cases 10 \\
        --densities 30000,100000,300000 [--set max_scan_points=None]
"""
from __future__ import annotations

import argparse
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from footlandmarks import suite  # noqa: E402
from footlandmarks.bench import parse_overrides  # noqa: E402
from footlandmarks.core import predict_landmarks  # noqa: E402
from footlandmarks.core.geometry import sample_mesh_surface  # noqa: E402
from footlandmarks.core.landmarks import landmark_error  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("suite")
    ap.add_argument("--cases", type=int, default=10, help="mesh cases to use (default 10)")
    ap.add_argument("--densities", default="30000,100000,300000")
    ap.add_argument("--set", action="append", default=[], metavar="OPTION=VALUE")
    a = ap.parse_args(argv)
    overrides = parse_overrides(a.set)
    densities = [int(d) for d in a.densities.split(",")]
    V, lm = suite.source_template(a.suite, "5k")
    rows = {"mesh": ([], [])}
    rows.update({f"{d} points": ([], []) for d in densities})
    used = 0
    for cid, m, truth, mm in suite.iter_cases(a.suite, None):
        if m.faces is None:
            continue
        forms = [("mesh", m.vertices, m.faces)]
        rng = np.random.default_rng(int(cid.split("_")[-1]))
        for d in densities:
            noise = truth.get("noise_mm", 0.3) / mm
            forms.append((f"{d} points", sample_mesh_surface(m.vertices, m.faces, d, rng)[0]
                          + rng.normal(0.0, noise, (d, 3)), None))
        line = [cid]
        for name, X, F in forms:
            r = predict_landmarks(V.vertices, lm, X, template_faces=V.faces, target_faces=F, **overrides)
            e = landmark_error(r.landmarks, truth["landmarks"], mm)[0]
            rows[name][0].append(e)
            rows[name][1].append(r.seconds)
            line.append(f"{name} {e:.2f} mm {r.seconds:.2f} s")
        print("  ".join(line), flush=True)
        used += 1
        if used >= a.cases:
            break
    print(f"\n{'form':16s} {'mean mm':>8s} {'median s':>9s}   ({used} mesh cases)")
    for name, (e, t) in rows.items():
        print(f"{name:16s} {np.mean(e):8.2f} {np.median(t):9.2f}")


if __name__ == "__main__":
    main()
