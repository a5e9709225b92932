"""The deformation graph's stage: build the graph on the aligned template, pick the points
its data terms see, fit it stiff to soft (core.registration) and move template and landmarks.

A fit can be run in parts (``fit_problem``'s first / last / start): the sole's pose pick
fits each pose's stiff stages, drops the poses that bend most and goes on with the best.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from .cloud_border import beyond_after_fit
from .correspondences import Matching, TargetSurface
from .geometry import even_subsample, point_cloud_normals, spatial_order, vertex_normals
from .graph import build_graph, deform
from .narrow_gaps import narrow_gaps, template_length
from .open_edge import MIN_SEEN
from .options import Options
from .registration import Stage, fit_graph

SIDE_TRUST = 0.85                     # a point-cloud normal takes the template's side only where
                                      # the two lines agree this well (TargetSurface.orient_like)


@dataclass
class GraphProblem:
    """A graph fit set up on the aligned template: the graph, the template vertices in the
    data terms (Z-ordered), their normals, and the coarse subset (indices into fit_idx) the
    stiff stages fit; fitting its stages in two calls gives what one call gives."""

    graph: object
    fit_idx: np.ndarray
    N: np.ndarray
    coarse: np.ndarray | None
    passive: np.ndarray | None = None   # per fit point: in the template's narrow gaps, moved
                                        # with the rest but pairing with nothing either way


def graph_problem(Y, Fw, target: TargetSurface, opts: Options, rng, report, timings, one_sided=False,
                  fitted=None) -> GraphProblem:
    """Build the deformation graph on the (aligned) template Y and pick the points it is fitted
    with; orients a point-cloud target's normals. fitted: which template vertices the data
    terms see (None: all); the graph covers and moves every one."""
    t = time.perf_counter()
    report(0.15, "deformation graph")
    # nodes come from at most 10k evenly spread vertices: the same cover, less work at 44k
    pool = even_subsample(Y, 10000, rng) if len(Y) > 12000 else np.arange(len(Y))
    graph = build_graph(Y[pool], opts.n_nodes, opts.k, opts.graph_neighbors, opts.node_sampling,
                        rng, weighting=opts.weighting)
    graph.node_vertex = pool[graph.node_vertex]
    p = with_fitted(graph, Y, Fw, target, opts, rng, one_sided, fitted)
    timings["graph"] = time.perf_counter() - t
    return p


def with_fitted(graph, Y, Fw, target: TargetSurface, opts: Options, rng, one_sided=False, fitted=None,
                coarse_points=True) -> GraphProblem:
    """The problem of fitting graph with the template vertices in fitted (None: all; at most
    max_fit_points of them, evenly spread), and their coarse subset unless coarse_points is
    False (for stages after the coarse ones); orients a point-cloud target's normals."""
    fit_idx = np.arange(len(Y)) if fitted is None else np.flatnonzero(fitted)
    passive = None
    if opts.max_fit_points is not None and len(fit_idx) > opts.max_fit_points:
        fit_idx = fit_idx[even_subsample(Y[fit_idx], opts.max_fit_points, rng)]
    if Fw is not None:
        N = vertex_normals(Y, Fw)
        if opts.gap_radius and not one_sided:
            # the toe gaps a scanner bridges (core.narrow_gaps) follow the toes; a sole's poses
            # are ranked on every point (any change there flips the soles whose side is a near tie)
            passive = narrow_gaps(Y, N, opts.gap_radius * template_length(Y), at=fit_idx)
        if opts.robust:
            # a one-sided scan needs every side (sole against top); a whole one only the sure ones
            target.orient_like(Y, N, trust=0.0 if one_sided else SIDE_TRUST)
    else:
        N = point_cloud_normals(Y)
        target.oriented = False          # unsigned template normals: the facing test ignores sign
    coarse = None
    if coarse_points and opts.coarse_stages and len(fit_idx) > opts.coarse_points:
        coarse = even_subsample(Y[fit_idx], opts.coarse_points, rng)
    # the same fit points, put in Z-order: their k-d queries (every ICP iteration) run faster
    order = spatial_order(Y[fit_idx])
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    fit_idx = fit_idx[order]
    if coarse is not None:
        coarse = np.sort(rank[coarse])
    if passive is not None:
        passive = passive[order] if passive.any() else None
    return GraphProblem(graph, fit_idx, N[fit_idx], coarse, passive)


