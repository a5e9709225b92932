"""Foot measurements: accuracy on footbench, and the figure that defines them.

    python -m footlandmarks.measure ../shared/footbench/standard [--cases N] [--json F]
    python -m footlandmarks.measure --figure docs/measurements.png

The first registers the template onto every case (default options), measures
the case's own surface once with the true landmarks and once with the
predicted ones, and prints the mean absolute error per measurement (mm; the
big toe angle in degrees) next to the mean true value. The second draws the
FIND template (footbench 5k) with its landmarks, the foot axis and every
measured line and section, from above and from the side (needs matplotlib).
"""
from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

from .core import Options, predict_landmarks
from .core.landmarks import read_landmarks
from .core.measurements import NEEDS, foot_frame, foot_measurements, measurement_values
from .core.meshio import read_mesh
from .progress import Progress
from .suite import iter_cases, load_index, source_template


def measurement_errors(suite_dir: str, n_cases=None, resolution="5k", options=None, progress=True):
    tm, lm = source_template(suite_dir, resolution)
    rows = {}
    bar = Progress(len(load_index(suite_dir, n_cases)), enabled=progress)
    for cid, m, truth, to_mm in iter_cases(suite_dir, n_cases):
        r = predict_landmarks(tm.vertices, lm, m.vertices, template_faces=tm.faces,
                              target_faces=m.faces, options=options or Options())
        true = measurement_values(foot_measurements(truth["landmarks"], m.vertices, m.faces))
        pred = r.measurement_values
        rows[cid] = {k: {"true": _mm(true[k], k, to_mm), "predicted": _mm(pred[k], k, to_mm)}
                     for k in NEEDS}
        bar.step(cid)
    bar.close()
    summary = {}
    for k in NEEDS:
        pairs = [(v[k]["true"], v[k]["predicted"]) for v in rows.values()
                 if v[k]["true"] is not None and v[k]["predicted"] is not None]
        if pairs:
            t, p = np.array(pairs).T
            summary[k] = {"mae": float(np.mean(np.abs(p - t))), "mean_true": float(np.mean(t)),
                          "bias": float(np.mean(p - t)), "n": len(pairs)}
    return summary, rows


def _mm(v, k, to_mm):
    if v is None:
        return None
    return float(v) if k == "big_toe_angle" else float(v) * to_mm


