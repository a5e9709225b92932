"""A template cut and capped at its ankle, as a scan annotated as the template is: how its
landmarks come out on scans with more ankle, with Options.template_lid on and off.

Templates: cases of a second footbench suite (other FIND feet, their true landmarks as the
annotation), cut `--height` above the sole and closed by a flat lid (scan_defects.cut_ankle,
as the in-store scanner does at 10 cm), or `--real left,right`: the shared real scans (cut
and capped at 10 cm), their landmarks put on them by registering the suite's full template.
Targets: the suite's cases whole, or cut and capped / open at `--targets capped:0.12`:

    PYTHONPATH=. <generator venv>/bin/python ../shared/footbench/make_footbench.py \\
        --out /tmp/fb-templates --seed 99 --cases 12
    .venv/bin/python tools/capped_template.py ../shared/footbench/standard \\
        --extra /tmp/fb-templates --templates case_000,case_002,case_004 --cases 40
    .venv/bin/python tools/capped_template.py ../shared/footbench/standard --real left,right --cases 12

Prints mean / median / max mm, failures (> 15 mm) and the median seconds per fit, for each
setting; --json writes every fit's error and seconds.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from footlandmarks.batch import shared_dir  # noqa: E402
from footlandmarks.core import predict_landmarks  # noqa: E402
from footlandmarks.core.landmarks import landmark_error  # noqa: E402
from footlandmarks.core.meshio import read_mesh  # noqa: E402
from footlandmarks.scan_defects import cut_ankle  # noqa: E402
from footlandmarks.suite import load_case, load_index, source_template  # noqa: E402


def templates(args, suite_lm):
    """name -> (vertices, faces, landmarks) of the capped templates."""
    out = {}
    if args.real:
        full, full_lm = source_template(args.suite, "full")
        for side in args.real.split(","):
            s = read_mesh(os.path.join(shared_dir(), "data", "scans", f"dupontgu_{side}_foot.stl"))
            r = predict_landmarks(full.vertices, full_lm, s.vertices, template_faces=full.faces,
                                  target_faces=s.faces)
            out["real_" + side] = (s.vertices, s.faces, r.landmarks)
    for t in filter(None, args.templates.split(",")):
        mesh, truth, _ = load_case(args.extra, t)
        V, F = cut_ankle(mesh.vertices, mesh.faces, truth["landmarks"], suite_lm, args.height, cap=True)
        out["extra_" + t] = (V, F, truth["landmarks"])
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("suite")
    p.add_argument("--extra", default="/tmp/fb-templates", help="the suite the templates come from")
    p.add_argument("--templates", default="", help="its cases to cut and cap, comma-separated")
    p.add_argument("--height", type=float, default=0.10, help="where they are cut (m above the sole)")
    p.add_argument("--real", default="", help="left,right: the real scans as templates")
    p.add_argument("--cases", type=int, default=12)
    p.add_argument("--targets", default="whole", help="whole, capped:H or open:H")
    p.add_argument("--settings", default="on,off", help="template_lid on, off or both")
    p.add_argument("--json")
    args = p.parse_args(argv)
    _, suite_lm = source_template(args.suite, "5k")
    temps = templates(args, suite_lm)
    rows = {}
    for c in load_index(args.suite, args.cases):
        mesh, truth, mm = load_case(args.suite, c["id"])
        X, FX = mesh.vertices, mesh.faces
        if args.targets != "whole":
            kind, h = args.targets.split(":")
            X, FX = cut_ankle(X, FX, truth["landmarks"], suite_lm, float(h), cap=kind == "capped")
        for name, (V, F, lm) in temps.items():
            for setting in args.settings.split(","):
                t0 = time.perf_counter()
                r = predict_landmarks(V, lm, X, template_faces=F, target_faces=FX,
                                      template_lid=setting == "on")
                dt = time.perf_counter() - t0
                err = landmark_error(r.landmarks, truth["landmarks"], mm)[0]
                rows.setdefault(setting, {})[f"{c['id']}/{name}"] = (err, dt)
                print(f"{c['id']} {name} template_lid={setting} {err:.2f} mm {dt:.1f} s", flush=True)
    for setting, fits in rows.items():
        v = np.array(list(fits.values()))
        print(f"template_lid={setting}: {v[:, 0].mean():.2f} / {np.median(v[:, 0]):.2f} mm, max "
              f"{v[:, 0].max():.1f}, {int((v[:, 0] > 15).sum())} failures of {len(v)}, "
              f"{np.median(v[:, 1]):.2f} s a fit")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
