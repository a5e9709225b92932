"""Non-rigid ICP on the deformation graph: the outer loop around the solvers.

Each iteration recomputes correspondences for the deformed template and then
lowers E = E_smooth + alpha E_align for them, so the energy reported per
iteration is the one the solver saw. Everything here runs in the normalised
frame (template scaled to unit bounding-box diagonal after the rigid stage).
"""
from __future__ import annotations

import copy
from dataclasses import dataclass, field

import numpy as np

from .correspondences import Matching, TargetSurface, correspondences
from .graph import DeformationGraph
from .nonrigid import NodewiseSolver
from .warm_nearest import MovingData, MovingQueries


@dataclass
class Stage:
    """A run of ICP iterations at one stiffness."""

    alpha: float
    iterations: int
    matching: Matching
    translation_solves: bool = False   # alternate exact global T solves with the sweeps (ours)
    sweeps: int = 1                    # node-wise sweeps per correspondence update
    points: np.ndarray | None = None   # indices of the fitted points this stage uses (None = all);
                                       # alpha is scaled by all / used, so the balance stays the same


@dataclass
class FitTrace:
    energy: list = field(default_factory=list)        # E_total at the end of each stage
    smooth: list = field(default_factory=list)        # its E_smooth
    residual: list = field(default_factory=list)      # mean forward distance at each iteration
    movement: list = field(default_factory=list)      # largest point movement at each iteration
    iterations: int = 0
    stage_iterations: list = field(default_factory=list)
    nu: float | None = None                           # last robust kernel scale
    bending: float = float("nan")                     # the last stage's E_smooth over the sum of
                                                      # squared edge lengths: independent of units
                                                      # and node count (a wrong pose bends more)


def blended_normals(N: np.ndarray, RW: np.ndarray) -> np.ndarray:
    """Normals carried by the graph: (sum_j w_j R_j) n, renormalised (RW from
    ``NodewiseSolver.blended_rotations``)."""
    Nd = np.einsum("nab,nb->na", RW, N)
    L = np.linalg.norm(Nd, axis=1, keepdims=True)
    return np.divide(Nd, L, out=np.zeros_like(Nd), where=L > 0)


def fit_graph(graph: DeformationGraph, V: np.ndarray, N: np.ndarray | None, target: TargetSurface,
              stages: list[Stage], tol: float = 1e-5, progress=None, start=None, passive=None):
    """Fit node rotations and translations so the deformed V matches the target.

    V: template points in the fit (normalised frame); N their unit normals or None.
    tol: a stage ends when no point moved more than tol (unit-diagonal frame) in an iteration.
    start: (R, T, trace) of an earlier call on the same graph, points and target, to go on
    from (the next stages); the result equals one call with both calls' stages. The earlier
    arrays and trace are left as they were. passive: per point of V, True for those that
    pair with nothing either way (core.narrow_gaps), or None.
    Returns (R, T, trace, solver).
    """
    solvers = {}

    def solver_for(points):
        key = None if points is None else id(points)
        if key not in solvers:
            P = V if points is None else V[points]
            solvers[key] = (NodewiseSolver(graph, P, graph.blend(P)),
                            None if N is None else (N if points is None else N[points]),
                            None if passive is None else (passive if points is None else passive[points]),
                            (MovingQueries(target.tree, target.points), MovingData(target.pull_points)))
        return solvers[key]

    K = graph.n_nodes
    if start is None:
        R, T, trace = np.tile(np.eye(3), (K, 1, 1)), np.zeros((K, 3)), FitTrace()
    else:
        R, T, trace = start[0].copy(), start[1].copy(), copy.deepcopy(start[2])
    total = sum(s.iterations for s in stages)
    done = 0
    solver = None
    for stage in stages:
        solver, Ns, Ps, nearest = solver_for(stage.points)
        alpha = stage.alpha * len(V) / len(solver.V)
        Vd = solver.deformed(R, T)
        n_it = 0
        for _ in range(stage.iterations):
            RW = solver.blended_rotations(R)
            Nd = blended_normals(Ns, RW) if Ns is not None else None
            c, rho, d, nu = correspondences(Vd, Nd, target, stage.matching, passive=Ps, nearest=nearest)
            before = Vd.copy()
            if stage.translation_solves:
                Vd = solver.solve_translations(R, T, c, rho, alpha, RW=RW)
            for _ in range(stage.sweeps):
                solver.sweep(R, T, Vd, c, rho, alpha)
            trace.residual.append(float(np.mean(d)))
            trace.nu = nu
            trace.iterations += 1
            n_it += 1
            done += 1
            if progress is not None:
                progress(done / total)
            trace.movement.append(float(np.max(np.abs(Vd - before))))
            if trace.movement[-1] < tol:
                break
        # the energy the solver minimised, for this stage's last correspondences
        e_total, e_smooth, _ = solver.energy(R, T, c, rho, alpha, Vd)
        trace.energy.append(e_total)
        trace.smooth.append(e_smooth)
        trace.stage_iterations.append(n_it)
    if solver is not None:
        trace.bending = trace.smooth[-1] / float(np.sum(solver.e * solver.e))
    return R, T, trace, solver
