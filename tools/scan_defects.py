"""What scanner defects do to the landmarks: more leg, less ankle, a floor, a hole, noise, on
footbench cases.

Adds one defect at a time to the first N cases of a suite (footlandmarks.scan_defects)
and prints the landmark error (mean / median / max mm, failures > 15 mm) per setting,
next to the clean cases, with the median seconds per case:

    .venv/bin/python tools/scan_defects.py leg ../shared/footbench/standard --cases 10 \\
        --heights 0.15,0.25,0.4 --tilts 0,25
    .venv/bin/python tools/scan_defects.py cut ../shared/footbench/standard --cases 10 \\
        --heights 0.12,0.1,0.08
    .venv/bin/python tools/scan_defects.py floor ../shared/footbench/standard --cases 10 \\
        --points 750,5000
    .venv/bin/python tools/scan_defects.py hole ../shared/footbench/standard --cases 10 \\
        --radius 0.03 --at heel,arch2,toe3_tip,lateral_extreme,medial_extreme
    .venv/bin/python tools/scan_defects.py hole ../shared/footbench/standard --cases 10 --as-points
    .venv/bin/python tools/scan_defects.py holes ../shared/footbench/standard --cases 20 \\
        --count 20,60 --radius 0.006 --draws 2
    .venv/bin/python tools/scan_defects.py noise ../shared/footbench/standard --cases 10 \\
        --sigmas 0.001,0.002,0.003
    .venv/bin/python tools/scan_defects.py touching ../shared/footbench/standard --cases 10 \\
        --gaps 0,0.005,-0.005
    .venv/bin/python tools/scan_defects.py winding ../shared/footbench/standard --cases 8
    .venv/bin/python tools/scan_defects.py sole ../shared/footbench/standard --cases 10 \\
        --facing-down=-0.3,0
    .venv/bin/python tools/scan_defects.py cut-sole ../shared/footbench/standard --cases 10 \\
        --heights 0.1 --facing-down=-0.3
    .venv/bin/python tools/scan_defects.py webbed ../shared/footbench/standard --cases 10 \\
        --radii 0.004,0.006,0.008
    .venv/bin/python tools/scan_defects.py end ../shared/footbench/standard --cases 10 \\
        --lengths 0.01,0.02 [--clouds]
    .venv/bin/python tools/scan_defects.py density ../shared/footbench/standard --cases 10 \\
        --kinds heel,top,side,step,patches

Sizes in metres. `touching` stands the next case, mirrored into a right foot, beside each
case (a gap of 0 touches, a negative one presses them together) and scores the case's own
foot, the one the template's side keeps. `winding` runs on the first N *mesh* cases (a
point cloud has no winding): inside out, and half the faces flipped at random. `sole` too:
the vertices facing down past a limit left out (a foot standing on an opaque floor), as a
mesh and as bare points; `cut-sole` cuts at each height (open and capped) and then takes the
sole away (the first `--facing-down` limit), on mesh cases; `webbed` bridges the toe gaps of
mesh cases with a skin (a morphological closing of each `--radii`) and registers them as bare
points, next to the same vertices without the skin ("clean, points"); `end` cuts `--lengths`
off the toes and off the heel, square to the foot's long axis (a scanner's field of view),
on mesh cases, as meshes and as bare points (`--clouds`: on the suite's random-sampled point
clouds instead); `density` draws `--sample` bare points on each mesh case with a density that
varies over the foot (`--kinds`, scan_defects.resampled_unevenly), next to an even draw. A hole is cut around a true landmark (`end`:
the big toe's tip, the heel); the table then also says how often that landmark was flagged
as not seen (`Result.landmark_in_scan`) and its mean error. `--as-points` takes the first N
*mesh* cases and registers them without their faces (bare vertices: a cloud's holes). `holes` cuts `--count` holes of `--radius` around
random points of each *mesh* case, `--draws` sets of them per case. `--set OPTION=VALUE`
applies to every run (e.g. `--set crop_leg=False` for the leg before the crop). Every row
also counts the fits done again from other rigid poses (`Result.repose`: kept / tried) and
the landmarks warned about as distorted (`Result.landmark_distorted`: the fit
stretched the template around them too unevenly) and lists their errors.
"""
from __future__ import annotations

