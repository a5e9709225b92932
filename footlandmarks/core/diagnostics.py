"""What a Result says about its own fit: distances to the scan, which landmarks the scan saw,
residual, coverage, and the warnings (units, side, scale, stretch, partial or poor fits).
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .ankle_cut import MISPOSED
from .correspondences import TargetSurface
from .distortion import best_affine
from .geometry import closest_points_on_mesh
from .partial import ONE_SIDED_SCALE

SIDE_MARGIN = 1.0                    # side score (see rigid_stage.rigid_stage) below which the side is uncertain
STRETCH_LIMITS = (0.5, 1.6)           # the fit's overall stretch of the template (singular values of
                                      # its best affine map): both suites and the real scans 0.70-1.29;
                                      # two touching feet under one template 1.9-3.0
BESIDE_LIMIT = 3.0                    # a point whose nearest scan point lies farther beside it than
                                      # this many scan spacings is past the scan's edge (diagnostics)


def diagnostics(LYd, fit_pts, target: TargetSurface, Xw, FX, whole=None) -> dict:
    """Distances to the scan, which landmarks the scan saw, residual and coverage (working frame).
    whole: points spread over the whole moved template, which the coverage is the share of
    (default fit_pts): the fit's own points leave out what an open edge or a cut end showed
    the scan lacks, and a scan without its toes must still say it covers less."""
    dist = surface_distance(LYd, target, Xw, FX)
    d_fit, _, beside_fit = offsets(fit_pts, target)
    d_rev = cKDTree(fit_pts).query(Xw)[0]
    # "near the scan": within a few times how far scan points are from the fit, and never
    # tighter than the scan's own sampling
    near = max(4.0 * float(np.median(d_rev)), 2.5 * target.spacing)
    # and over it: a landmark past the scan's edge (a cut-off toe) can be as close as that,
    # but its nearest scan point lies beside it (the edge), not below it along the normal
    # (40 full scans: above 3 x the spacing at 1 of 480 landmarks as point clouds, none as
    # meshes; the cut-off big and second toe tips of 20 cut scans: 2.7 x or more, median 4-5 x)
    beside = BESIDE_LIMIT * target.spacing
    over = offsets(LYd, target)[2] <= beside
    if target.edge is not None:
        # a mesh's open edge is known (or a cloud's cut end, core.cloud_ends): a landmark whose
        # nearest scan point is on it lies past it
        # (a lowest heel point under a scan without its sole sits 5 mm beside the wall's edge)
        over &= ~target.edge[target.tree.query(LYd)[1]]
    d_cover, _, beside_cover = (d_fit, None, beside_fit) if whole is None else offsets(whole, target)
    covered = (d_cover <= near) & (beside_cover <= beside)
    return {"landmark_distance": dist, "in_scan": (dist <= near) & over,
            "residual": float(np.median(d_fit)), "coverage": float(np.mean(covered)),
            "near": near, "spacing": target.spacing}


def fit_warnings(V, X, T, opts, mirrored, margin, diag, names, unit, one_sided, flat,
                 seems_one_sided) -> list[str]:
    """The warnings a Result carries: units, a flat scan, the scale, the side, coverage, the
    stretch, a poor fit, landmarks outside the scan."""
    out = unit_warnings(V, X)
    flat_x, flat_t = flat
    if one_sided:
        out.append(f"the scan is much flatter than the template (thickness {100 * flat_x:.0f}% of its "
                   f"length, template {100 * flat_t:.0f}%): registered as a one-sided scan (only the "
                   "sole?). Landmarks it did not see are extrapolated; expect 5-10 mm errors there")
    elif seems_one_sided:
        out.append(f"the scan is much flatter than the template (thickness {100 * flat_x:.0f}% of its "
                   f"length, template {100 * flat_t:.0f}%): it looks like a partial scan (only the sole?), "
                   "but one_sided is off; expect large errors")
    lo, hi = scale_limits(opts, one_sided)
    if not lo * 1.01 <= T.s <= hi * 0.99:
        out.append(f"after unit normalisation the scan is {T.s:.2f}x the template's length"
                   f"{' (the limit)' if opts.scale_bounds else ''}: is it a foot, and the right "
                   "template? Check the fit before trusting the landmarks")
    if opts.side == "auto" and np.isfinite(margin) and margin < SIDE_MARGIN:
        out.append(f"left/right is uncertain (side score {margin:.2f}); took the "
                   f"{'mirrored' if mirrored else 'same'} side. Set the side if you know it")
    if diag["coverage"] < 0.6:
        out.append(f"the scan covers only {100 * diag['coverage']:.0f}% of the template (a partial "
                   "scan?); landmarks outside it are flagged")
    lo_s, hi_s = float(diag["stretch"].min()), float(diag["stretch"].max())
    if not STRETCH_LIMITS[0] <= lo_s <= hi_s <= STRETCH_LIMITS[1]:
        out.append(f"the fit stretched the template {hi_s if hi_s > STRETCH_LIMITS[1] else lo_s:.1f}x "
                   "along one axis: two feet side by side (touching?), or not a foot? Check the fit "
                   "before trusting the landmarks")
    bent = diag.get("bending", float("nan"))
    if opts.max_bending is not None and bent > opts.max_bending:
        out.append(f"the fit had to bend the template far more than fits of feet do (bending "
                   f"{bent:.2f}, whole feet up to about 0.1): the pose is likely wrong (turned end "
                   "to end or onto its side), or the template does not match this scan. Check the "
                   "fit before trusting the landmarks")
    elif diag.get("pose_score", float("nan")) > MISPOSED:
        # no pose tried fits: on the standard suite's 40 cases cut and capped 8 cm above the sole
        # (below the ankle bones), the seeds' wrong poses that bend too little for the warning above
        out.append(f"the template fits the scan poorly in every pose tried (trimmed distance "
                   f"{100 * diag['pose_score']:.1f}% of its length, whole feet up to 2%): the pose "
                   "may be wrong (a scan cut below the ankle bones?), or template and scan differ in "
                   "shape or extent. "
                   "Check the fit before trusting the landmarks")
    if diag["residual"] > 4.0 * diag["spacing"] + 0.004:
        out.append(f"the fit looks poor: median distance to the scan {diag['residual'] * unit:.3g} "
                   "(scan units), far above the scan's point spacing")
    missing = [n for n, ok in zip(names, diag["in_scan"]) if not ok]
    if missing:
        out.append(f"{len(missing)} landmark(s) lie outside the scanned region: {', '.join(missing)}")
    if opts.max_distortion is not None:
        uneven = [f"{n} ({r:.1f}x)" for n, r in zip(names, diag["distortion"]) if r > opts.max_distortion]
        if uneven:
            out.append(f"the fit distorted the template's surface around {', '.join(uneven)} (drawn "
                       "out that many times more one way than across; fits of whole feet mostly stay "
                       "under 1.9x): "
                       f"{'it' if len(uneven) == 1 else 'each'} may have slid onto a neighbouring "
                       "feature (a toe spread far from the next?). Check it")
    return out


def scale_limits(opts, one_sided) -> tuple:
    """The rigid scale's bounds (length-normalised), or where a free one looks wrong."""
    return (ONE_SIDED_SCALE if one_sided else opts.scale_bounds) or (0.7, 1.45)


