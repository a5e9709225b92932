"""The same generated feet as a mesh and as a cloud: does the scan's form change the answer?

footbench's suites give each foot in one form only (a 5k decimated mesh or a 5000-point cloud),
so its meshes and clouds are different feet. This makes feet the way footbench's generator does
(its own functions: FIND shape and pose codes, per-axis scale, a random pose, 0.3 mm noise) and
writes each in every form, so that forms can be compared foot by foot:

    mesh   the 5k decimated mesh (footbench's meshes)      bare   its vertices without faces
    cloud  5000 points drawn evenly on the full surface    full   the full 44k-vertex mesh

`make` needs the generator's dependencies (the venv made for make_footbench.py); `score` needs
only footlandmarks:

    PYTHONPATH=. /path/to/generator-venv/bin/python tools/same_feet.py make --out /tmp/feet --feet 30 --seed 123
    .venv/bin/python tools/same_feet.py score /tmp/feet --forms mesh,cloud [--set cpd_sampling=uniform]

`--plantarflexed` makes feet pointed down hard (seeds 777 and 778, 16 feet each, in
docs/benchmarks.md, "A foot pointed down hard"). Seeds 123 (30 feet) and 456 (40) gave docs/method-notes.md's "The affine CPD's scan points"
(clouds 3.14 / 3.00 mm against meshes 2.90 / 2.54 before `cpd_sampling`); with seed 123, feet 7
and 8 (strongly plantarflexed) fail as clouds (45 mm; 6-8 mm as meshes with their faces).
"""
from __future__ import annotations

import argparse
import glob
import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, ".."))

from footlandmarks.batch import BatchError, shared_dir  # noqa: E402  (../shared, or FOOTLANDMARKS_SHARED)

FORMS = ("mesh", "bare", "cloud", "full")


PLANTARFLEXED = (1.7, 2.5)            # --plantarflexed: FIND's second pose code drawn from this (sd)


def make(out: str, feet: int, seed: int, plantarflexed: bool = False) -> None:
    sys.path.insert(0, os.path.join(shared_dir(), "footbench"))
    import make_footbench as mf
    os.makedirs(out, exist_ok=True)
    rng = np.random.default_rng(seed)
    field = mf.FindField()
    V0, F0, ids = mf.load_template()
    for i in range(feet):
        # the draws in make_case's order, so a foot is one footbench could have made
        shape = np.clip(rng.normal(0, 1.5, 3), -3, 3)
        pose = np.clip(rng.normal(0, 1.0, 3), -2.5, 2.5)
        if plantarflexed:                 # the leg raked back 35-45 degrees (docs/benchmarks.md)
            pose[1] = rng.uniform(*PLANTARFLEXED)
        V = field.displace(V0.astype(np.float32), shape, pose).astype(np.float64)
        L = float(rng.uniform(0.9, 1.1))
        S = np.diag([L, L * rng.uniform(0.93, 1.07), L * rng.uniform(0.92, 1.08)])
        V = V @ S.T
        gt = V[ids].copy()
        D, FD = mf.decimate(V, F0, 5000)
        C = mf.sample_surface(V, F0, 5000, rng)
        D = D + rng.normal(0, 3e-4, D.shape)
        C = C + rng.normal(0, 3e-4, C.shape)
        R, t = mf.rotation(rng, 180, 5), rng.uniform(-0.1, 0.1, 3)
        np.savez(os.path.join(out, f"foot_{i:03d}.npz"), D=D @ R.T + t, FD=FD, C=C @ R.T + t,
                 gt=gt @ R.T + t, V=V @ R.T + t, F0=F0, shape=shape, pose=pose, scale=np.diag(S))
        print(f"foot_{i:03d} shape {np.round(shape, 2)} pose {np.round(pose, 2)}", flush=True)


def foot_number(path: str) -> int:
    """i of a foot_<i>.npz that make wrote."""
    return int(os.path.basename(path)[5:8])


def scan(z, form: str, rng):
    """(points, faces) of one foot in one form."""
    if form == "mesh":
        return z["D"], z["FD"]
    if form == "bare":
        return z["D"], None
    if form == "cloud":
        return z["C"], None
    return z["V"] + rng.normal(0, 3e-4, z["V"].shape), z["F0"]


def score(folder: str, forms, overrides: dict, seed: int, skip) -> int:
    from footlandmarks import suite
    from footlandmarks.core import Options, predict_landmarks
    from footlandmarks.core.landmarks import landmark_error
    tm, lm = suite.source_template(os.path.join(shared_dir(), "footbench", "standard"), "5k")
    names = list(lm)              # footbench's order (make_footbench.NAMES)
    opts = Options.preset("ours", seed=seed, **overrides)
    paths = [p for p in sorted(glob.glob(os.path.join(folder, "foot_*.npz")))
             if foot_number(p) not in skip]
    if not paths:
        print(f"no foot_*.npz in {folder}", file=sys.stderr)
        return 2
    errors = {f: [] for f in forms}
    for p in paths:
        z = np.load(p)
        truth = dict(zip(names, z["gt"]))
        rng = np.random.default_rng(foot_number(p))
        for f in forms:
            X, F = scan(z, f, rng)
            r = predict_landmarks(tm.vertices, lm, X, template_faces=tm.faces, target_faces=F, options=opts)
            errors[f].append(landmark_error(r.landmarks, truth, 1000.0)[0])
        print(os.path.basename(p)[:-4], "  ".join(f"{f} {errors[f][-1]:5.2f}" for f in forms), flush=True)
    print(f"\n{len(paths)} feet, mean / median mm (over 15 mm)")
    for f in forms:
        e = np.array(errors[f])
        print(f"{f:6s} {e.mean():5.2f} / {np.median(e):5.2f} ({int((e > 15).sum())})")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    m = sub.add_parser("make", help="generate feet (the generator's venv)")
    m.add_argument("--out", required=True)
    m.add_argument("--feet", type=int, default=30)
    m.add_argument("--seed", type=int, default=123)
    m.add_argument("--plantarflexed", action="store_true",
                   help=f"FIND's second pose code from {PLANTARFLEXED[0]}-{PLANTARFLEXED[1]} sd "
                        "(feet pointed down hard, their leg raked back)")
    s = sub.add_parser("score", help="register each foot in each form")
    s.add_argument("folder")
    s.add_argument("--forms", default="mesh,bare,cloud")
    s.add_argument("--set", action="append", default=[], metavar="OPTION=VALUE")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--skip", default="", help="feet to leave out, e.g. 7,8")
    a = ap.parse_args(argv)
    if a.cmd == "make":
        make(a.out, a.feet, a.seed, a.plantarflexed)
        return 0
    forms = a.forms.split(",")
    bad = [f for f in forms if f not in FORMS]
    if bad:
        ap.error(f"unknown form(s) {bad}; choose from {', '.join(FORMS)}")
    from footlandmarks.bench import parse_overrides
    skip = {int(x) for x in a.skip.split(",") if x}
    return score(a.folder, forms, parse_overrides(a.set), a.seed, skip)


if __name__ == "__main__":
    try:
        sys.exit(main())
    except BatchError as e:                  # no shared data where it was looked for
        print(e, file=sys.stderr)
        sys.exit(2)
