"""Closest-point correspondences for non-rigid ICP, and the robust variants ours uses.

All of them reduce to one data term, sum_i rho_i |v'_i - c_i|^2: a target
position c_i and a weight rho_i per fitted template point, which is what the
node-wise Procrustes solver can take in closed form.

* paper: c_i = the closest target point, rho_i = 1.
* ours:
  - point-to-plane: c_i is moved onto the target's tangent plane at the
    closest point (c = v' + (n n^T + lam (I - n n^T)) (x - v')), so the fit can
    slide along the surface instead of being pinned to the nearest sample of a
    noisy, sparse scan;
  - both directions: every target point also pulls its closest template point
    (a toe tip the template is short of is otherwise never reached);
  - robust weights: Welsch weights exp(-d^2 / 2 nu^2) with nu annealed, and
    rejection of pairs too far away or whose normals disagree, so outliers and
    missing regions pull no point off.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .cloud_border import CloudBorder, beyond
from .geometry import median_spacing, point_cloud_neighbourhoods, spatial_order, subsample, vertex_normals


SPACING_SAMPLE = 20000      # scan points whose nearest-neighbour gap gives the spacing
RIM_PULL = 3.0              # weight of a long open edge's reverse pairs, in reverse weights
                            # (sole-less meshes: 1 gave 3.71, 3 3.62, 10 3.99 mm on ten)


@dataclass
class TargetSurface:
    """A target scan prepared for closest-point queries (normalised frame)."""

    points: np.ndarray
    normals: np.ndarray
    oriented: bool          # mesh normals are oriented; point-cloud normals only up to sign
    tree: cKDTree
    spacing: float          # median distance to the nearest other (distinct) point
    pull: np.ndarray | None = None   # indices of the scan points that pull the template
                                     # (reverse pairs); None = all
    sided: np.ndarray | None = None  # per point: its normal's side is known (None: all or none,
                                     # as ``oriented`` says)
    edge: np.ndarray | None = None   # per point: on the scan mesh's open edge (or a cloud's cut
                                     # end's last ring, core.cloud_ends), where forward pairs are
                                     # dropped (None: not known, or not skipped:
                                     # Options.skip_open_edge)
    rim: np.ndarray | None = None    # per point: on a long open edge (a sole's rim), whose reverse
                                     # pairs keep their weight however far (RIM_PULL)
    border: CloudBorder | None = None  # a bare cloud's neighbourhoods, where forward pairs beyond
                                     # its border or a hole's rim are dropped (core.cloud_border)
    weights: np.ndarray | None = None  # per point: its share of the skin where the scan's density
                                     # varies (core.scan_density), for its reverse pair's weight

    def __post_init__(self):
        if self.pull is None:
            self.pull = np.arange(len(self.points))
        # queried every iteration: in Z-order, the same pairs come ~10 % faster
        self.pull = self.pull[spatial_order(self.points[self.pull])]
        self.pull_points = self.points[self.pull]           # gathered once, used every iteration
        # the pulling points' weights, mean 1 (the reverse term weighs what it weighed), or None
        self.pull_weight = None
        if self.weights is not None:
            w = self.weights[self.pull]
            self.pull_weight = w / w.mean()

    @staticmethod
    def build(points: np.ndarray, faces: np.ndarray | None = None, max_pull: int | None = None,
              rng: np.random.Generator | None = None,
              normals: np.ndarray | None = None, border: bool = False,
              weights: np.ndarray | None = None) -> "TargetSurface":
        """max_pull: at most this many scan points (a uniform random subset, so outliers are
        not over-represented) form the reverse pairs, each with the same weight, so that the
        reverse term stops growing with the scan's density; None = all. The forward pairs
        always see every point. normals: oriented unit normals, if known (those of a mesh
        that was thinned to points). border: a bare cloud's pairs beyond its border are
        dropped (Options.cloud_border). weights: per point, its share of the skin (an
        unevenly dense scan's, core.scan_density), which its reverse pair takes."""
        tree = cKDTree(points)
        cloud = None
        if normals is not None:
            normals, oriented = np.array(normals, float), True
        elif faces is not None and len(faces):
            normals, oriented = vertex_normals(points, faces), True
        else:
            normals, nb, variation = point_cloud_neighbourhoods(points, tree=tree)
            oriented = False
            cloud = CloudBorder(nb, variation) if border else None
        # the median gap to the nearest distinct point; a stride subset of a dense scan tells it
        spacing = median_spacing(tree, points[::max(1, len(points) // SPACING_SAMPLE)])
        pull = None
        if max_pull is not None and len(points) > max_pull:
            pull = subsample(len(points), max_pull, rng or np.random.default_rng(0))
        return TargetSurface(points, normals, oriented, tree, spacing, pull, border=cloud, weights=weights)

    def orient_like(self, P: np.ndarray, N: np.ndarray, trust: float = 0.0) -> None:
        """Give point-cloud normals a side: that of the nearest of the aligned template's normals.

        After the rigid stage the template lies over the scan, so its outward
        normals tell the scan's; the facing test can then tell the sole from
        the top of the foot, which unsigned normals cannot.

        trust: a point keeps the side only where the template's normal is within
        acos(trust) of its own line (|cos| >= trust); elsewhere the facing test ignores
        the side. Where the aligned template is still off (toes, heel end) its nearest
        normal can face the other way: on 20 decimated scans given as bare vertices,
        3-14 % of the sides came out wrong, at |cos| around 0.6-0.75 against 0.97 for
        the right ones (docs/method-notes.md, "Point clouds against meshes").
        """
        if self.oriented:
            return
        _, i = cKDTree(P, balanced_tree=False).query(self.points)
        cos = np.einsum("ij,ij->i", self.normals, N[i])
        self.normals[cos < 0] *= -1
        self.oriented = True
        if trust > 0.0:
            self.sided = np.abs(cos) >= trust


@dataclass
class Matching:
    """How correspondences are formed in one ICP iteration."""

    tangential: float = 1.0       # 1 = point-to-point (paper); 0 = pure point-to-plane
    reverse: float = 0.0          # weight of target -> template pairs (0 = paper)
    robust: bool = False          # Welsch weights with an adaptive scale, and the facing test
    nu_factor: float = 3.0        # robust: nu = nu_factor x median scan -> template distance
    max_angle_deg: float = 60.0   # robust: forward pairs whose normals differ more are dropped


def correspondences(Vd: np.ndarray, Nd: np.ndarray | None, target: TargetSurface, m: Matching,
                    tree_d: cKDTree | None = None, passive: np.ndarray | None = None, nearest=None):
    """Targets c (n, 3) and weights rho (n,) for the deformed template points Vd.

    Nd: unit normals of the deformed template points (for the facing test and
    point-to-plane in the reverse direction); may be None.

    Robust mode scales its Welsch kernel by the scan -> template distances: every
    scan point is real surface (bar a few outliers), so their median says how
    well the fit is doing even when the scan covers only part of the template,
    where the template -> scan distances would be dominated by the unseen part.
    passive: per template point, True for those that pair with nothing, neither their own
    pair nor a scan point whose closest template point they are (the template's narrow
    gaps: a scan point there is the gap's own surface or a skin across it).
    nearest: (core.warm_nearest.MovingQueries on target's tree, MovingData on its pulling
    points) kept across the iterations of one fit: the same pairs, found with fewer searches.
    Returns (c, rho, forward distances, nu or None).
    """
    n = len(Vd)
    d, j = target.tree.query(Vd) if nearest is None else nearest[0].query(Vd)
    x = target.points[j]
    rho = np.ones(n)
    nu = None
    rev = None
    if m.reverse > 0 or m.robust:
        if nearest is None:
            rev = (tree_d or cKDTree(Vd)).query(target.pull_points)
        else:
            rev = nearest[1].query(Vd, tree_d)
    if m.robust:
        nu = max(m.nu_factor * float(np.median(rev[0])), 1.5 * target.spacing)
        rho *= np.exp(-(d * d) / (2.0 * nu * nu))
        if Nd is not None:
            sided = target.oriented if target.sided is None else target.sided[j]
            rho[_facing_cos(Nd, target.normals[j], sided) < np.cos(np.radians(m.max_angle_deg))] = 0.0
    if target.edge is not None:
        # a template point whose closest scan point is on the scan's open edge lies beyond it,
        # over what the scanner never saw (a sole, a hole): pulled to the edge, it drags the
        # template's unseen part up onto the scan's walls (soles left out: 6.9 -> 3.7 mm)
        rho[target.edge[j]] = 0.0
    if target.border is not None:
        # a bare cloud's edge is not known (but for an end cut off, core.cloud_ends), but a
        # pair's own side tells it (a 3 cm hole at the heel of ten clouds: 4.00 -> 3.77 mm
        # with this alone)
        rho[beyond(Vd, j, target)] = 0.0
    if passive is not None:
        rho[passive] = 0.0
    c = _to_plane(Vd, x, target.normals[j], m.tangential)
    if m.reverse > 0:
        c, rho = _add_reverse(Vd, Nd, c, rho, target, m, rev, nu, passive)
    return c, rho, d, nu


def _facing_cos(a, b, oriented):
    """cos of the angle between the normals; |cos| where the side is unknown (oriented False,
    or False for that pair in a per-pair array)."""
    cos = np.einsum("ij,ij->i", a, b)
    if isinstance(oriented, np.ndarray):
        return np.where(oriented, cos, np.abs(cos))
    return cos if oriented else np.abs(cos)


def _to_plane(v, x, nrm, lam):
    """v + (n n^T + lam (I - n n^T)) (x - v)."""
    if lam >= 1.0:
        return x.copy()
    r = x - v
    rn = np.einsum("ij,ij->i", r, nrm)[:, None] * nrm
    return v + rn + lam * (r - rn)


def _add_reverse(Vd, Nd, c, rho, target, m, rev, nu, passive=None):
    """Fold the target->template pairs into each template point's (c, rho).

    sum over pairs of rho|v - x|^2 equals (sum rho) |v - weighted mean x|^2 + const,
    so any number of pairs per template point stays one weighted target.
    """
    d, i = rev
    # one weight per pulling point, however dense the scan: weighting a subset of a 30k-point
    # scan up to the whole scan's pull let the reverse term outweigh the forward one 10 to 1
    # (the standard suite's meshes resampled to 30k points: 4.08 mm against 2.74 now)
    wr = np.full(len(i), float(m.reverse))
    if target.pull_weight is not None:
        # a scan sampled five times more densely at the heel would pull the template there five
        # times harder (core.scan_density)
        wr *= target.pull_weight
    if nu is not None:
        wr *= np.exp(-(d * d) / (2.0 * nu * nu))
        if target.rim is not None:
            # a sole's rim is certain surface, and the one thing that holds the template's
            # lowest seen part down: the heel's wall above it lets the fit slide up for free,
            # and those pairs, ~15 mm long then, fell far outside the kernel
            wr[target.rim[target.pull]] = RIM_PULL * float(m.reverse)
    if passive is not None:
        wr[passive[i]] = 0.0
    xr = target.pull_points
    if Nd is not None and m.tangential < 1.0:
        xr = _to_plane(Vd[i], xr, Nd[i], m.tangential)
    n = len(Vd)
    wsum = np.bincount(i, weights=wr, minlength=n)
    xsum = np.stack([np.bincount(i, weights=wr * xr[:, a], minlength=n) for a in range(3)], axis=1)
    total = rho + wsum
    out = c.copy()
    ok = total > 0
    out[ok] = (rho[ok, None] * c[ok] + xsum[ok]) / total[ok, None]
    return out, total
