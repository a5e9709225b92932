"""Which scan points the affine CPD sees: drawn where the template's vertices are dense.

The affine CPD fits the template's global shape to the scan from a few hundred points of each
(Options.cpd_points). The template's are spread evenly over it (geometry.even_subsample); the
scan's used to be a uniform random draw. On footbench's clouds (points drawn evenly over the
skin) that lost to the same feet given as decimated meshes' vertices, which crowd where the
foot curves (toes, heel, the edges of the sole): 68 generated feet, 5000 points each, 3.14 /
3.00 mm (mean / median) as clouds against 2.89 / 2.52 as vertices. Drawing the CPD's scan points
with probability (the template's vertex density there / the scan's own density)^POWER instead
takes the clouds to 2.91 / 2.73 (seed 1: 3.29 / 3.15 -> 2.97 / 2.77): the EM weighs the curved,
distinctive parts more, and the even template subset still covers the whole foot (a template
subset drawn with its own density instead: 3.44 / 3.29, worse). The template's density is its
meshing's: the FIND template decimated to 5k crowds where it curves like any decimated scan.

Both densities are neighbour counts within RADIUS (1 cm of a 26 cm foot) in the working frame,
after the rigid stage: the scan point's own among the scan, its nearest template vertex's among
the template. Their ratio cancels what the count owes to the shape (a thin toe has less skin
in the ball than the sole), leaving the template's vertices per area over the scan's points per
area, so a cloud denser in places is evened as a side effect. Strays (few neighbours: outliers,
specks) keep the median weight, so a sparse speck of noise is not made the fit's centre. The
weights are not capped: cut at their 99 % quantile they scored 2.99 / 2.83 on those clouds (the
top percent are the toes' tips and the heel's curve, where the fit is decided).

docs/method-notes.md, "The affine CPD's scan points".
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .geometry import subsample
from .scan_density import neighbour_counts, on_skin

RADIUS = 0.04           # neighbourhood radius, working frame (unit: the template's length)
POWER = 2.0             # weight = (template density / scan density) ** POWER (1: 2.97 / 2.88 mm)
SAMPLE = 8000           # larger scans and templates are judged on a uniform subset of this many


def template_density_weights(X: np.ndarray, V: np.ndarray, rng: np.random.Generator,
                             radius: float = RADIUS, power: float = POWER):
    """(indices into X, their weights): the scan points judged (all of X, or a uniform subset
    of SAMPLE of a larger scan) and how strongly each should count in a CPD, relative (mean 1).
    X: scan points, V: template vertices, both in the same frame after the rigid stage."""
    ix = np.arange(len(X)) if len(X) <= SAMPLE else subsample(len(X), SAMPLE, rng)
    iv = np.arange(len(V)) if len(V) <= SAMPLE else subsample(len(V), SAMPLE, rng)
    Xs, Vs = X[ix], V[iv]
    tree_v = cKDTree(Vs)
    # the template's count is needed only at the scan points' nearest vertices
    used, at = np.unique(tree_v.query(Xs)[1], return_inverse=True)
    c_v = neighbour_counts(Vs[used], radius, tree_v)[at]
    c_x = neighbour_counts(Xs, radius)
    w = (c_v / c_x) ** power
    stray = ~on_skin(c_x)
    if stray.all():
        return ix, np.ones(len(ix))
    w[stray] = float(np.median(w[~stray]))
    return ix, w / w.mean()


def weighted_draw(weights: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """n distinct indices into weights, drawn with probability proportional to them (all,
    sorted, when there are no more than n)."""
    if n >= len(weights):
        return np.arange(len(weights))
    return np.sort(rng.choice(len(weights), n, replace=False, p=weights / weights.sum()))
