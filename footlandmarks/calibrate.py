"""python -m footlandmarks calibrate: a template's landmarks calibrated from annotated scans.

    python -m footlandmarks calibrate --template T.ply --landmarks T.json --scans DIR --out C.json

Each scan in DIR (PLY, OBJ, STL, XYZ) comes with its annotator's landmarks beside it:
<scan>.json (a footbench case's file, or {"landmarks": {...}}), <scan>.landmarks.json or
<scan>.csv, in the scan's own coordinates. The template is registered onto each; the offset
its transfer makes on average, per landmark, moves the template's landmark (core/calibration.py).
C.json is an ordinary landmark file for the same template mesh: give it to batch (--landmarks),
the API, or Blender (Import on the template). No Blender needed.
"""
from __future__ import annotations

import os
import sys

import numpy as np

from .batch import BatchError, list_scans
from .core.calibration import calibrate
from .core.errors import FootLandmarksError
from .core.landmarks import read_landmarks, write_landmarks_json
from .core.meshio import read_mesh

ANNOTATION_SUFFIXES = (".json", ".landmarks.json", ".csv", ".landmarks.csv")


def annotation_of(scan_path: str) -> str | None:
    """The landmark file beside a scan, or None."""
    stem = os.path.splitext(scan_path)[0]
    for suffix in ANNOTATION_SUFFIXES:
        if os.path.isfile(stem + suffix):
            return stem + suffix
    return None


def _to_mm(V: np.ndarray) -> float | None:
    """A foot's units from its size: about 0.26 long is metres, about 260 millimetres."""
    length = float(np.max(V.max(0) - V.min(0)))
    if 0.1 < length < 1.0:
        return 1000.0
    if 100.0 < length < 1000.0:
        return 1.0
    return None


def run_calibration(template_path: str, landmark_path: str, scan_dir: str, out_path: str,
                    options, out=sys.stdout) -> int:
    """Calibrate and write out_path; prints what moved and the errors. Returns 0."""
    for p, what in ((template_path, "template"), (landmark_path, "landmark file")):
        if not os.path.isfile(p):
            raise BatchError(f"{what} not found: {p}")
    template = read_mesh(template_path)
    landmarks = read_landmarks(landmark_path)
    cases, missing = [], []
    for path in list_scans(scan_dir):
        ann = annotation_of(path)
        if ann is None:
            missing.append(os.path.basename(path))
            continue
        mesh = read_mesh(path)
        cases.append((os.path.splitext(os.path.basename(path))[0], mesh.vertices, mesh.faces,
                      read_landmarks(ann)))
    if missing:
        print(f"no landmark file beside {len(missing)} scan(s), left out: {', '.join(missing)}",
              file=out)
    if len(cases) < 2:
        raise BatchError(f"{scan_dir}: calibration needs at least two scans with their landmarks "
                         f"({' or '.join('<scan>' + s for s in ANNOTATION_SUFFIXES)} beside each)")

    names = [c[0] for c in cases]

    def progress(fraction, stage):
        if stage.endswith(": starting"):                     # a scan begins
            name = stage[:-len(": starting")]
            print(f"[{names.index(name) + 1}/{len(names)}] {name}", file=out, flush=True)

    cal = calibrate(template.vertices, landmarks, cases, template_faces=template.faces,
                    options=options, progress=progress)
    for name, why in cal.left_out:
        print(f"left out {name}: {why}", file=out)
    for w in cal.warnings:
        print(f"warning: {w}", file=out)
    mm = _to_mm(template.vertices)
    unit = "mm" if mm is not None else "template units"
    f = mm or 1.0
    print(f"\n{'landmark':<20} {'cases':>5} {'mean offset':>12} {'share':>6} {'moved':>8}  ({unit})",
          file=out)
    for n in landmarks:
        offs = cal.offsets[n]
        mean = float(np.linalg.norm(offs.mean(0))) if len(offs) else 0.0
        print(f"{n:<20} {len(offs):>5} {f * mean:>12.2f} {cal.shrink[n]:>6.2f} {f * cal.moved[n]:>8.2f}",
              file=out)
    before = f * np.array([cal.case_errors[c] for c in cal.used])
    after = f * np.array([cal.estimated_errors[c] for c in cal.used])
    print(f"\nmean landmark error on these scans, mean / median over scans ({unit}, at the "
          "template's size): "
          f"{before.mean():.2f} / {np.median(before):.2f} with the template's landmarks; "
          f"{after.mean():.2f} / {np.median(after):.2f} estimated with the calibrated ones, each "
          "scan left out of its own calibration", file=out)
    write_landmarks_json(out_path, cal.landmarks, template=os.path.basename(template_path),
                         calibrated_from=cal.used)
    print(f"wrote {out_path}", file=out)
    return 0


def main_calibrate(a, options) -> int:
    try:
        return run_calibration(a.template, a.landmarks, a.scans, a.out, options)
    except (BatchError, FootLandmarksError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
