"""Bare clouds whose point density varies over the foot: an evener subset of them for the pose
stages, and a weight per point for the graph's scan -> template pairs.

A scanner's density follows how it saw the foot: passes overlapping on one part, a phone held
closer to the toes, photogrammetry dense where the skin has texture. The rigid and affine
stages see the scan through small random subsets (their CPDs) and through the scan -> template
half of their ICP polishes and side scores: each scan point one vote, so a part sampled ten
times more densely pulls ten times harder and the pose goes to it; the graph's reverse pairs
likewise (each scan point pulls its closest template point). Ten standard meshes drawn as 8000
bare points with six patches up to 16x denser than the rest: 4.40 mm mean against 2.82 drawn
evenly; one side 20x the other: 10.86, three failures (tools/scan_defects.py density). The
template -> scan pairs need nothing: each template point finds its nearest scan point however
many there are.

How dense the scan is around each point: its neighbours within RADIUS (1.6 cm of a 26 cm
foot: a patch of skin, so the sampling's own randomness averages out). A point on the skin has
many; a stray point off it few (a sheet's count grows with the radius squared, a scatter's
cubed), so points with under MIN_NEIGHBOURS, or under 1/ISOLATED of the median count, are strays
and keep their share as it is (evened out like skin they would get the weight of a patch of
foot each). Skin points are kept with probability min(1, c_low / c), c_low the count below
which LOW of the skin's *area* lies (each point stands for 1 / c of it), so every region ends
about as dense as the sparsest fifth of the foot; the same number is the point's weight in
the reverse pairs. The scan counts as uneven when the area's HIGH quantile of the count is
UNEVEN times its LOW one or more: evenly drawn clouds read 1.2-1.6, the patches 4-9, the 20x
side 16-21, a gradient along the foot (the heel 5x the toes) 1.8-2.0 and the hard suite's
clouds up to 2.3 (some of them are sampled unevenly too, for reasons of the generator's own).
Gradients are left alone here: at 1.7 the heel's gradient went 4.24 -> 3.19 mm (an earlier draw), but the standard
suite's meshes given as bare vertices (decimated, denser where they curve: 1.8-2.4) went 2.63 ->
2.81 (docs/method-notes.md, "Scans denser in places"). The affine CPD evens them by itself since
it draws the scan's points with the template's density over the scan's own (core.cpd_sampling:
the heel 5x 4.39 -> 2.92 mm).

Meshes are not evened (core.api): their vertices crowd where the meshing put them.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .geometry import subsample

RADIUS = 0.06           # neighbourhood radius, unit-length (normalised) frame
SAMPLE = 8000           # a denser scan is judged on a uniform subset of this many points
MIN_NEIGHBOURS = 5      # fewer within RADIUS (the point itself counted): not on a sheet
ISOLATED = 30.0         # ... nor with less than 1/ISOLATED of the median point's count
LOW, HIGH = 0.2, 0.8    # area quantiles: thinned to the density at LOW; uneven by HIGH / LOW
UNEVEN = 2.5            # HIGH / LOW at or above this: the pose stages get the evener subset
MIN_KEPT = 1000         # the subset keeps at least this many points (or all of a smaller scan)


def neighbour_counts(P: np.ndarray, radius: float = RADIUS, tree: cKDTree | None = None) -> np.ndarray:
    """Points within radius of each point of P (itself included when it is one of them): of P
    itself, or of the points the tree holds (cKDTree(P) if at hand; another set's to count those)."""
    return (tree or cKDTree(P)).query_ball_point(P, radius, return_length=True).astype(float)


def area_quantiles(counts: np.ndarray, qs) -> np.ndarray:
    """The counts below which the shares qs of the area lie, each point standing for 1 / count."""
    order = np.argsort(counts, kind="stable")
    c = counts[order]
    share = np.cumsum(1.0 / c)
    share /= share[-1]
    return c[np.minimum(np.searchsorted(share, qs), len(c) - 1)]


def on_skin(counts: np.ndarray) -> np.ndarray:
    """Which points lie on the skin, by their neighbour counts: the others (under MIN_NEIGHBOURS,
    or under 1/ISOLATED of the median count) are strays."""
    return counts >= max(MIN_NEIGHBOURS, float(np.median(counts)) / ISOLATED)


def unevenness(counts: np.ndarray) -> tuple[float, np.ndarray]:
    """(HIGH / LOW area quantile of the skin's counts, mask of the skin's points)."""
    skin = on_skin(counts)
    if skin.sum() < MIN_NEIGHBOURS:
        return 1.0, skin
    lo, hi = area_quantiles(counts[skin], [LOW, HIGH])
    return float(hi / lo), skin


@dataclass
class EvenDensity:
    """An unevenly dense scan's evener subset for the pose stages (idx, into the scan's points)
    and each scan point's share of the skin, relative (weight: 1 where the scan is as sparse as
    its sparsest fifth, less where denser; strays as the skin's median) for the graph's
    scan -> template pairs."""

    idx: np.ndarray
    weight: np.ndarray


def even_density(Xn: np.ndarray, rng: np.random.Generator, uneven: float = UNEVEN) -> EvenDensity | None:
    """The evener subset of the scan Xn (normalised frame) and its points' weights, or None
    when its density is even enough (HIGH / LOW below `uneven`) to take as it is."""
    n = len(Xn)
    idx = np.arange(n) if n <= SAMPLE else np.sort(subsample(n, SAMPLE, rng))
    if len(idx) <= MIN_KEPT:
        return None
    tree = cKDTree(Xn[idx])
    c = neighbour_counts(Xn[idx], tree=tree)
    ratio, skin = unevenness(c)
    if ratio < uneven:
        return None
    c_low = area_quantiles(c[skin], [LOW])[0]
    c_low = max(c_low, _count_keeping(c, skin, MIN_KEPT))
    p = np.ones(len(idx))
    p[skin] = np.minimum(1.0, c_low / c[skin])
    p[~skin] = float(np.median(p[skin]))          # strays keep the share they had
    # every point's weight: a judged point's own, the others' their nearest judged point's
    weight = p if n == len(idx) else p[tree.query(Xn)[1]]
    # drawn from every point (a dense scan keeps more than its judged sample would: the hard
    # suite's case_004, 30k noisy points with outliers, 4.58 -> 4.38 mm over three seeds), at
    # most SAMPLE of them: the ICP polishes pair that many scan points at most anyway
    kept = np.flatnonzero(rng.random(n) < weight)
    if len(kept) > SAMPLE:
        kept = np.sort(kept[subsample(len(kept), SAMPLE, rng)])
    return EvenDensity(kept, weight)


def _count_keeping(c: np.ndarray, skin: np.ndarray, n_keep: int) -> float:
    """The least c_low for which the expected size of the subset reaches n_keep (bisection: the
    expectation grows with c_low)."""
    def expected(c_low):
        ps = np.minimum(1.0, c_low / c[skin])
        return ps.sum() + (~skin).sum() * float(np.median(ps))
    lo, hi = 1.0, float(c.max())
    if expected(lo) >= n_keep:
        return lo
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if expected(mid) >= n_keep else (mid, hi)
    return hi


def kept_index(idx: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """The entries of idx (indices into a scan) that keep (a mask over it) keeps, as indices
    into scan[keep]."""
    new = np.cumsum(keep) - 1
    return new[idx[keep[idx]]]