def stretch(Y0, Y1):
    """Singular values of the affine map that best takes Y0 to Y1 (least squares): how much
    the whole fit stretched the template along its main axes, rigid motion aside."""
    return np.linalg.svd(best_affine(Y0, Y1), compute_uv=False)


def unit_warnings(V, X) -> list[str]:
    size_t = float(np.linalg.norm(V.max(0) - V.min(0)))
    size_x = float(np.linalg.norm(X.max(0) - X.min(0)))
    ratio = size_x / size_t
    for factor, label in ((1000.0, "metres vs millimetres"), (100.0, "metres vs centimetres"),
                          (10.0, "centimetres vs millimetres")):
        if 0.5 * factor < ratio < 2.0 * factor or 0.5 / factor < ratio < 2.0 / factor:
            return [f"the scan is about {ratio if ratio > 1 else 1 / ratio:.0f}x "
                    f"{'larger' if ratio > 1 else 'smaller'} than the template ({label}?); "
                    "handled, and results are in the scan's units"]
    return []


def surface_distance(P, target: TargetSurface, Xw, FX):
    """Distance of P to the scan Xw (mesh when FX is given, else its tangent planes nearby)."""
    if FX is not None:
        return closest_points_on_mesh(Xw, FX, P, tree=target.tree)[1]
    d, dn, tangential = offsets(P, target)
    # within the local sample spacing the tangent plane is the better surface estimate
    return np.where(tangential < 2.0 * target.spacing, dn, d)


def offsets(P, target: TargetSurface):
    """(distance, offset along the normal, offset beside it) of P from its nearest scan point.

    The last is small over the scanned surface (at most about the point spacing) and
    large past the scan's edge, where the nearest point lies beside P, not below it."""
    d, j = target.tree.query(P)
    dn = np.abs(np.einsum("ij,ij->i", P - target.points[j], target.normals[j]))
    return d, dn, np.sqrt(np.maximum(d * d - dn * dn, 0.0))


def snap(P, target: TargetSurface, Xw, FX):
    if FX is not None:
        return closest_points_on_mesh(Xw, FX, P, tree=target.tree)[0]
    d, j = target.tree.query(P)
    nrm = target.normals[j]
    return P - np.einsum("ij,ij->i", P - Xw[j], nrm)[:, None] * nrm