import argparse
import itertools
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from footlandmarks import scan_defects, suite  # noqa: E402
from footlandmarks.bench import parse_overrides  # noqa: E402
from footlandmarks.core import predict_landmarks  # noqa: E402
from footlandmarks.core.landmarks import landmark_error  # noqa: E402


def settings(a, other):
    """[(label, make(mesh, truth_landmarks, template_landmarks) -> (points, faces), landmark)];
    other: {"mesh", "truth"} of the case beside it (touching), filled in per case."""
    out = [("clean", lambda m, g, lm: (m.vertices, m.faces), None)]
    if a.defect == "touching":
        for gap in _floats(a.gaps):
            out.append((f"other foot, gap {1000 * gap:+.0f} mm",
                        lambda m, g, lm, gap=gap: (scan_defects.add_other_foot(
                            m.vertices, g, other["mesh"].vertices, other["truth"], lm, gap=gap), None),
                        None))
    elif a.defect == "leg":
        for h in _floats(a.heights):
            for t in _floats(a.tilts):
                out.append((f"leg {100 * h:.0f} cm, tilt {t:.0f} deg" + (f", calf {a.calf:g}x" if a.calf != 1 else ""),
                            lambda m, g, lm, h=h, t=t: (scan_defects.add_leg(m.vertices, g, lm, h, t,
                                                                             calf=a.calf), None),
                            None))
    elif a.defect == "cut":
        for h in _floats(a.heights):
            for cap in (False, True):
                out.append((f"cut {100 * h:.0f} cm up, {'capped' if cap else 'open'}",
                            lambda m, g, lm, h=h, cap=cap: scan_defects.cut_ankle(m.vertices, m.faces, g, lm,
                                                                                  h, cap), None))
    elif a.defect == "cut-sole":
        # the usual phone scan: cut at the ankle and nothing facing down seen
        down = _floats(a.facing_down)[0]
        for h in _floats(a.heights):
            for cap in (False, True):
                out.append((f"cut {100 * h:.0f} cm, {'capped' if cap else 'open'}, no sole",
                            lambda m, g, lm, h=h, cap=cap: scan_defects.without_sole(
                                *scan_defects.cut_ankle(m.vertices, m.faces, g, lm, h, cap), g, lm, down),
                            None))
    elif a.defect == "winding":
        out.append(("inside out", lambda m, g, lm: (m.vertices, scan_defects.wind_faces(m.faces)), None))
        out.append(("half the faces flipped",
                    lambda m, g, lm: (m.vertices, scan_defects.wind_faces(m.faces, 0.5)), None))
    elif a.defect == "sole":
        for down in _floats(a.facing_down):
            label = f"no sole (normals {abs(np.degrees(np.arcsin(-down))):.0f}+ deg below level)"
            out.append((label, lambda m, g, lm, d=down: scan_defects.without_sole(m.vertices, m.faces, g, lm,
                                                                                  d), None))
            out.append((label + ", points", lambda m, g, lm, d=down: (scan_defects.without_sole(
                m.vertices, m.faces, g, lm, d)[0], None), None))
    elif a.defect == "floor":
        for n in _floats(a.points):
            out.append((f"floor of {int(n)} points",
                        lambda m, g, lm, n=int(n): (scan_defects.add_floor(m.vertices, g, lm, n), None), None))
    elif a.defect == "noise":
        for sd in _floats(a.sigmas):
            out.append((f"noise {1000 * sd:.1f} mm more",
                        lambda m, g, lm, sd=sd: (scan_defects.add_noise(m.vertices, sd), m.faces), None))
    elif a.defect == "webbed":
        out[0] = ("clean, points", lambda m, g, lm: (m.vertices, None), None)
        for r in _floats(a.radius_list):
            out.append((f"toes webbed, r={1000 * r:.0f} mm", lambda m, g, lm, r=r: (
                scan_defects.webbed_toes(m.vertices, m.faces, g, lm, r), None), None))
    elif a.defect == "end":
        if not a.clouds:
            out.append(("clean, points", lambda m, g, lm: (m.vertices, None), None))
        for end, length in itertools.product(("toes", "heel"), _floats(a.lengths)):
            label = f"{1000 * length:.0f} mm off the {end}"
            name = "big_toe_tip" if end == "toes" else "heel"      # the landmark it takes first
            if not a.clouds:
                out.append((label, lambda m, g, lm, e=end, n=length: scan_defects.cut_end(
                    m.vertices, m.faces, g, lm, n, e), name))
            out.append((label + ", points", lambda m, g, lm, e=end, n=length: (scan_defects.cut_end(
                m.vertices, m.faces, g, lm, n, e)[0], None), name))
    elif a.defect == "density":
        out[0] = ("evenly sampled, points", lambda m, g, lm: (scan_defects.resampled_unevenly(
            m.vertices, m.faces, g, lm, "even", a.sample), None), None)
        for kind in a.kinds.split(","):
            out.append((f"{kind}, points", lambda m, g, lm, kind=kind: (scan_defects.resampled_unevenly(
                m.vertices, m.faces, g, lm, kind, a.sample), None), None))
    elif a.defect == "holes":
        for n in _floats(a.count):
            for d in range(a.draws):
                out.append((f"{int(n)} holes r={1000 * a.radius:.0f} mm, set {d}",
                            lambda m, g, lm, n=int(n), d=d: scan_defects.random_holes(
                                m.vertices, m.faces, n, a.radius, seed=d), None))
    else:
        for name in a.at.split(","):
            out.append((f"hole r={100 * a.radius:.0f} cm at {name}",
                        lambda m, g, lm, name=name: scan_defects.cut_hole(m.vertices, m.faces, g[name], a.radius),
                        name))
    return out


