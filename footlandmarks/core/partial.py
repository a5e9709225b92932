"""Rigid alignment of a scan that saw the foot from one side only (a sole-only scan).

A plantar scanner, or a foot standing on a glass plate, records the bottom
few centimetres of the foot: a shallow tray, much flatter than any template.
Fitting the whole template to it goes wrong in two ways: CPD and ICP pull the
template's top down into the tray (scale and pose collapse), and a tray fits
many places on a whole foot about equally well.

What does fit is the template's own slab of the same thickness, seen from
the same side. So every hypothesis here is a pose *and* a side of the slab:
the template points within the scan's thickness of its lowest point along the
scan's thin axis (or of its highest, for the other sign). CPD and a symmetric
ICP run between the scan and that slab, re-selecting the slab as the pose
changes, and the hypotheses (start rotations x template mirrored or not x slab
sign) are ranked by the trimmed symmetric distance between scan and slab.

On the footbench hard suite's sole-only cases (the bottom 3 cm) this takes
the landmark error from 15-180 mm to 5-9 mm on five of six (docs/benchmarks.md).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .geometry import MIRROR, Similarity, even_subsample, pca_frame, subsample
from .rigid import bounded_similarity, clip_scale, cpd_rigid, pca_starts, symmetric_fit_score, symmetric_pairs

ONE_SIDED_SCALE = (0.8, 1.3)   # rigid scale after length normalisation: a sole's length says
                               # less about the foot's size than a whole scan's
ONE_SIDED_FLATNESS = 0.5       # a scan this much flatter than the template ...
ONE_SIDED_GAP = 45.0           # ... and open around its long axis by this much (open_gap) saw
                               # one side only


def principal_coordinates(P: np.ndarray) -> np.ndarray:
    """P about its centroid in its principal axes (columns by decreasing extent)."""
    c = P.mean(axis=0)
    _, _, Vt = np.linalg.svd(P - c, full_matrices=False)
    return (P - c) @ Vt.T


def principal_extents(P: np.ndarray) -> np.ndarray:
    """P's extents (5-95 %) along its principal axes, longest first."""
    lo, hi = np.percentile(principal_coordinates(P), [5, 95], axis=0)
    return hi - lo


def flatness(P: np.ndarray) -> float:
    """Thinnest over longest principal extent (5-95 %): about 0.1 for a sole-only scan, 0.35+ for a foot."""
    ext = principal_extents(P)
    return float(ext[2] / ext[0]) if ext[0] > 0 else 0.0


