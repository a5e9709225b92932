"""A mesh scan's open edge (no sole, a hole): the pairs onto it are dropped, the template
beyond it is left out of the fit (where the scan is open below, the template turned further
down than its rim), and a sole's long rim pulls the template's lowest seen part down to it
(docs/method-notes.md, "Scans with an open edge"). Bare points have no edge, but a cloud open
below is told by its normals, and loses the template turned further down than its lowest one;
a cloud cut square off at the toes or the heel ends in a wall whose last ring stands for an
edge (core.cloud_ends); and the template over a hole in a cloud is told by its pairs
(core.cloud_border).
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .cloud_border import over_holes
from .cloud_ends import cut_ends
from .correspondences import TargetSurface
from .geometry import (median_spacing, open_edge_extents, open_edge_vertices, oriented_normals, pca_frame,
                       vertex_normals)
from .rigid import weighted_similarity

RIM_BAND = 0.04        # a cut scan's open edge within this of the template the cut left out
                       # (template lengths, ~1 cm) is the cut's rim, not a part the scanner missed
MAX_EDGE_SHARE = 0.5   # more of the scan on an edge is a triangle soup: no edge is known
RIM_EXTENT = 0.5       # an open edge this wide (template lengths, ~13 cm) is a sole's rim (1.1-1.2),
                       # not a hole's (3 cm radius at the heel: 0.31; 6 mm: 0.12-0.16)
VISIBLE_QUANTILE = 10  # a scan open below: the scanner's lowest view is this percentile of the
                       # rim's faces' tilt (their normals' up part; 17 and 0 degrees below level
                       # taken away: -0.26..-0.34, -0.03..-0.09), and the template turned further
FLOOR_AGREE = 0.4      # down is what it lacks, where this share of the template beyond the edge
                       # is turned so (a sole gone: 0.49-0.76; a side or the toes: 0.01-0.26)
CLOUD_LOWEST = 2       # bare points: the scanner's lowest view is this percentile of the points'
                       # normals' up part (17 and 0 degrees below level gone: -0.18..-0.30,
CLOUD_UNSEEN = 0.15    # -0.11..+0.02; whole feet -0.9 and lower), used where the template turned
                       # further down is this share of it or more (sole-less: 0.28-0.42)
CLOUD_POINTS = 1500    # ... judged on about this many of the points,
CLOUD_GAP = 4.0        # where the template's sole lies this many spacings from the scan
MIN_SEEN = 0.2         # the template beyond an open edge is left out of the fit only while this
                       # much of it stays (sole-less scans keep 60-75 %)


def mark_open_edge(s, Vw, Xw, target: TargetSurface, fitted, Fw=None, up=None):
    """Set target.edge (the pairs onto it are dropped in every ICP iteration) and return the
    template vertices the data terms see: fitted (None: all) less those beyond the edge, or,
    where the scan's open edge includes a sole's long rim and the template's faces Fw and up
    (Options.template_up, in the working frame) are known, less those turned further down
    than the rim (visible_past_rim).
    s: the pose and the scan as then fitted (api._ScanPose: X, FX, X_all, FX_all, cut)."""
    target.edge = scan_edge(s.X, s.FX, s.X_all, s.FX_all)
    if target.edge is not None and s.cut is not None:
        target.edge = _without_cut_rim(target.edge, Xw, Vw, s.cut.template_kept)
    if target.edge is None:
        if s.FX is not None or s.FX_all is not None:
            return fitted
        seen = None
        if target.border is not None:
            # bare points: no edge to know, but a cloud cut square off at the toes or the heel
            # ends in a wall whose last ring stands for one (core.cloud_ends)
            ends = cut_ends(target.points, target.normals, target.border.neighbours, target.spacing,
                            pca_frame(Vw)[1][:, 0])
            if ends is not None:
                target.edge = ends[0]
                seen = ~target.edge[target.tree.query(Vw)[1]]
            # and the template over a hole shows by its pairs
            holes = over_holes(Vw, target)
            if holes.any():
                seen = ~holes if seen is None else seen & ~holes
        if Fw is not None and up is not None:
            # and a cloud open below still lacks what faces down
            vis = visible_past_lowest_normal(Vw, Fw, target, up)
            if vis is not None:
                seen = vis if seen is None else seen & vis
        return fitted if seen is None else _within(seen, fitted)
    rim_mesh = None                      # (points, faces, rim) of the mesh the rim is read on
    if s.FX is not None:
        # only a long edge pulls (a sole's rim: a hole's rim pulling as hard cost 0.1-0.3 mm)
        target.rim = target.edge & (open_edge_extents(Xw, s.FX) > RIM_EXTENT)
        target.rim = target.rim if target.rim.any() else None
        rim_mesh = None if target.rim is None else (Xw, s.FX, target.rim)
    elif s.FX_all is not None and s.X_all is not s.X and Fw is not None and up is not None:
        # a dense mesh thinned to points (max_scan_points): its rim is the whole mesh's, brought
        # into the working frame by the similarity that took the subset there (the extents are
        # 0 off the open edge, so they alone tell the long rim)
        Xa = weighted_similarity(s.X, Xw).apply(s.X_all)
        rim = open_edge_extents(Xa, s.FX_all) > RIM_EXTENT
        if s.cut is not None and rim.any():
            rim = _without_cut_rim(rim, Xa, Vw, s.cut.template_kept)
        rim_mesh = (Xa, s.FX_all, rim) if rim is not None and rim.any() else None
    # the template beyond the scan's open edge (closest scan point on it) is left out of the
    # affine and the graph's data terms from the start: the scanner never saw it
    seen = ~target.edge[target.tree.query(Vw)[1]]
    if rim_mesh is not None and Fw is not None and up is not None and not seen.all():
        vis = visible_past_rim(Vw, Fw, *rim_mesh, up)
        # where the part beyond the edge is the part turned down past the rim (a scan open
        # below, as a floor leaves it: 49-76 % of it), the normals say better what the scan
        # lacks; a side or the toes gone share 1-26 % with it, and keep the edge's answer
        if vis is not None and (~vis[~seen]).mean() >= FLOOR_AGREE:
            seen = vis
    return _within(seen, fitted)


def _within(seen, fitted):
    """The template vertices seen and fitted (None: all), or fitted alone where less than
    MIN_SEEN of the template would stay (a patch of a foot: the pairs' skip only)."""
    if fitted is not None:
        seen = seen & fitted
    return seen if seen.mean() >= MIN_SEEN else fitted


def _without_cut_rim(edge, Xw, Vw, kept):
    """The open edge less a cut's own rim, or None when nothing is left. The template above the
    cut is left out already, and the pairs onto the rim hold the kept template's top to it
    (without this, 8 cm cuts scored 0.03-0.09 mm worse). The cut's rim: the edge whose nearest
    template vertex is one the cut left out (not kept), or within RIM_BAND of one."""
    near_cut = ~kept
    near_cut[kept] = cKDTree(Vw[~kept]).query(Vw[kept])[0] < RIM_BAND
    on = np.flatnonzero(edge)
    edge = edge.copy()
    edge[on[near_cut[cKDTree(Vw).query(Xw[on])[1]]]] = False
    return edge if edge.any() else None


def scan_edge(X, FX, X_all, FX_all):
    """Per point of the scan X: on its mesh's open edge, or None (a point cloud, a closed mesh).
    X may be a uniform subset of the mesh X_all (a dense scan, thinned): its points within one
    spacing of the whole mesh's edge then stand for it, as a subset keeps few edge vertices."""
    if FX is not None:
        edge = open_edge_vertices(len(X), FX)
    elif FX_all is not None and X_all is not X:
        E = X_all[open_edge_vertices(len(X_all), FX_all)]
        if not len(E):
            return None
        tree = cKDTree(X)
        spacing = median_spacing(tree, X[::max(1, len(X) // 5000)])
        edge = np.zeros(len(X), bool)
        edge[np.unique(np.concatenate(tree.query_ball_point(E, spacing)).astype(np.int64))] = True
    else:
        return None
    # a triangle soup (an STL whose triangles share no vertices) has every vertex on an edge:
    # no edge is known then (a scan without its sole has 12-16 % of its vertices on it)
    return edge if edge.any() and edge.mean() <= MAX_EDGE_SHARE else None


def visible_past_rim(Vw, Fw, Xw, FX, rim, up):
    """Which template vertices face no further down than the scan's rim does, or None where
    the rim has no faces to tell.

    A foot standing on a floor, scanned from above and around, shows nothing turned further
    down than the scanner's lowest view, and its mesh ends there in a long rim round the sole.
    Which of the template's points the scan lacks is then a matter of their normals, not of
    where the rough rigid pose puts them: by closest points onto the edge the template sat
    12-16 mm too high there and its unseen heel slid up the walls (heel and lower heel 14 and
    17 mm off with nothing facing down seen). The scanner's limit is read off the scan: the
    VISIBLE_QUANTILE percentile of the rim's faces' normals along up (17 and 0 degrees below
    level taken away: -0.26..-0.34 and -0.03..-0.09). up: the template's up in the working
    frame, where template (Vw, outward faces Fw) and scan (Xw, FX) lie over each other."""
    up = np.asarray(up, float) / np.linalg.norm(up)
    touching = rim[FX].any(axis=1)
    fn = np.cross(Xw[FX[touching, 1]] - Xw[FX[touching, 0]], Xw[FX[touching, 2]] - Xw[FX[touching, 0]])
    length = np.linalg.norm(fn, axis=1)
    if not (length > 0).any():
        return None
    tilt = (fn[length > 0] @ up) / length[length > 0]
    return vertex_normals(Vw, Fw) @ up > float(np.percentile(tilt, VISIBLE_QUANTILE))


def visible_past_lowest_normal(Vw, Fw, target: TargetSurface, up):
    """visible_past_rim for bare points (target: the scan in the working frame): the scanner's
    limit is the CLOUD_LOWEST percentile of the points' normals along up, their sides made
    consistent first (geometry.oriented_normals: outward from the centroid, or the nearest
    template normal at the rough rigid pose, turned 8-16 % of a sole-less cloud's normals down,
    the toes' tops among them). None unless the template's sole (normals 45+ degrees down) lies
    CLOUD_GAP spacings or more from the scan (median; whole feet 1.6-2.9, without their soles
    5.2-9.6: the spanning tree's 10-20 ms are spent only then) and the template turned further
    down than the limit is CLOUD_UNSEEN of it."""
    up = np.asarray(up, float) / np.linalg.norm(up)
    NT = vertex_normals(Vw, Fw)
    sole = NT @ up < -0.7
    if not sole.any() or np.median(target.tree.query(Vw[sole])[0]) < CLOUD_GAP * target.spacing:
        return None
    # a stride subset tells the limit as well, at a fraction of the spanning tree's cost
    every = max(1, len(target.points) // CLOUD_POINTS)
    N = oriented_normals(target.points[::every], target.normals[::every])
    limit = float(np.percentile(N @ up, CLOUD_LOWEST))
    vis = NT @ up > limit
    return vis if (~vis).mean() >= CLOUD_UNSEEN else None
