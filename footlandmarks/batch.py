"""Headless batch runs and the demo, on top of the Blender side (bpy module or `blender -b`).

    python -m footlandmarks batch --template T.blend --scans DIR --out OUT [--blend]
    python -m footlandmarks batch --template T.ply --landmarks L.json --scans DIR --out OUT
    python -m footlandmarks demo [--out OUT]

Mesh files are read by core.meshio in their own coordinates (no axis
conversion), so a mesh and its landmark JSON always agree. One bad scan is
reported and skipped; the batch goes on.
"""
from __future__ import annotations

import csv
import math
import os
import sys
import time

import numpy as np

from .core.errors import FootLandmarksError
from .core.landmarks import read_landmarks, write_landmarks_csv, write_landmarks_json
from .core.meshio import MESH_EXTENSIONS, read_mesh
from .progress import Progress


class BatchError(Exception):
    """Stops the whole batch (bad template, no scans); per-scan problems never do."""


def require_bpy():
    try:
        import bpy  # noqa: F401
    except ImportError:
        raise BatchError("this command needs Blender: install the bpy module (pip install bpy==5.0.1) "
                         "or run it inside Blender: blender -b --python scripts/blender_cli.py -- "
                         + " ".join(sys.argv[1:])) from None
    ensure_registered()


def ensure_registered():
    """Register the operators unless an installed extension already did."""
    import bpy
    if not hasattr(bpy.types, "FOOTLANDMARKS_OT_predict"):
        from . import register
        register()


def load_templates(template_paths: list, landmark_paths: list, object_name: str | None,
                   all_templates: bool = False) -> list:
    """Template objects: from one .blend (annotated meshes) or mesh files each with a landmark file.

    Several templates (several mesh files, or --all-templates on a .blend) are all
    registered on every scan and the best fit is kept.
    """
    import bpy
    from . import convert
    for p in template_paths:
        if not os.path.isfile(p):
            raise BatchError(f"template not found: {p}")
    blends = [p for p in template_paths if p.lower().endswith(".blend")]
    if blends:
        if len(template_paths) > 1:
            raise BatchError("give one .blend (it may hold several templates: --all-templates) "
                             "or mesh files, not both or several .blend files")
        if landmark_paths:
            raise BatchError("--landmarks is for mesh-file templates; a .blend carries its own Empties")
        bpy.ops.wm.open_mainfile(filepath=os.path.abspath(blends[0]))
        cands = [o for o in bpy.context.scene.objects if o.type == 'MESH' and convert.landmark_empties(o)]
        if object_name:
            ob = bpy.data.objects.get(object_name)
            if ob is None or ob.type != 'MESH':
                raise BatchError(f"{blends[0]} has no mesh object named '{object_name}'")
            return [ob] + ([o for o in cands if o is not ob] if all_templates else [])
        if all_templates and cands:
            return sorted(cands, key=lambda o: o.name)
        if len(cands) != 1:
            names = ", ".join(o.name for o in cands) or "none"
            raise BatchError(f"{blends[0]}: expected one mesh with landmark Empties, found {names}; "
                             "name one with --template-object, or use them all with --all-templates")
        return cands
    if len(landmark_paths) != len(template_paths):
        raise BatchError("each mesh-file template needs its landmarks: one --landmarks L.json (or .csv) "
                         "per --template, in the same order")
    bpy.ops.wm.read_homefile(use_empty=True)
    out = []
    for i, (tp, lp) in enumerate(zip(template_paths, landmark_paths)):
        try:
            mesh = read_mesh(tp)
            lm = read_landmarks(lp)
        except FootLandmarksError as e:
            raise BatchError(str(e)) from None
        name = object_name if (object_name and i == 0) else os.path.splitext(os.path.basename(tp))[0]
        ob = convert.object_from_numpy(name, mesh.vertices, mesh.faces, bpy.context.scene.collection)
        convert.add_landmark_empties(ob, lm, bpy.context.scene.collection)
        out.append(ob)
    return out


def list_scans(scan_dir: str) -> list[str]:
    if not os.path.isdir(scan_dir):
        raise BatchError(f"scan folder not found: {scan_dir}")
    # hidden files are left out: macOS writes a "._scan.stl" beside each file it copies to
    # a foreign disk, which is no mesh
    scans = sorted(os.path.join(scan_dir, f) for f in os.listdir(scan_dir)
                   if f.lower().endswith(MESH_EXTENSIONS) and not f.startswith(".")
                   and os.path.isfile(os.path.join(scan_dir, f)))
    if not scans:
        raise BatchError(f"no PLY, OBJ, STL or XYZ files in {scan_dir}")
    return scans


