"""footbench harness: python -m footlandmarks.bench SUITE_DIR [options]

Runs each method on every case of a footbench suite (../shared/footbench/standard,
or one made with make_footbench.py), for each template resolution, and prints
the paper's table: mean / median landmark error in mm and failures (case error
> 15 mm), then median seconds per case and peak memory (the tracemalloc peak
of a re-run of the first two cases of each cell, in MiB: tracemalloc slows
numpy code by about half, so the timed runs go without it).

    python -m footlandmarks.bench ../shared/footbench/standard
    python -m footlandmarks.bench SUITE --methods ours,paper --resolution 5k --cases 10
    python -m footlandmarks.bench SUITE --set graph_neighbors=10 --json out.json

Methods: ours (the graph method, default options), paper (the graph method with
the paper's settings), icp (scaled rigid ICP), cpd (non-rigid CPD).
Timing is of predict_landmarks alone (file reading excluded), rigid start included.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
import tracemalloc

import numpy as np

from .core import Options, predict_landmarks
from .core.errors import FootLandmarksError
from .core.options import parse_option_pairs
from .core.landmarks import landmark_error, read_landmarks
from .progress import Progress
from .suite import load_case, load_index, source_template

RESOLUTIONS = ("2k", "5k", "10k", "full")
METHODS = {"ours": ("graph", "ours"), "paper": ("graph", "paper"), "icp": ("icp", "ours"),
           "cpd": ("cpd", "ours")}
FAIL_MM = 15.0
MEMORY_CASES = 2      # cases per cell re-run under tracemalloc for the peak memory figure


def parse_overrides(pairs: list[str]) -> dict:
    """--set OPTION=VALUE pairs as Options overrides; a bad pair ends the command with its message."""
    try:
        return parse_option_pairs(pairs)
    except FootLandmarksError as e:
        raise SystemExit(str(e)) from None


def run(suite_dir: str, methods, resolutions, n_cases=None, seed=0, overrides=None,
        progress=True, memory=True, landmarks=None):
    """landmarks: the template's landmarks to use instead of the suite's (a calibrated set, in
    the source templates' frame)."""
    cases = load_index(suite_dir, n_cases)
    targets = {}
    results = {}
    total = len(methods) * len(resolutions) * len(cases)
    bar = Progress(total, enabled=progress)
    for res in resolutions:
        tm, template_lm = source_template(suite_dir, res)
        if landmarks is not None:
            if set(landmarks) != set(template_lm):
                raise FootLandmarksError(
                    f"the landmarks given (--landmarks) are not the suite's (missing "
                    f"{sorted(set(template_lm) - set(landmarks))}, extra "
                    f"{sorted(set(landmarks) - set(template_lm))})")
            template_lm = landmarks
        for mname in methods:
            method, preset = METHODS[mname]
            opts = Options.preset(preset, seed=seed, **(overrides or {}))
            per_case, secs, peaks = {}, [], []
            for c in cases:
                cid = c["id"]
                if cid not in targets:
                    targets[cid] = load_case(suite_dir, cid)
                mesh, truth, to_mm = targets[cid]
                call = lambda: predict_landmarks(tm.vertices, template_lm, mesh.vertices,  # noqa: E731
                                                 template_faces=tm.faces, target_faces=mesh.faces,
                                                 options=opts, method=method)
                t0 = time.perf_counter()
                try:
                    r = call()
                    err, per_lm = landmark_error(r.landmarks, truth["landmarks"], to_mm)
                    note = None
                except FootLandmarksError as e:      # a case the method refuses counts as a failure
                    err, per_lm, note = float("inf"), {}, str(e)
                dt = time.perf_counter() - t0
                if memory and len(peaks) < MEMORY_CASES and note is None:
                    # tracemalloc slows numpy-heavy code by about half, so memory is measured
                    # on a separate run of the first cases, not on the timed one
                    tracemalloc.start()
                    call()
                    peaks.append(tracemalloc.get_traced_memory()[1] / 2 ** 20)
                    tracemalloc.stop()
                secs.append(dt)
                per_case[cid] = {"error_mm": err, "seconds": dt, "per_landmark_mm": per_lm}
                if note is None:
                    # how unevenly the fit stretched the template around each landmark
                    # (Result.landmark_distortion; above Options.max_distortion it is warned about)
                    per_case[cid]["distortion"] = {n: round(v, 4) for n, v in r.landmark_distortion.items()}
                    per_case[cid]["refit"] = r.refit          # "", "kept" or "dropped"
                    per_case[cid]["repose"] = r.repose        # the same for other poses' fits
                    # how far the graph bent the template (Result.bending; null for the baselines)
                    per_case[cid]["bending"] = r.bending if np.isfinite(r.bending) else None
                if note:
                    per_case[cid]["error"] = note
                bar.step(f"{mname} {res} {cid} {err:.1f} mm")
            errs = np.array([v["error_mm"] for v in per_case.values()])
            finite = errs[np.isfinite(errs)]
            results.setdefault(mname, {})[res] = {
                "mean_mm": float(np.mean(finite)) if len(finite) else float("inf"),
                "median_mm": float(np.median(errs)),
                "failures": int(np.sum(errs > FAIL_MM)),
                "seconds_median": float(np.median(secs)),
                "peak_mib": float(max(peaks)) if peaks else float("nan"),
                "per_case": per_case,
            }
    bar.close()
    return results


def format_table(results, resolutions) -> str:
    def table(title, cell):
        w = 22
        lines = [title, "method".ljust(8) + "".join(r.rjust(w) for r in resolutions)]
        for m in results:
            cells = ["-" if results[m].get(r) is None else cell(results[m][r]) for r in resolutions]
            lines.append(m.ljust(8) + "".join(c.rjust(w) for c in cells))
        return lines
    acc = table("landmark error, mm: mean / median (failures > 15 mm)",
                lambda x: f"{x['mean_mm']:.2f} / {x['median_mm']:.2f} ({x['failures']})")
    cost = table("cost: median seconds per case / peak MiB",
                 lambda x: f"{x['seconds_median']:.2f} s / {x['peak_mib']:.0f} MiB")
    return "\n".join(acc + [""] + cost)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m footlandmarks.bench", description=__doc__.split("\n")[0])
    ap.add_argument("suite", help="footbench suite directory (holds index.json, cases/, source/)")
    ap.add_argument("--methods", default="ours,icp,cpd", help="comma list of ours, paper, icp, cpd")
    ap.add_argument("--resolution", action="append", choices=RESOLUTIONS,
                    help="template resolution; repeatable (default: all four)")
    ap.add_argument("--cases", type=int, default=None, help="run the first N cases only")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--set", action="append", metavar="KEY=VALUE",
                    help="override an option of ours/paper, e.g. --set graph_neighbors=10")
    ap.add_argument("--landmarks", help="the template's landmarks from this file (JSON or CSV, the "
                                        "suite template's frame; e.g. a calibrated set) instead "
                                        "of the suite's")
    ap.add_argument("--json", help="write the results to this file")
    ap.add_argument("--no-memory", action="store_true", help="skip tracemalloc (slightly faster)")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    a = ap.parse_args(argv)
    methods = [m.strip() for m in a.methods.split(",") if m.strip()]
    bad = [m for m in methods if m not in METHODS]
    if bad:
        ap.error(f"unknown method(s) {bad}; choose from {', '.join(METHODS)}")
    resolutions = a.resolution or list(RESOLUTIONS)
    try:
        landmarks = read_landmarks(a.landmarks) if a.landmarks else None
        results = run(a.suite, methods, resolutions, a.cases, a.seed, parse_overrides(a.set),
                      progress=not a.quiet, memory=not a.no_memory, landmarks=landmarks)
    except FootLandmarksError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(format_table(results, resolutions))
    if a.json:
        with open(a.json, "w") as f:
            json.dump(results, f, indent=1)
        print(f"\nwrote {a.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
