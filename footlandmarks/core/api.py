"""The one call a script needs: ``predict_landmarks``.

    from footlandmarks.core import predict_landmarks
    result = predict_landmarks(V, {"heel": [x, y, z], ...}, scan_points)
    result.landmarks["heel"]        # in the scan's coordinates and units

Pipeline (normalised frames throughout, answers in the target's frame):
multi-start rigid CPD with scale -> (ours) affine CPD -> deformation graph
fitted by non-rigid ICP with a stiff-to-soft schedule -> landmarks moved by
the graph. ``method="icp"`` and ``method="cpd"`` run the paper's baselines
through the same inputs and the same result type.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from . import validate
from .baselines import cpd_nonrigid
from .correspondences import Matching, TargetSurface
from .errors import InputError
from .geometry import (Similarity, closest_points_on_mesh, even_subsample,
                       normalizing_similarity, point_cloud_normals, subsample, vertex_normals)
from .graph import build_graph, deform
from .options import Options
from .registration import Stage, fit_graph
from .rigid import cpd_affine, icp_affine_symmetric, icp_scaled, multi_start_cpd, pca_starts, symmetric_fit_score

METHODS = ("graph", "icp", "cpd")


@dataclass
class Result:
    """Predicted landmarks and what the fit did, in the target's coordinates and units."""

    names: list
    landmark_array: np.ndarray           # (m, 3), row i is names[i]
    deformed_vertices: np.ndarray        # the whole template, fitted onto the target
    transform: Similarity                # rigid stage: template -> target (scale, rotation, translation)
    affine: np.ndarray | None            # 4x4 of the affine stage in the target frame (ours), or None
    landmark_distance: dict              # name -> distance to the target surface
    fit_residual: float                  # mean distance from the fitted template points to the target
    iterations: int
    energy: float                        # final E_total (normalised frame) for the last correspondences
    energy_trace: list                   # E_total at the end of each stiffness stage
    seconds: float
    stage_seconds: dict
    method: str
    options: Options
    warnings: list = field(default_factory=list)

    @property
    def landmarks(self) -> dict:
        return {n: self.landmark_array[i].copy() for i, n in enumerate(self.names)}

    @property
    def scale(self) -> float:
        return float(self.transform.s)

    def summary(self) -> dict:
        """Plain numbers for CSV/JSON writers."""
        return {"method": self.method, "iterations": self.iterations, "energy": self.energy,
                "fit_residual": self.fit_residual, "scale": self.scale, "seconds": self.seconds,
                "warnings": list(self.warnings)}