def predict_file(templates: list, scan_path: str, options, keep: bool, combine: str = "best",
                 both_feet: bool = False, result=None):
    """Register the template(s) onto one scan file; returns (summary row, result, the other
    foot's Result or None). both_feet, result: as operators.run_prediction."""
    import bpy
    from . import convert
    from .operators import UserError, run_prediction
    name = os.path.splitext(os.path.basename(scan_path))[0]
    t0 = time.perf_counter()
    mesh = read_mesh(scan_path)
    scan = convert.object_from_numpy(name, mesh.vertices, mesh.faces, bpy.context.scene.collection)
    try:
        made = run_prediction(bpy.context, templates[0], scan, options, extra_templates=templates[1:],
                              combine=combine, both_feet=both_feet, result=result)
    except UserError:
        if not keep:
            _remove(scan)
        raise
    r = made["result"]
    summ = r.summary()
    row = {"scan": name, "status": "ok", "error": "", "seconds": round(time.perf_counter() - t0, 3),
           "side": summ["side"], "side_margin": summ["side_margin"], "iterations": r.iterations,
           "fit_residual": r.fit_residual, "coverage": r.coverage, "scale": r.scale,
           "energy": r.energy, "bending": r.bending, "refit": r.refit, "repose": r.repose,
           "template": made["template"],
           "left_out_points": 0 if r.scan_kept is None else int((~r.scan_kept).sum()),
           "feet_in_scan": r.feet_in_scan,
           "combine": combine if len(templates) > 1 else "", "warnings": " | ".join(r.warnings)}
    for k, v in r.measurement_values.items():
        row[f"measure_{k}"] = v if v is not None else ""
    for n in r.names:
        p = r.landmarks[n]
        row.update({f"{n}_x": p[0], f"{n}_y": p[1], f"{n}_z": p[2],
                    f"{n}_distance": r.landmark_distance[n], f"{n}_in_scan": int(r.landmark_in_scan[n]),
                    f"{n}_distortion": r.landmark_distortion.get(n, ""),
                    f"{n}_distorted": int(r.landmark_distorted.get(n, False))})
        if made["spread"] is not None:
            row[f"{n}_spread"] = made["spread"].get(n, "")
    if not keep:
        for ob in list(made["collection"].objects):
            _remove(ob)
        bpy.data.collections.remove(made["collection"])
        _remove(scan)
    return row, r, made["other_foot"]


def write_result_files(out_dir, name, r, **extra):
    """<name>.landmarks.json (with diagnostics) and <name>.landmarks.csv for one result."""
    write_landmarks_json(os.path.join(out_dir, f"{name}.landmarks.json"), r.landmarks,
                         distance_to_scan=r.landmark_distance, in_scan=r.landmark_in_scan,
                         distortion={n: v if math.isfinite(v) else None
                                     for n, v in r.landmark_distortion.items()},
                         distorted=r.landmark_distorted,
                         fit=r.summary(), measurements={k: m.as_dict() for k, m in r.measurements.items()},
                         **extra)
    write_landmarks_csv(os.path.join(out_dir, f"{name}.landmarks.csv"), r.landmarks,
                        {"distance_to_scan": r.landmark_distance, "in_scan": r.landmark_in_scan,
                         "distortion": r.landmark_distortion, "distorted": r.landmark_distorted})


def _remove(ob):
    import bpy
    data = ob.data
    bpy.data.objects.remove(ob)
    if data is not None and data.users == 0:
        bpy.data.meshes.remove(data)


def run_batch(template_paths, landmark_paths, scan_dir, out_dir, options, save_blend=False,
              object_name=None, all_templates=False, stream=sys.stdout, combine: str = "best",
              both_feet: bool = False) -> int:
    """Returns the number of scans that failed. both_feet: a scan holding two feet (one was
    kept, core.two_feet) also gives the other one, written as <scan>.other_foot.landmarks.json
    /.csv and its own summary row: from the same pass (core.predict_feet) with one template,
    registered again with other_foot toggled with several."""
    require_bpy()
    import bpy
    templates = load_templates(template_paths, landmark_paths, object_name, all_templates)
    scans = list_scans(scan_dir)
    os.makedirs(out_dir, exist_ok=True)
    rows, failed = [], 0
    bar = Progress(len(scans))
    for path in scans:
        name = os.path.splitext(os.path.basename(path))[0]
        runs = [(name, options, None)]
        while runs:
            label, opts, given = runs.pop(0)
            try:
                row, r, other = predict_file(templates, path, opts, keep=save_blend, combine=combine,
                                             both_feet=both_feet and label == name, result=given)
                row["scan"] = label
                write_result_files(out_dir, label, r, scan=os.path.basename(path))
                took = f"{row['seconds']:.1f} s" if given is None else f"from {name}'s pass"
                print(f"{label}: ok, {took}, fit residual {row['fit_residual']:.3g}", file=stream)
                if both_feet and label == name and r.feet_in_scan == 2:
                    runs.append((f"{name}.other_foot", opts.replace(other_foot=not opts.other_foot), other))
            except Exception as e:        # one bad scan never ends the batch
                from .operators import UserError
                msg = str(e) if isinstance(e, (UserError, FootLandmarksError)) else f"{type(e).__name__}: {e}"
                row = {"scan": label, "status": "error", "error": msg}
                failed += 1
                print(f"{label}: ERROR {msg}", file=stream)
            rows.append(row)
        bar.step(name)
    bar.close()
    _write_summary(os.path.join(out_dir, "summary.csv"), rows)
    if save_blend:
        bpy.ops.wm.save_as_mainfile(filepath=os.path.abspath(os.path.join(out_dir, "results.blend")))
    print(f"{len(scans) - failed} of {len(scans)} scans done; results in {out_dir}", file=stream)
    return failed


