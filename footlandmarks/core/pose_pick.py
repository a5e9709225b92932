"""Choosing among rigid poses by how much the graph must bend the template to fit each.

A sole-only scan's slab distances barely tell its poses (and sides) apart; fitting the
wrong one takes far more bending (docs/method-notes.md, "Which pose of a sole").
"""
from __future__ import annotations

import copy
import time

from .correspondences import TargetSurface
from .graph_stage import fit_problem, graph_problem, moved, with_fitted
from .options import Options
from .partial import ONE_SIDED_SCALE, align_one_sided, below_rim
from .rigid_stage import side_hypotheses, working_frame

ONE_SIDED_POSES = 8                   # one-sided scans: rigid poses refined and ranked by the
                                      # graph's bending (4: 4 of 40 soles on the wrong side, 8: 1)
PRUNE_BENDING = 2.5                   # one-sided scans: a pose bending this many times the least
                                      # after the first stiff stage is not ranked further (of 57
                                      # soles' winners the most was 1.8; about 2-3 of 8 go on)
RIM_MIN_SEEN = 0.05                   # one-sided scans: below this share of the template short of
                                      # the rim (a sliver of a sole), the whole template is fitted
BENDING_SIDE = 0.25                   # one-sided scans: the other side bending this much more
                                      # (relative) is a side score of 1


def one_sided_stage(Xn, Vn, opts: Options, rng):
    """The rigid stage for a scan that saw one side only (core.partial)."""
    sides = side_hypotheses(opts)
    fit = align_one_sided(Xn, Vn, rng, sides=sides, n_roll=opts.n_roll, w=opts.cpd_w,
                          scale_bounds=ONE_SIDED_SCALE,
                          keep=ONE_SIDED_POSES if opts.pick_by_bending else 4,
                          refine_other=opts.pick_by_bending)
    margin = fit.margin if len(sides) == 2 else float("nan")
    poses = [(T, m) for _, m, T in fit.candidates] if opts.pick_by_bending else []
    return fit.transform, fit.mirrored, margin, None, poses


def pick_by_bending(candidates, Vn, Ln, F, Xn, FX, scan_normals, opts, rng_surface, rng_fit,
                    report, timings):
    """The graph's fit from the rigid pose of a one-sided scan that bends the template least
    ((Yd, LYd, fit points, trace, target), T, mirrored, side margin). On a sole the rigid
    stage's slab distances barely tell the sides apart (the wrong side often fits closer),
    but fitting the wrong side, or a pose turned on the sole, takes far more bending
    (docs/method-notes.md). The poses are ranked by the bending of the stiff stages alone
    (on the coarse points; cut to 6 iterations they ranked 4 of 40 soles wrong again); after
    each stiff stage but the last, poses bending PRUNE_BENDING times the least are dropped
    (the other side's least bent stays, for the side score), and the best goes on from the
    last stiff stage to the end. Every pose's fit draws the same subsets."""
    t, graph_s, n = time.perf_counter(), 0.0, len(candidates)
    n_stiff = max(1, opts.coarse_stages)
    poses = []
    for i, (T, mirrored) in enumerate(candidates):
        report(0.1 + 0.1 * i / n, f"pose {i + 1} of {n}")
        _, Vw, Lw, Fw, Xw = working_frame(Vn, Ln, F, Xn, T, mirrored)
        target = TargetSurface.build(Xw, FX, max_pull=opts.max_reverse_points,
                                     rng=copy.deepcopy(rng_surface),
                                     normals=None if scan_normals is None else scan_normals @ T.R,
                                     border=opts.cloud_border)
        p = graph_problem(Vw, Fw, target, opts, copy.deepcopy(rng_fit), lambda f, st: None, timings,
                          True)
        graph_s += timings["graph"]
        # a bare cloud's border (core.cloud_border) only in the winner's softer stages: in the
        # ranking it made most soles 0.1-0.5 mm better but flipped one of 20 open 3 cm soles to
        # the wrong side (the bending then near a tie either way); in the winner's stages alone
        # the poses stay those of before (those 20 soles 7.86 -> 7.84 mm)
        border, target.border = target.border, None
        poses.append(dict(mirrored=mirrored, T=T, Vw=Vw, Lw=Lw, Fw=Fw, Xw=Xw, target=target,
                          problem=p, state=None, border=border))
    alive = list(range(n))
    for s in range(n_stiff):
        for k, i in enumerate(alive):
            q = poses[i]
            report(0.2 + 0.3 * (s + k / len(alive)) / n_stiff, f"pose {i + 1} of {n}")
            q["state"] = fit_problem(q["problem"], q["Vw"], q["target"], opts, lambda f, st: None,
                                     first=s, last=s + 1, start=q["state"])
        alive.sort(key=lambda i: (poses[i]["state"][2].bending, i))
        if s < n_stiff - 1:
            least = poses[alive[0]]["state"][2].bending
            other = [i for i in alive if poses[i]["mirrored"] != poses[alive[0]]["mirrored"]][:1]
            alive = [i for i in alive
                     if poses[i]["state"][2].bending <= PRUNE_BENDING * least or i in other]
    best = poses[alive[0]]
    bend = best["state"][2].bending
    other = [poses[i]["state"][2].bending for i in alive if poses[i]["mirrored"] != best["mirrored"]]
    margin = (other[0] / bend - 1.0) / BENDING_SIDE if other and opts.side == "auto" else float("nan")
    p = best["problem"]
    best["target"].border = best["border"]
    seen = None if opts.rim_band is None else below_rim(best["Vw"], best["Xw"], opts.rim_band)
    if seen is not None and seen.mean() >= RIM_MIN_SEEN:
        # the softer stages fit the template only short of the scan's open rim: pulled to the
        # rim, the template's walls there sank into the slab (40 3 cm soles 9.41 -> 7.80 mm mean);
        # the ranking above keeps every point (with the band it took one sole to a wrong pose)
        p = with_fitted(p.graph, best["Vw"], best["Fw"], best["target"], opts,
                        copy.deepcopy(rng_fit), True, seen, coarse_points=False)
    R, Tn, tr = fit_problem(p, best["Vw"], best["target"], opts,
                            lambda f, st: report(0.5 + 0.45 * f, st), first=n_stiff, start=best["state"])
    timings["graph"], timings["nonrigid"] = graph_s, time.perf_counter() - t - graph_s
    # moved by the same graph either way; the ranking's points (all of the template) are what
    # the coverage and residual diagnostics describe, as for any other scan
    return ((*moved(best["problem"], best["Vw"], best["Lw"], R, Tn), tr, best["target"]), best["T"],
            best["mirrored"], margin)
