"""The rigid stage of a whole-foot scan: multi-start CPD per side, polished, and the side vote.

Both sets come normalised (unit robust bounding-box diagonal). The template (and, for
side="auto", its mirror image) is aligned to the scan; the side whose votes say it fits
better is kept. ``working_frame`` then brings the scan to the template's normalised frame,
where every stage after this one runs (docs/method-notes.md, "Rigid stage").
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .geometry import MIRROR, Similarity, even_subsample, subsample
from .options import Options
from .rigid import (Affine, icp_affine_symmetric, icp_scaled, multi_start_cpd, pca_starts,
                    symmetric_fit_score)

POLISH_SCAN_POINTS = 8000             # scan points pairing scan -> template in the ICP polishes and
                                      # side scores: a uniform subset of a denser scan (a 30k-point
                                      # scan then costs about what a 5k one does)
SIDE_DECIDED = 2.0                    # side votes: a gap of the first two beyond this decides alone
                                      # (74 standard and hard whole feet: the third vote 0.6-1.45,
                                      # never against the first two; they summed 0.66-3.8, past 2.0
                                      # on 49): the third, an affine ICP per side, is then skipped
SAME_POSE = 0.03                      # other_poses: two poses of one side whose template points lie
                                      # this far apart on average (normalised, ~8 mm on a foot) are
                                      # one pose (starts that converged together)


def rigid_stage(Xn, Vn, opts: Options, method: str, rng, polish=None, poses=None, even=None):
    """(T template_n -> target_n, mirrored?, side score margin, CPD sigma^2).

    even: an unevenly dense scan's evener subset (indices, core.scan_density): the CPDs
    sample it and take their start axes from it, not from the whole.

    side="auto" fits the template and its mirror image and keeps the likelier:
    a right foot is a mirrored left foot, and the landmark names stay right
    (the medial extreme of the mirror is still medial). The decision adds three
    votes, each scaled by its typical gap between the right and the wrong side
    on footbench: the CPD log-likelihood (0.3 per point), the trimmed symmetric
    surface distance after the ICP polish (0.006) and the same after an affine
    polish (0.005). Each alone got one or two of 120 full-foot cases wrong;
    together, none. The third (an affine ICP per side) is only run when the first two
    leave the gap within SIDE_DECIDED: no third vote seen came near that size.
    """
    sides = side_hypotheses(opts)
    fits = {}
    tree_x = cKDTree(Xn)             # built once: a real scan's tree costs more than the fits using it
    Xr = Xn if polish is None else Xn[polish]
    Xc = Xn if even is None else Xn[even]
    for mirrored in sides:
        Vs = Vn @ MIRROR.T if mirrored else Vn
        if method == "icp":
            T, score = icp_baseline(Xn, Vs, rng)
            fits[mirrored] = _SideFit([score / 0.006], T, None, score)
            continue
        rig = multi_start_cpd(Xc, Vs, rng, w=opts.cpd_w, n_roll=opts.n_roll,
                              scale_bounds=opts.scale_bounds)
        # CPD on subsets with an outlier weight leaves a small bias (scale a little low); a
        # trimmed ICP on the dense sets polishes it (exact for a scan equal to the template)
        Vp = Vs[even_subsample(Vs, 1500, rng)]
        T, _, _ = icp_scaled(Xn, Vp, rig.transform, max_iter=10, trim=0.9, tol=1e-5,
                             scale_bounds=opts.scale_bounds, tree=tree_x)
        votes = [rig.cpd.objective / 0.3]
        Y = T.apply(Vp)
        score = (symmetric_fit_score(Y, Xn, tree_x=tree_x, X_rev=Xr)
                 if len(sides) == 2 or poses is not None else None)
        if len(sides) == 2:
            votes.append(score / 0.006)
        fits[mirrored] = _SideFit(votes, T, rig.cpd.sigma2, score, Y)
    if len(fits) == 2:
        gap = sum(fits[True].votes) - sum(fits[False].votes)    # > 0: the mirror fits worse
        if abs(gap) <= SIDE_DECIDED and method != "icp":
            for f in fits.values():
                A = icp_affine_symmetric(Xn, f.polished, Affine(np.eye(3), np.zeros(3)), max_iter=6,
                                         tree_x=tree_x, X_rev=Xr)
                f.votes.append(symmetric_fit_score(A.apply(f.polished), Xn, tree_x=tree_x, X_rev=Xr)
                               / 0.005)
            gap = sum(fits[True].votes) - sum(fits[False].votes)
        mirrored, margin = gap < 0, abs(gap)
    else:
        mirrored, margin = sides[0], float("nan")
    if poses is not None:
        # poses: filled with {mirrored?: (T, its trimmed symmetric distance to the scan)}
        poses.update({m: (f.T, f.score) for m, f in fits.items()})
    return fits[mirrored].T, mirrored, margin, fits[mirrored].sigma2


@dataclass
class _SideFit:
    """One side's rigid fit in rigid_stage: its side votes so far, the transform, CPD's
    sigma^2 (None for the icp baseline), its trimmed symmetric distance to the scan (None
    when unused) and the polished template subset the third vote starts from."""

    votes: list
    T: Similarity
    sigma2: float | None
    score: float | None
    polished: np.ndarray | None = None


def other_poses(Xn, Vn, opts: Options, rng, kept: tuple, n: int, polish=None, even=None) -> tuple:
    """(kept's trimmed symmetric distance to the scan, up to n rigid poses unlike kept = (T,
    mirrored?), best first: [(T, mirrored?, its distance, CPD sigma^2)]), the distances all of
    the same template points. Every start of the multi-start CPD is refined
    (not the likeliest three alone) and polished like the rigid stage's own pose, on each side
    the options allow; poses within SAME_POSE of a better one, or of kept, are one.

    For a fit that bent the template far more than feet bend (api._repose): on strongly
    plantarflexed feet (the leg raked back 45 degrees) CPD's likelihood on 200 points ranks a
    pose turned end to end first, while the right pose, polished, fits the scan closer
    (docs/method-notes.md, "A whole foot's wrong pose, found again by the graph")."""
    tree_x = cKDTree(Xn)
    Xr = Xn if polish is None else Xn[polish]
    Xc = Xn if even is None else Xn[even]
    found, kept_score = [], None
    for mirrored in side_hypotheses(opts):
        Vs = Vn @ MIRROR.T if mirrored else Vn
        rig = multi_start_cpd(Xc, Vs, rng, w=opts.cpd_w, n_roll=opts.n_roll,
                              scale_bounds=opts.scale_bounds, keep=2 * opts.n_roll)     # every start
        Vp = Vs[even_subsample(Vs, 1500, rng)]
        same = [kept[0].apply(Vp)] if kept[1] == mirrored else []
        if same:
            kept_score = symmetric_fit_score(same[0], Xn, tree_x=tree_x, X_rev=Xr)
        polished = []
        for r in rig.refined:
            T, _, _ = icp_scaled(Xn, Vp, r.transform, max_iter=10, trim=0.9, tol=1e-5,
                                 scale_bounds=opts.scale_bounds, tree=tree_x)
            Y = T.apply(Vp)
            polished.append((symmetric_fit_score(Y, Xn, tree_x=tree_x, X_rev=Xr), T, r.sigma2, Y))
        polished.sort(key=lambda p: p[0])
        for score, T, sigma2, Y in polished:
            if all(np.mean(np.linalg.norm(Y - Z, axis=1)) > SAME_POSE for Z in same):
                same.append(Y)
                found.append((T, mirrored, score, sigma2))
    found.sort(key=lambda p: p[2])
    if kept_score is None:                  # kept on a side the options no longer allow
        kept_score = pose_distance(Xn, Vn, *kept, polish)
    return kept_score, found[:n]


def pose_distance(Xn, Vn, T: Similarity, mirrored: bool, polish=None) -> float:
    """The trimmed symmetric distance to the scan of the whole template (a fixed spread of 1500
    or so of its points) in the pose T, mirrored or not: how the rigid stage's own pose score
    reads, on the whole template even where a cut's rounds fitted a part of it."""
    Vs = Vn @ MIRROR.T if mirrored else Vn
    return symmetric_fit_score(T.apply(Vs[::max(1, len(Vs) // 1500)]), Xn,
                               X_rev=None if polish is None else Xn[polish])


def side_hypotheses(opts: Options) -> tuple:
    """The mirrored? hypotheses to fit: one when the side is given, both for "auto"."""
    return {"same": (False,), "mirrored": (True,), "auto": (False, True)}[opts.side]


def polish_index(n, rng):
    """Which of n scan points pair scan -> template in the polishes: None (all), or for a scan
    denser than POLISH_SCAN_POINTS a uniform random subset of that many (drawn only then, so
    the random streams of ordinary scans stay as they were)."""
    return None if n <= POLISH_SCAN_POINTS else subsample(n, POLISH_SCAN_POINTS, rng)


def icp_baseline(Xn, Vn, rng):
    """Scaled rigid ICP from each PCA start, the best by trimmed symmetric distance."""
    Xs = Xn[subsample(len(Xn), 2000, rng)]
    Ys = Vn[subsample(len(Vn), 2000, rng)]
    tree = cKDTree(Xs)
    best = None
    for S in pca_starts(Ys, Xs):
        T, _, _ = icp_scaled(Xs, Ys, S, max_iter=40, tree=tree)
        sc = symmetric_fit_score(T.apply(Ys), Xs)
        if best is None or sc < best[0]:
            best = (sc, T)
    return best[1], best[0]


def working_frame(Vn, Ln, F, Xn, T, mirrored):
    """(M, template, landmarks, faces, scan) in the working frame: the template's normalised
    frame, mirrored (M) if so decided. The scan comes to the template, so every setting
    after the rigid stage means the same for any scan."""
    M = MIRROR if mirrored else np.eye(3)
    Fw = F[:, ::-1].copy() if (mirrored and F is not None) else F
    return M, Vn @ M.T, Ln @ M.T, Fw, T.inverse().apply(Xn)