def _write_summary(path, rows):
    cols = []
    for r in rows:
        for k in r:
            if k not in cols:
                cols.append(k)
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})


# ----------------------------------------------------------------------------- demo

DEMO_CASES = ("case_000", "case_001", "case_002")
FIND_NAMES = ["big_toe_tip", "toe2_tip", "toe3_tip", "toe4_tip", "toe5_tip", "heel",
              "lateral_extreme", "medial_extreme", "lower_heel", "arch1", "arch2", "arch3"]


def shared_root() -> str:
    """Where the shared data is looked for: FOOTLANDMARKS_SHARED, else ../shared beside the
    checkout; not checked (a command's defaults are shown by --help whether it is there or not)."""
    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    return os.environ.get("FOOTLANDMARKS_SHARED", os.path.join(os.path.dirname(here), "shared"))


def shared_dir() -> str:
    """shared_root(), which must exist."""
    d = shared_root()
    if not os.path.isdir(d):
        raise BatchError(f"shared sample data not found at {d}; set FOOTLANDMARKS_SHARED")
    return d


def find_template_landmarks(find_dir: str, vertices: np.ndarray) -> dict:
    """The FIND template's 12 keypoints (vertex ids in keypoints.csv) as positions."""
    with open(os.path.join(find_dir, "keypoints.csv")) as f:
        rows = {r[0]: r[1:] for r in csv.reader(f)}
    return {n: vertices[int(i)] for n, i in zip(FIND_NAMES, rows["FIND"])}


def run_demo(out_dir: str, options, stream=sys.stdout) -> int:
    """The whole pipeline on the shared sample data; writes demo.blend and landmark files."""
    import json
    require_bpy()
    import bpy
    from . import convert
    from .core.landmarks import landmark_error
    from .operators import run_prediction
    sh = shared_dir()
    find_dir = os.path.join(sh, "data", "find_template")
    if options.template_side is None:
        options = options.replace(template_side="left")      # the FIND template is a left foot
    bpy.ops.wm.read_homefile(use_empty=True)
    t = read_mesh(os.path.join(find_dir, "template.obj"))
    col = bpy.context.scene.collection
    template = convert.object_from_numpy("FIND_template", t.vertices, t.faces, col)
    convert.add_landmark_empties(template, find_template_landmarks(find_dir, t.vertices), col)
    scans = [(os.path.join(sh, "data", "scans", f), None)
             for f in ("dupontgu_left_foot.stl", "dupontgu_right_foot.stl")]
    cases = os.path.join(sh, "footbench", "standard", "cases")
    scans += [(os.path.join(cases, c + ".ply"), os.path.join(cases, c + ".json")) for c in DEMO_CASES]
    os.makedirs(out_dir, exist_ok=True)
    print(f"template: FIND ({len(t.vertices)} vertices, 12 keypoints); {len(scans)} scans", file=stream)
    errors = []
    for path, truth_path in scans:
        name = os.path.splitext(os.path.basename(path))[0]
        m = read_mesh(path)
        scan = convert.object_from_numpy(name, m.vertices, m.faces, col)
        t0 = time.perf_counter()
        made = run_prediction(bpy.context, template, scan, options)
        dt = time.perf_counter() - t0
        r = made["result"]
        write_result_files(out_dir, name, r, scan=os.path.basename(path))
        side = r.target_side or r.side
        line = f"{name:24s} {dt:5.1f} s  side {side:5s}  fit residual {r.fit_residual * 1000:.2f} mm"
        if truth_path:
            with open(truth_path) as f:
                truth = json.load(f)
            err, _ = landmark_error(r.landmarks, truth["landmarks"], 1000.0)
            errors.append(err)
            line += f"  landmark error {err:.2f} mm (ground truth)"
        else:
            line += "  (real scan: no ground truth)"
        for w in r.warnings:
            line += f"\n    warning: {w}"
        print(line, file=stream)
    blend = os.path.abspath(os.path.join(out_dir, "demo.blend"))
    bpy.ops.wm.save_as_mainfile(filepath=blend)
    if errors:
        print(f"mean landmark error over {len(errors)} footbench cases: {np.mean(errors):.2f} mm", file=stream)
    print(f"wrote {blend} and the landmark files in {out_dir}", file=stream)
    return 0