def _floats(text):
    return [float(x) for x in text.split(",")]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("defect", choices=["leg", "cut", "floor", "hole", "noise", "touching",
                                           "winding", "sole", "holes", "cut-sole", "webbed", "end",
                                           "density"])
    ap.add_argument("suite")
    ap.add_argument("--cases", type=int, default=10)
    ap.add_argument("--heights", help="leg: lengths above the ankle (default 0.15,0.25,0.4); "
                                      "cut: heights above the sole (default 0.12,0.1,0.08), m")
    ap.add_argument("--tilts", default="0,25", help="leg tilt towards the toes (degrees)")
    ap.add_argument("--calf", type=float, default=1.0,
                    help="leg radius 30 cm up, in ankle radii (1: a straight tube)")
    ap.add_argument("--points", default="750,5000", help="floor points before the occluded part")
    ap.add_argument("--radius", type=float, help="hole radius (m; hole 0.03, holes 0.006)")
    ap.add_argument("--radii", dest="radius_list", default="0.004,0.006",
                    help="webbed: closing radii (m): the gaps narrower than that filled")
    ap.add_argument("--lengths", default="0.01,0.02", help="end: how much of the foot is cut off (m)")
    ap.add_argument("--count", default="20,60", help="holes: holes per case")
    ap.add_argument("--draws", type=int, default=2, help="holes: sets of holes per case")
    ap.add_argument("--sigmas", default="0.001,0.002,0.003", help="noise added, per axis (m)")
    ap.add_argument("--facing-down", default="-0.3,0",
                    help="sole: vertices whose upright normal's z is below this are not seen")
    ap.add_argument("--gaps", default="0,0.005,-0.005", help="between two touching feet (m)")
    ap.add_argument("--at", default="heel,arch2,toe3_tip,lateral_extreme,medial_extreme")
    ap.add_argument("--as-points", action="store_true",
                    help="the first N *mesh* cases, given without their faces (bare vertices)")
    ap.add_argument("--clouds", action="store_true",
                    help="end: the first N *point-cloud* cases instead (bare points only)")
    ap.add_argument("--kinds", default="heel,top,side,step,patches",
                    help="density: how the density varies (scan_defects.DENSITIES)")
    ap.add_argument("--sample", type=int, default=8000, help="density: points drawn on each mesh")
    ap.add_argument("--set", action="append", default=[], metavar="OPTION=VALUE")
    a = ap.parse_args(argv)
    a.radius = a.radius or (0.006 if a.defect == "holes" else 0.03)
    a.heights = a.heights or {"cut": "0.12,0.1,0.08", "cut-sole": "0.1"}.get(a.defect, "0.15,0.25,0.4")
    overrides = parse_overrides(a.set)
    V, lm = suite.source_template(a.suite, "5k")
    other = {}
    rows = settings(a, other)
    errors = {label: [] for label, _, _ in rows}
    secs = {label: [] for label, _, _ in rows}
    unseen = {label: 0 for label, _, _ in rows}
    at = {label: [] for label, _, _ in rows}          # the landmark a hole is cut round: its error
    uneven = {label: [] for label, _, _ in rows}      # errors of landmarks warned about as distorted
    reposed = {label: [0, 0] for label, _, _ in rows}  # fits done again from other poses: tried, kept
    if a.defect == "end" and a.clouds:
        cases = list(itertools.islice((c for c in suite.iter_cases(a.suite) if c[1].faces is None),
                                      a.cases))
    elif a.defect in ("winding", "sole", "holes", "cut-sole", "webbed", "end", "density") or a.as_points:
        cases = list(itertools.islice((c for c in suite.iter_cases(a.suite) if c[1].faces is not None),
                                      a.cases))
    else:
        cases = list(suite.iter_cases(a.suite, a.cases + 1 if a.defect == "touching" else a.cases))
    for i, (cid, mesh, truth, to_mm) in enumerate(cases[:a.cases]):
        g = {k: np.asarray(v, float) for k, v in truth["landmarks"].items()}
        nxt = cases[(i + 1) % len(cases)]
        other.update(mesh=nxt[1], truth={k: np.asarray(v, float) for k, v in nxt[2]["landmarks"].items()})
        for label, make, name in rows:
            X, F = make(mesh, g, lm)
            t = time.perf_counter()
            r = predict_landmarks(V.vertices, lm, X, template_faces=V.faces,
                                  target_faces=None if a.as_points else F, **overrides)
            secs[label].append(time.perf_counter() - t)
            err, per = landmark_error(r.landmarks, g, to_mm)
            errors[label].append(err)
            uneven[label] += [per[n] for n, v in r.landmark_distorted.items() if v and n in per]
            reposed[label][0] += r.repose != ""
            reposed[label][1] += r.repose == "kept"
            if name:
                unseen[label] += not r.landmark_in_scan[name]
                at[label].append(per[name])
        print(cid, "  ".join(f"{e[-1]:.2f}" for e in errors.values()), flush=True)
    print(f"\n{'setting':34s} mean / median / max mm (fail)  s/case  reposed  distorted (their mm)"
          + ("  flagged  its landmark mm" if a.defect in ("hole", "end") else ""))
    for label, _, name in rows:
        e = np.array(errors[label])
        line = (f"{label:34s} {e.mean():5.2f} / {np.median(e):5.2f} / {e.max():6.1f} ({int((e > 15).sum())})"
                f"   {np.median(secs[label]):5.2f}   {reposed[label][1]}/{reposed[label][0]:<3d}"
                f"  {len(uneven[label]):3d} ({', '.join(f'{x:.0f}' for x in sorted(uneven[label])) or '-'})")
        if name:
            line += f"   {unseen[label]}/{len(e)}    {np.mean(at[label]):5.2f}"
        print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
