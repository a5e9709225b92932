"""Does calibrating the template on annotated scans help on other scans? (footbench)

    .venv/bin/python tools/calibration_eval.py CAL_SUITE TEST_SUITE [--sizes 5,10,20,40] [--seed S]

Calibrates the test suite's 5k template on the first N cases of CAL_SUITE (their ground
truth as the annotation; make one with the generator and another seed, e.g.
`make_footbench.py --out /tmp/fb-cal --seed 99 --cases 40`), registers the calibrated
template onto every case of TEST_SUITE and prints mean / median landmark error (mm) against
the uncalibrated template. The cases of one calibration are the first N of the largest's, so
one set of registrations serves every size.
"""
import argparse
import os
import sys

import numpy as np
from scipy.spatial import cKDTree

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from footlandmarks.core import Options, predict_landmarks  # noqa: E402
from footlandmarks.core.calibration import calibrate, calibrated_landmarks  # noqa: E402
from footlandmarks.suite import iter_cases, source_template  # noqa: E402


def suite_errors(V, F, landmarks, cases, seed):
    out = []
    for _, m, truth, to_mm in cases:
        r = predict_landmarks(V, landmarks, m.vertices, template_faces=F, target_faces=m.faces,
                              options=Options(seed=seed))
        out.append(to_mm * np.mean([np.linalg.norm(np.asarray(p) - r.landmarks[n])
                                    for n, p in truth["landmarks"].items()]))
    return np.array(out)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("cal_suite")
    ap.add_argument("test_suite")
    ap.add_argument("--sizes", default="5,10,20,40")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    sizes = sorted(int(s) for s in a.sizes.split(","))
    mesh, L = source_template(a.test_suite, "5k")
    V, F = mesh.vertices, mesh.faces
    tree = cKDTree(V)
    cal_cases = [(c, m.vertices, m.faces, t["landmarks"]) for c, m, t, _ in
                 iter_cases(a.cal_suite, sizes[-1])]
    cal = calibrate(V, L, cal_cases, template_faces=F, options=Options(seed=a.seed))
    print(f"calibration cases: {len(cal.used)} used, left out {cal.left_out or 'none'}")
    tests = list(iter_cases(a.test_suite))
    base = suite_errors(V, F, L, tests, a.seed)
    print(f"{'template':<26} {'mean':>6} {'median':>7}  (mm, {len(tests)} cases, seed {a.seed})")
    print(f"{'as annotated':<26} {base.mean():>6.2f} {np.median(base):>7.2f}", flush=True)
    for n in sizes:
        first = {c for c, _, _, _ in cal_cases[:n]}
        some = {c: o for c, o in cal.case_offsets.items() if c in first}
        landmarks = calibrated_landmarks(V, L, some, F, tree)[0]
        e = suite_errors(V, F, landmarks, tests, a.seed)
        print(f"{f'calibrated on {len(some)} cases':<26} {e.mean():>6.2f} {np.median(e):>7.2f}",
              flush=True)


if __name__ == "__main__":
    main()