def predict_landmarks(template_vertices, template_landmarks, target_points, *,
                      template_faces=None, target_faces=None, options: Options | None = None,
                      method: str = "graph", progress=None, **overrides) -> Result:
    """Register the template onto the target and return the landmarks it carries there.

    template_vertices: (n, 3) template points (mesh vertices).
    template_landmarks: {name: [x, y, z]} (or (names, (m, 3) array)) in the template's frame;
        they need not be template vertices.
    target_points: (N, 3) scan points or mesh vertices; target_faces optional.
    options: an Options (Options.paper() for the published settings); keyword
        overrides such as n_nodes=300 are applied on top.
    method: "graph" (the method), "icp" or "cpd" (the paper's baselines).
    progress: optional callable(fraction in [0, 1], stage name).

    Raises a FootLandmarksError (a ValueError) with a readable message for bad input.
    Never modifies the arrays passed in.
    """
    t_start = time.perf_counter()
    opts = (options or Options()).replace(**overrides) if overrides else (options or Options())
    opts.validate()
    if method not in METHODS:
        raise InputError(f"unknown method {method!r}; use one of {', '.join(METHODS)}")
    V = validate.points(template_vertices, "template")
    X = validate.points(target_points, "target")
    F = validate.faces(template_faces, len(V), "template")
    FX = validate.faces(target_faces, len(X), "target")
    names, L = validate.landmarks(template_landmarks)
    validate.landmarks_near(V, names, L)
    report = progress or (lambda f, s: None)
    rng = np.random.default_rng(opts.seed)
    timings = {}

    # normalised frames: each set centred and scaled to unit bounding-box diagonal
    nt = normalizing_similarity(V)
    nx = normalizing_similarity(X)
    Vn, Ln, Xn = nt.apply(V), nt.apply(L), nx.apply(X)
    back = nx.inverse()

    t = time.perf_counter()
    report(0.0, "rigid alignment")
    if method == "icp":
        T, fit_score = _icp_baseline(Xn, Vn, rng)
    else:
        rig = multi_start_cpd(Xn, Vn, rng, w=opts.cpd_w, n_roll=opts.n_roll, n_fine=opts.cpd_points)
        # CPD on subsets, with an outlier weight, leaves a small bias (scale shrinks a little);
        # a trimmed ICP on the dense sets polishes it (exact for a scan equal to the template)
        polish = even_subsample(Vn, 4000, rng)
        T, _, _ = icp_scaled(Xn, Vn[polish], rig.transform, max_iter=30, trim=0.9)
        fit_score = rig.score
    timings["rigid"] = time.perf_counter() - t
    Y, LY = T.apply(Vn), T.apply(Ln)
    rigid_world = back.compose(T).compose(nt)
    warnings = _scale_warnings(V, X, rigid_world)

    affine_world = None
    energy, trace, iterations = float("nan"), [], 0
    target = None
    if method == "graph":
        if opts.affine:
            t = time.perf_counter()
            report(0.1, "affine alignment")
            si, sx = even_subsample(Y, opts.cpd_points, rng), subsample(len(Xn), opts.cpd_points, rng)
            aff, _, _ = cpd_affine(Xn[sx], Y[si], w=opts.cpd_w, max_iter=30,
                                   sigma2=max(rig.cpd.sigma2 * 4.0, 1e-6))
            aff = icp_affine_symmetric(Xn, Y[even_subsample(Y, 4000, rng)], aff)
            Y, LY = aff.apply(Y), aff.apply(LY)
            A4 = np.eye(4)
            A4[:3, :3], A4[:3, 3] = aff.A, aff.t
            affine_world = back.matrix() @ A4 @ np.linalg.inv(back.matrix())
            timings["affine"] = time.perf_counter() - t
        t = time.perf_counter()
        report(0.15, "deformation graph")
        # nodes are sampled from at most 10k evenly spread vertices: the same cover, 4x less
        # farthest-point work on a 44k template
        pool = even_subsample(Y, 10000, rng) if len(Y) > 12000 else np.arange(len(Y))
        graph = build_graph(Y[pool], opts.n_nodes, opts.k, opts.graph_neighbors, opts.node_sampling,
                            rng, weighting=opts.weighting)
        graph.node_vertex = pool[graph.node_vertex]
        fit_idx = np.arange(len(Y))
        if opts.max_fit_points is not None and len(Y) > opts.max_fit_points:
            fit_idx = even_subsample(Y, opts.max_fit_points, rng)
        N = vertex_normals(Y, F) if F is not None else point_cloud_normals(Y)
        target = TargetSurface.build(Xn, FX)
        timings["graph"] = time.perf_counter() - t
        t = time.perf_counter()
        stages = _stages(opts)
        R, Tn, tr, solver = fit_graph(graph, Y[fit_idx], N[fit_idx], target, stages,
                                      tol=opts.tol,
                                      progress=lambda f: report(0.2 + 0.75 * f, "non-rigid fit"))
        timings["nonrigid"] = time.perf_counter() - t
        Yd = deform(Y, graph.blend(Y), graph.nodes, R, Tn)
        LYd = deform(LY, graph.blend(LY), graph.nodes, R, Tn)
        energy, trace, iterations = tr.energy[-1], tr.energy, tr.iterations
        fit_pts = Yd[fit_idx]
    elif method == "cpd":
        t = time.perf_counter()
        report(0.2, "non-rigid CPD")
        si, sx = subsample(len(Y), 800, rng), subsample(len(Xn), 1200, rng)
        displace, iterations = cpd_nonrigid(Xn[sx], Y[si], w=opts.cpd_w, max_iter=80)
        Yd, LYd = displace(Y), displace(LY)
        timings["nonrigid"] = time.perf_counter() - t
        fit_pts = Yd
    else:
        Yd, LYd = Y, LY
        fit_pts = Yd

    t = time.perf_counter()
    report(0.95, "landmarks")
    if target is None:
        target = TargetSurface.build(Xn, FX)
    if opts.snap_landmarks:
        LYd = _snap(LYd, target, Xn, FX)
    dist_n = _surface_distance(LYd, target, Xn, FX)
    resid = float(np.mean(target.tree.query(fit_pts)[0]))
    timings["output"] = time.perf_counter() - t
    report(1.0, "done")
    return Result(
        names=names, landmark_array=back.apply(LYd), deformed_vertices=back.apply(Yd),
        transform=rigid_world, affine=affine_world,
        landmark_distance={n: float(d / nx.s) for n, d in zip(names, dist_n)},
        fit_residual=resid / nx.s, iterations=int(iterations), energy=float(energy),
        energy_trace=[float(e) for e in trace], seconds=time.perf_counter() - t_start,
        stage_seconds=timings, method=method, options=opts, warnings=warnings)


def _stages(opts: Options) -> list[Stage]:
    m = Matching(tangential=opts.tangential, reverse=opts.reverse)
    hybrid = opts.solver == "hybrid"
    return [Stage(opts.alpha * f, opts.iterations, m, translation_solves=hybrid)
            for f in opts.stiffness_schedule]


def _icp_baseline(Xn, Vn, rng):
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


def _scale_warnings(V, X, T) -> list[str]:
    out = []
    size_t = float(np.linalg.norm(V.max(0) - V.min(0)))
    size_x = float(np.linalg.norm(X.max(0) - X.min(0)))
    ratio = size_x / size_t
    for factor, label in ((1000.0, "metres vs millimetres"), (100.0, "metres vs centimetres"),
                          (10.0, "centimetres vs millimetres")):
        if 0.5 * factor < ratio < 2.0 * factor or 0.5 / factor < ratio < 2.0 / factor:
            out.append(f"the scan is about {ratio if ratio > 1 else 1 / ratio:.0f}x "
                       f"{'larger' if ratio > 1 else 'smaller'} than the template "
                       f"({label}?); results are in the scan's units")
            break
    return out


def _surface_distance(P, target: TargetSurface, Xn, FX):
    if FX is not None:
        return closest_points_on_mesh(Xn, FX, P, tree=target.tree)[1]
    d, j = target.tree.query(P)
    r = P - Xn[j]
    dn = np.abs(np.einsum("ij,ij->i", r, target.normals[j]))
    tangential = np.sqrt(np.maximum(d * d - dn * dn, 0.0))
    # within the local sample spacing the tangent plane is the better surface estimate
    return np.where(tangential < 2.0 * target.spacing, dn, d)


def _snap(P, target: TargetSurface, Xn, FX):
    if FX is not None:
        return closest_points_on_mesh(Xn, FX, P, tree=target.tree)[0]
    d, j = target.tree.query(P)
    nrm = target.normals[j]
    return P - np.einsum("ij,ij->i", P - Xn[j], nrm)[:, None] * nrm
