"""Does calibrating the template on annotated scans help on other scans? (footbench)

    .venv/bin/python tools/calibration_eval.py CAL_SUITE TEST_SUITE [--sizes 5,10,20,40] [--seed S]
        [--draws K]

Calibrates the test suite's 5k template on the first N cases of CAL_SUITE (their ground
truth as the annotation; make one with the generator and another seed, e.g.
`make_footbench.py --out /tmp/fb-cal --seed 99 --cases 40`), registers the calibrated
template onto every case of TEST_SUITE and prints mean / median landmark error (mm) against
the uncalibrated template. The cases of one calibration are the first N of the largest's, so
one set of registrations serves every size.

--draws K: also K random sets of N calibration cases per size, each scored without new
registrations: a test case's calibrated landmark is its uncalibrated one moved by the
calibration's shift through the fit's local map at it, as calibrate()'s leave-one-out
estimate does (on the first N it agrees with the registered figure to ~0.01 mm). Prints the
mean over draws of the suite's mean and median, and the share of draws whose mean is worse
than the template's as annotated: how much of a gamble a calibration of that size is.
"""
import argparse
import os
import sys

import numpy as np
from scipy.spatial import cKDTree

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from footlandmarks.core import Options, predict_landmarks  # noqa: E402
from footlandmarks.core.calibration import (calibrate, calibrated_landmarks,  # noqa: E402
                                            local_maps, offsets_by_landmark, shrunk_means)
from footlandmarks.suite import iter_cases, source_template  # noqa: E402


def case_error(truth, landmarks, to_mm):
    return to_mm * np.mean([np.linalg.norm(np.asarray(p) - landmarks[n])
                            for n, p in truth["landmarks"].items()])


def suite_fits(V, F, landmarks, cases, seed):
    """(errors, results) of the template with landmarks on every case."""
    results = [predict_landmarks(V, landmarks, m.vertices, template_faces=F, target_faces=m.faces,
                                 options=Options(seed=seed)) for _, m, _, _ in cases]
    return np.array([case_error(t, r.landmarks, mm) for (_, _, t, mm), r in zip(cases, results)]), results


def linear_scores(V, L, cases, results, tree):
    """A function of per-landmark template shifts -> the suite's case errors, through each fit's
    local maps (no registration)."""
    maps = [(t["landmarks"], r.landmarks, mm, local_maps(V, L, r, tree))
            for (_, _, t, mm), r in zip(cases, results)]

    def score(shifts):
        return np.array([mm * np.mean([np.linalg.norm(np.asarray(p) - (lm[n] + A[n] @ shifts[n]))
                                       for n, p in truth.items()])
                         for truth, lm, mm, A in maps])
    return score


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("cal_suite")
    ap.add_argument("test_suite")
    ap.add_argument("--sizes", default="5,10,20,40")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--draws", type=int, default=0)
    a = ap.parse_args()
    sizes = sorted(int(s) for s in a.sizes.split(","))
    mesh, L = source_template(a.test_suite, "5k")
    V, F = mesh.vertices, mesh.faces
    tree = cKDTree(V)
    cal_cases = [(c, m.vertices, m.faces, t["landmarks"]) for c, m, t, _ in
                 iter_cases(a.cal_suite, None if a.draws else sizes[-1])]
    cal = calibrate(V, L, cal_cases, template_faces=F, options=Options(seed=a.seed))
    print(f"calibration cases: {len(cal.used)} used, left out {cal.left_out or 'none'}")
    tests = list(iter_cases(a.test_suite))
    base, results = suite_fits(V, F, L, tests, a.seed)
    print(f"{'template':<26} {'mean':>6} {'median':>7}  (mm, {len(tests)} cases, seed {a.seed})")
    print(f"{'as annotated':<26} {base.mean():>6.2f} {np.median(base):>7.2f}", flush=True)
    for n in sizes:
        first = {c for c, _, _, _ in cal_cases[:n]}
        some = {c: o for c, o in cal.case_offsets.items() if c in first}
        landmarks = calibrated_landmarks(V, L, some, F, tree)[0]
        e, _ = suite_fits(V, F, landmarks, tests, a.seed)
        print(f"{f'calibrated on {len(some)} cases':<26} {e.mean():>6.2f} {np.median(e):>7.2f}",
              flush=True)
    if not a.draws:
        return
    score = linear_scores(V, L, tests, results, tree)
    used = list(cal.case_offsets)
    rng = np.random.default_rng(a.seed)
    print(f"\n{a.draws} random calibration sets per size, scored through the fits' local maps "
          f"(from {len(used)} cases):")
    print(f"{'cases':>5} {'mean':>6} {'median':>7} {'worse than as annotated':>24}")
    for n in sizes:
        if n > len(used):
            continue
        draws = [rng.choice(len(used), n, replace=False) for _ in range(a.draws)]
        e = np.array([score(shrunk_means(offsets_by_landmark(
            L, {used[i]: cal.case_offsets[used[i]] for i in d}))[0]) for d in draws])
        means = e.mean(1)
        print(f"{n:>5} {means.mean():>6.2f} {np.median(e, 1).mean():>7.2f} "
              f"{np.mean(means > base.mean()):>23.0%}", flush=True)


if __name__ == "__main__":
    main()