def draw_figure(path: str, template_ply: str, landmarks_json: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    m = read_mesh(template_ply)
    lm = read_landmarks(landmarks_json)
    f = foot_frame(lm, m.vertices)
    vals = measurement_values(foot_measurements(lm, m.vertices, m.faces))
    L = vals["foot_length"]
    # foot coordinates: x along the axis from the heel, y lateral, z up from the ground
    def fc(P):
        P = np.atleast_2d(P)
        return np.c_[f.along(P), f.across(P), f.height(P)]
    V = fc(m.vertices)
    P = {k: fc(v)[0] for k, v in lm.items()}
    fig, (top, side) = plt.subplots(1, 2, figsize=(13, 5.2))
    for ax, (i, j), title in ((top, (0, 1), "from above (x along the foot axis, y lateral)"),
                              (side, (0, 2), "from the medial side (z up from the ground)")):
        ax.scatter(V[:, i] * 1000, V[:, j] * 1000, s=0.3, c="0.75", rasterized=True)
        for k, p in P.items():
            ax.plot(p[i] * 1000, p[j] * 1000, "o", ms=5, color="tab:red")
            ax.annotate(k, (p[i] * 1000, p[j] * 1000), fontsize=7, xytext=(3, 3),
                        textcoords="offset points")
        ax.set_aspect("equal")
        ax.set_title(title, fontsize=10, pad=4)
        ax.set_xlabel("mm")
    # top view: axis, length, ball width, heel width section, toe angle
    top.plot([0, L * 1000], [0, 0], "k--", lw=1)
    top.annotate("foot axis (heel -> 2nd toe)", (L * 500, 2), fontsize=8)
    tip = max(("big_toe_tip", "toe2_tip", "toe3_tip", "toe4_tip", "toe5_tip"), key=lambda t: P[t][0])
    top.annotate("", xy=(P[tip][0] * 1000, -60), xytext=(0, -60),
                 arrowprops=dict(arrowstyle="<->", color="tab:blue"))
    top.text(L * 500, -68, f"foot length {vals['foot_length'] * 1000:.0f} mm", color="tab:blue",
             ha="center", fontsize=8)
    mx, lx = P["medial_extreme"], P["lateral_extreme"]
    top.plot([mx[0] * 1000, lx[0] * 1000], [mx[1] * 1000, lx[1] * 1000], color="tab:green", lw=2)
    top.text(lx[0] * 1000 + 8, 62, f"ball width {vals['ball_width'] * 1000:.0f} mm\n"
             f"ball girth {vals['ball_girth'] * 1000:.0f} mm\n(vertical plane through both)",
             color="tab:green", fontsize=8, va="top")
    for frac, name, col in ((0.16, "heel_width", "tab:purple"), (0.5, "instep_girth", "tab:orange")):
        x = frac * L * 1000
        top.axvline(x, color=col, lw=1)
        top.text(x + 2, 62, f"{name.replace('_', ' ')}\n{vals[name] * 1000:.0f} mm\n({frac:.0%} of length)",
                 color=col, fontsize=8, va="top")
    top.set_ylim(-80, 80)
    bt = P["big_toe_tip"]
    top.plot([mx[0] * 1000, bt[0] * 1000], [mx[1] * 1000, bt[1] * 1000], color="tab:brown", lw=1.5)
    top.text(bt[0] * 1000 - 40, bt[1] * 1000 - 14, f"big toe angle {vals['big_toe_angle']:.1f} deg",
             color="tab:brown", fontsize=8)
    # side view: ground, instep height, arch height
    side.axhline(0, color="k", lw=1)
    side.text(2, -8, "ground (plane of the lowest 5 % of the sole)", fontsize=8)
    x = 0.5 * L * 1000
    side.annotate("", xy=(x, vals["instep_height"] * 1000), xytext=(x, 0),
                  arrowprops=dict(arrowstyle="<->", color="tab:orange"))
    side.text(x + 3, vals["instep_height"] * 1000 * 0.5, f"instep height\n{vals['instep_height'] * 1000:.0f} mm",
              color="tab:orange", fontsize=8)
    ah = max(("arch1", "arch2", "arch3"), key=lambda a: P[a][2])
    side.annotate("", xy=(P[ah][0] * 1000, P[ah][2] * 1000), xytext=(P[ah][0] * 1000, 0),
                  arrowprops=dict(arrowstyle="<->", color="tab:cyan"))
    side.text(P[ah][0] * 1000 + 3, 5, f"arch height {vals['arch_height'] * 1000:.0f} mm", color="tab:cyan",
              fontsize=8)
    fig.suptitle("footlandmarks measurements on the FIND template (definitions: core/measurements.py)")
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=110)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m footlandmarks.measure", description=__doc__.splitlines()[0])
    ap.add_argument("suite", nargs="?", help="footbench suite for the accuracy table")
    ap.add_argument("--cases", type=int)
    ap.add_argument("--json")
    ap.add_argument("--figure", help="write the definition figure (PNG) here")
    a = ap.parse_args(argv)
    if a.figure:
        from .batch import shared_root
        std = os.path.join(shared_root(), "footbench", "standard", "source")
        draw_figure(a.figure, os.path.join(std, "template_5k.ply"), os.path.join(std, "template_landmarks.json"))
        print(f"wrote {a.figure}")
    if a.suite:
        summary, rows = measurement_errors(a.suite, a.cases)
        print(f"{'measurement':16s} {'MAE':>8s} {'bias':>8s} {'mean true':>10s}   (mm; angle in deg)")
        for k, s in summary.items():
            print(f"{k:16s} {s['mae']:8.2f} {s['bias']:8.2f} {s['mean_true']:10.1f}   n={s['n']}")
        if a.json:
            with open(a.json, "w") as f:
                json.dump({"summary": summary, "cases": rows}, f, indent=1)
    if not (a.figure or a.suite):
        ap.error("give a suite directory and/or --figure")
    return 0


if __name__ == "__main__":
    sys.exit(main())
