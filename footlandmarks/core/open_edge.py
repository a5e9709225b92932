"""A mesh scan's open edge (no sole, a hole): the pairs onto it are dropped, the template
beyond it is left out of the fit, and a sole's long rim pulls the template's lowest seen part
down to it (docs/method-notes.md, "Scans with an open edge").
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .correspondences import TargetSurface
from .geometry import median_spacing, open_edge_extents, open_edge_vertices

RIM_BAND = 0.04        # a cut scan's open edge within this of the template the cut left out
                       # (template lengths, ~1 cm) is the cut's rim, not a part the scanner missed
MAX_EDGE_SHARE = 0.5   # more of the scan on an edge is a triangle soup: no edge is known
RIM_EXTENT = 0.5       # an open edge this wide (template lengths, ~13 cm) is a sole's rim (1.1-1.2),
                       # not a hole's (3 cm radius at the heel: 0.31; 6 mm: 0.12-0.16)
MIN_SEEN = 0.2         # the template beyond an open edge is left out of the fit only while this
                       # much of it stays (sole-less scans keep 60-75 %)


def mark_open_edge(s, Vw, Xw, target: TargetSurface, fitted):
    """Set target.edge (the pairs onto it are dropped in every ICP iteration) and return the
    template vertices the data terms see: fitted (None: all) less those beyond the edge.
    s: the pose and the scan as then fitted (api._ScanPose: X, FX, X_all, FX_all, cut)."""
    target.edge = scan_edge(s.X, s.FX, s.X_all, s.FX_all)
    if target.edge is not None and s.cut is not None:
        # a cut's own rim stays: the template above the cut is left out already, and the
        # pairs onto the rim hold the kept template's top to it (without this, 8 cm cuts
        # scored 0.03-0.09 mm worse). The rim: the edge whose nearest template vertex is
        # left out or within RIM_BAND of one that is.
        kept = s.cut.template_kept
        near_cut = ~kept
        near_cut[kept] = cKDTree(Vw[~kept]).query(Vw[kept])[0] < RIM_BAND
        on = np.flatnonzero(target.edge)
        target.edge[on[near_cut[cKDTree(Vw).query(Xw[on])[1]]]] = False
        target.edge = target.edge if target.edge.any() else None
    if target.edge is None:
        return fitted
    if s.FX is not None:
        # only a long edge pulls (a sole's rim: a hole's rim pulling as hard cost 0.1-0.3 mm)
        target.rim = target.edge & (open_edge_extents(Xw, s.FX) > RIM_EXTENT)
        target.rim = target.rim if target.rim.any() else None
    # the template beyond the scan's open edge (closest scan point on it) is left out of the
    # affine and the graph's data terms from the start: the scanner never saw it
    seen = ~target.edge[target.tree.query(Vw)[1]]
    if fitted is not None:
        seen &= fitted
    return seen if seen.mean() >= MIN_SEEN else fitted   # a patch of a foot: the pairs' skip only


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