def fit_problem(p: GraphProblem, Y, target, opts: Options, report, first=0, last=None, start=None):
    """Fit stages first..last (exclusive; None = to the end) of the schedule; start: the
    (R, T, trace) the stages before first left. Returns (R, T, trace)."""
    stages = schedule(opts, p.coarse)[first:last]
    if not stages and start is not None:
        return start
    R, T, tr, _ = fit_graph(p.graph, Y[p.fit_idx], p.N, target, stages, tol=opts.tol,
                            progress=lambda f: report(0.2 + 0.75 * f, "non-rigid fit"), start=start,
                            passive=p.passive)
    return R, T, tr


def moved(p: GraphProblem, Y, LY, R, T, blend_y=None):
    """The template and its landmarks moved by the fitted graph, and the moved fitted points.
    blend_y: p.graph.blend(Y), if at hand."""
    Yd = deform(Y, p.graph.blend(Y) if blend_y is None else blend_y, p.graph.nodes, R, T)
    return Yd, deform(LY, p.graph.blend(LY), p.graph.nodes, R, T), Yd[p.fit_idx]


def graph_stage(Y, LY, Fw, target: TargetSurface, opts: Options, rng, report, timings, one_sided=False,
                fitted=None):
    """Build the deformation graph on the (aligned) template and fit it; returns the moved
    template, moved landmarks, the fitted points and the fit trace."""
    p = graph_problem(Y, Fw, target, opts, rng, report, timings, one_sided, fitted)
    n_stiff = opts.coarse_stages
    if target.border is None or one_sided or not 0 < n_stiff < len(opts.stiffness_schedule):
        R, T, tr = fit_problem(p, Y, target, opts, report)
        return (*moved(p, Y, LY, R, T), tr)
    # a bare cloud: after the stiff stages the fit is close enough to tell the template beyond
    # the cloud's border by its pairs alone (core.cloud_border), and the softer stages leave it
    # out, as a mesh's beyond its open edge is from the start (a hole at the toes: 5.67 -> 5.24 mm)
    share = n_stiff / len(opts.stiffness_schedule)

    def part(lo, hi):                   # fit_problem reports 0.2..0.95 for whatever it fits
        return lambda f, st: report(0.2 + 0.75 * (lo + (hi - lo) * (f - 0.2) / 0.75), st)

    start = fit_problem(p, Y, target, opts, part(0.0, share), last=n_stiff)
    blend_y = p.graph.blend(Y)
    out = beyond_after_fit(deform(Y, blend_y, p.graph.nodes, *start[:2]), target)
    softer = p
    if out is not None:
        # the same fit points less those (drawn anew, the subset alone moved clean clouds by
        # up to 0.3 mm either way)
        keep = ~out[p.fit_idx]
        if keep.sum() >= MIN_SEEN * len(Y):
            softer = GraphProblem(p.graph, p.fit_idx[keep], p.N[keep], None,
                                  None if p.passive is None else p.passive[keep])
    R, T, tr = fit_problem(softer, Y, target, opts, part(share, 1.0), first=n_stiff, start=start)
    # the points the diagnostics describe (coverage, residual) stay those the fit began with:
    # a scan missing its toes must still say it covers less of the template
    return (*moved(p, Y, LY, R, T, blend_y), tr)


def schedule(opts: Options, coarse=None) -> list[Stage]:
    """The stiffness schedule as stages; the first coarse_stages run on the coarse points."""
    m = Matching(tangential=opts.tangential, reverse=opts.reverse, robust=opts.robust)
    hybrid = opts.solver == "hybrid"
    out = []
    for i, f in enumerate(opts.stiffness_schedule):
        on_coarse = i < opts.coarse_stages
        out.append(Stage(opts.alpha * f, opts.coarse_iterations if on_coarse else opts.iterations, m,
                         translation_solves=hybrid, points=coarse if on_coarse else None))
    return out