def open_gap(P: np.ndarray, slices: int = 20) -> float:
    """Median over cross-sections along the longest axis of the largest angular gap (degrees)
    between the section's points seen from the section's centroid.

    A surface seen from all sides is closed around its long axis: its sections are rings
    (gaps of 2-26 degrees over the hard suite's whole feet, 2k to 30k points, and with
    up to 60 cm of leg). A sole-only scan's sections are open trays (the hard suite's six:
    66-134 degrees). A long
    leg makes a whole foot as flat by extents as a sole (both about 0.1), so flatness alone
    cannot tell them apart; this can."""
    if len(P) < 200:
        return 360.0             # too few points to tell a ring from a tray: open (flatness decides)
    proj = principal_coordinates(P)
    slices = max(1, min(slices, len(P) // 100))          # >= 100 points a section
    lo, hi = np.percentile(proj[:, 0], [2, 98])
    which = np.clip(((proj[:, 0] - lo) / max(hi - lo, 1e-12) * slices).astype(int), 0, slices - 1)
    gaps = []
    for i in range(slices):
        q = proj[which == i, 1:]
        if len(q) < 20:
            continue
        a = np.sort(np.arctan2(*(q - q.mean(axis=0)).T[::-1]))
        gaps.append(np.degrees(np.max(np.diff(np.r_[a, a[0] + 2.0 * np.pi]))))
    return float(np.median(gaps)) if gaps else 360.0


def looks_one_sided(P: np.ndarray, flat_template: float) -> bool:
    """True when the scan P saw one side only: much flatter than the template (flatness()), and
    open, not closed around its long axis (a foot with a long leg is as flat, but closed)."""
    return looks_flat(flatness(P), flat_template) and open_gap(P) > ONE_SIDED_GAP


def looks_flat(flat_scan: float, flat_template: float) -> bool:
    """True when the scan is much flatter (flatness() values) than the template: a sole, or
    what is left of one, or a foot with a long leg."""
    return flat_scan < ONE_SIDED_FLATNESS * flat_template


@dataclass
class Slab:
    """The scan's thin axis and thickness: which part of a placed template it can have seen."""

    axis: np.ndarray
    thickness: float

    @staticmethod
    def of_scan(X: np.ndarray) -> "Slab":
        _, E, _ = pca_frame(X)
        h = X @ E[:, 2]
        lo, hi = np.percentile(h, [0.5, 99.5])
        return Slab(E[:, 2], float(hi - lo))

    def mask(self, TY: np.ndarray, sign: float) -> np.ndarray:
        """Points of the placed template within the thickness of its extreme on side `sign`."""
        h = sign * (TY @ self.axis)
        return h <= np.percentile(h, 0.5) + self.thickness


def below_rim(Y: np.ndarray, X: np.ndarray, band: float) -> np.ndarray:
    """Vertices of the template Y (placed on the one-sided scan X) that lie short of the scan's
    open rim, the far face of its slab, by band x the slab's thickness: the template there is
    fitted; above it the scan saw nothing, and just below it the rigid pose's height error
    (a few mm) leaves unsure what the scan saw. The rim is the face the template reaches
    beyond (the sole is the other)."""
    slab = Slab.of_scan(X)
    h, hx = Y @ slab.axis, X @ slab.axis
    lo, hi = np.percentile(hx, [0.5, 99.5])
    if (h < lo).sum() > (h > hi).sum():          # the template goes on past lo: that is the rim
        return h >= lo + band * slab.thickness
    return h <= hi - band * slab.thickness


def icp_to_slab(X, Y, T: Similarity, slab: Slab, sign: float, iters: int, trim: float = 0.9,
                scale_bounds=ONE_SIDED_SCALE):
    """Scaled symmetric ICP between X and the slab of T(Y); returns (T, trimmed symmetric distance)."""
    tree_x = cKDTree(X)
    for _ in range(iters):
        TY = T.apply(Y)
        m = slab.mask(TY, sign)
        src, dst, _ = symmetric_pairs(X, Y[m], TY[m], trim, tree_x)
        T = bounded_similarity(src, dst, scale_bounds)
    TY = T.apply(Y)
    return T, symmetric_fit_score(TY[slab.mask(TY, sign)], X, trim)


def cpd_to_slab(X, Y, T: Similarity, slab: Slab, sign: float, rounds: int = 4, w: float = 0.1,
                scale_bounds=ONE_SIDED_SCALE) -> Similarity:
    """Rigid CPD of the template's slab onto X, the slab re-selected after each round."""
    sigma2 = None
    for _ in range(rounds):
        m = slab.mask(T.apply(Y), sign)
        r = cpd_rigid(X, Y[m], init=T, w=w, max_iter=15, tol=1e-5, scale_bounds=scale_bounds,
                      sigma2=sigma2)
        T, sigma2 = r.transform, max(r.sigma2, 1e-6)
    return T


@dataclass
class OneSidedFit:
    transform: Similarity      # template (normalised, mirrored if so) -> scan (normalised)
    mirrored: bool
    score: float               # trimmed symmetric scan-slab distance (normalised units)
    margin: float              # best other-side score minus this one, in side-vote units
    candidates: list | None = None  # the refined (score, mirrored, transform), best first;
                               # with refine_other, the other side's best is among them


def align_one_sided(Xn: np.ndarray, Vn: np.ndarray, rng: np.random.Generator, *, sides=(False, True),
                    n_roll: int = 4, w: float = 0.1, keep: int = 4,
                    scale_bounds=ONE_SIDED_SCALE, refine_other: bool = False) -> OneSidedFit:
    """Best (pose, mirrored) of the template Vn onto a one-sided scan Xn, both normalised.

    The scale is left freer than for whole feet: a slab's length (toes may rise
    above it) says less about the foot's size than a whole scan's.
    """
    slab = Slab.of_scan(Xn)
    Xc = Xn[subsample(len(Xn), 300, rng)]
    Xf = Xn[subsample(len(Xn), 1500, rng)]
    cands = []
    for mirrored in sides:
        Vs = Vn @ MIRROR.T if mirrored else Vn
        Yc, Yf = Vs[even_subsample(Vs, 600, rng)], Vs[even_subsample(Vs, 3000, rng)]
        for S in pca_starts(Vs, Xn, n_roll=n_roll):
            S = clip_scale(S, scale_bounds)
            for sign in (1.0, -1.0):
                T = cpd_to_slab(Xc, Yc, S, slab, sign, w=w, scale_bounds=scale_bounds)
                T, sc = icp_to_slab(Xf, Yf, T, slab, sign, iters=8, scale_bounds=scale_bounds)
                cands.append((sc, mirrored, sign, T))
    cands.sort(key=lambda c: c[0])
    # the few best, refined on denser sets: coarse scores of the right and the wrong side
    # are often within a few per cent, refined ones less so
    Xd = Xn[subsample(len(Xn), 4000, rng)]

    def refine(_, mirrored, sign, T):
        Vs = Vn @ MIRROR.T if mirrored else Vn
        T, sc = icp_to_slab(Xd, Vs[even_subsample(Vs, 5000, rng)], T, slab, sign, iters=25,
                            scale_bounds=scale_bounds)
        return sc, mirrored, T

    refined = sorted((refine(*c) for c in cands[:keep]), key=lambda c: c[0])
    sc, mirrored, T = refined[0]
    if refine_other and len(sides) == 2 and all(c[1] == mirrored for c in refined):
        # the other side's best, refined too: the graph's fit may still prefer it
        refined.append(refine(*next(c for c in cands if c[1] != mirrored)))
    other = [c[0] for c in refined if c[1] != mirrored] or [c[0] for c in cands if c[1] != mirrored]
    margin = (min(other) - sc) / 0.002 if other else float("nan")
    return OneSidedFit(T, mirrored, sc, margin, refined)
