"""A scan cut lower at the ankle than the template: fit only the template below the cut.

Scanners cut the leg at a fixed height and often close the cut with a flat cap (the shared
in-store scans: cut 10 cm above the floor and capped; the FIND template reaches 15 cm).
The template's ankle above the cut then has nothing to match: the rigid polish and the
fit pull it down onto the scan's cap and rim, and the graph's smoothness carries that to
the heel and the arch (footbench cases cut at 10 cm: one case of ten off by 30 mm; at
8 cm five). Once the rigid stage has stood the template on the scan, the scan's top
along the template's up direction says where the cut is; the api then leaves the cap
out of the scan, and the template's vertices above the cut out of every data term, and
runs the rigid stage again. Cut lower still (8 cm), the extra ankle turns the first pose
on both sides, so no pose shows the cut; when that pose also fits poorly (MISPOSED), the
cut is looked for from the pose of the template's lowest 8 cm. The whole template is
still deformed (the part above the cut follows the graph), so its vertex count and the
landmarks are unchanged.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .geometry import point_cloud_normals, vertex_normals
from .measurements import FRAME_NEEDS, foot_frame

CUT_MARGIN = 0.04        # the template must reach this far (template lengths, ~1 cm) above the
                         # scan's top; footbench's whole feet and a scan cut 1 cm low stay below
CUT_BELOW = 0.01         # template vertices within this of the cut (its rim, ~2.6 mm) are left out too
TOP_PERCENTILE = 99.8    # the scan's top: a few stray points above it do not move it
CAP_BAND = 0.01          # scan points this close to the top ...
CAP_FACING = 0.8         # ... whose normal is this close to up (|cos|) are the cut's cap
CAP_PLANE = 0.004        # the cap: points within this of the seed's plane (~1 mm), facing along it
CAP_MIN_POINTS = 10
CAP_FLAT = 0.96          # _cap's cap is called a lid only this flat: the median |cos| of its normals
                         # to its own plane (whole lids 1.0; an open scan's rim strip 0.92-0.95)
TILT_BAND = 0.15         # a cap the pose is tilted against (_tilted_cap): among the scan points this
TILT_FACING = 0.64       # far below the top facing within ~50 degrees of up, the normal that most
TILT_SAME = 0.9976       # others share within ~4 degrees (of TILT_PROBES tried) gives its plane;
TILT_PROBES = 200
TILT_MIN_SHARE = 0.02    # kept when it holds this share of the scan (the real scans' caps: 5.5 %)
TILT_FLAT = 0.995        # and the median |cos| of its normals to its plane's is above this (lids
                         # 1.0; planes through the foot's sides 0.97-0.986)
MIN_KEPT = 0.4           # a cut leaving less of the template than this is no ankle cut (a sole)
MISPOSED = 0.022         # a rigid fit this far from the scan (trimmed symmetric distance, template
                         # lengths, ~6 mm; standard and hard suites: at most 0.0198) that shows no
                         # cut is tried again from the template's lowest part, ...
LOW_PART = 0.3           # ... its vertices up to this height above its sole (~8 cm)
CUT_WARNING = "the scan is cut lower at the ankle than the template"
LID_FLAT = 0.995         # a template whose top is a lid this flat (the median |cos| of its normals to
                         # its plane) was cut there: scanners' lids, generated or real, 1.0; FIND's
                         # own closed, rounded ankle 0.984-0.987, WIAMan's open rim 0.87
LID_MIN_SHARE = 0.01     # ... and holds this share of its vertices (real scans' 5.6 %, FIND's 1.9 %)


@dataclass
class AnkleCut:
    template_kept: np.ndarray    # bool per template vertex: below the cut, in the data terms
    scan_cap: np.ndarray | None  # bool per scan point: the cap closing the cut (None: open)
    below_top: float             # how far the template reached above the cut (template lengths)
    lid: bool = False            # scan_cap is a flat lid; else a strip at the top facing up (an open
                                 # scan's rim, or a lid's edge, seen from a pose pitched against it)


def find_cut(Vw, names, Lw, Xw, scan_faces=None, scan_normals=None) -> AnkleCut | None:
    """The cut of a scan that ends lower up the leg than the aligned template, or None.

    Vw, Lw: the template and its landmarks, Xw: the scan, all in the working frame (the
    template's, after the rigid stage). Up is the template's foot frame, so a template
    without the frame's landmarks is never cut. scan_normals, if known, are the scan's
    in that frame (else from scan_faces, else estimated from the points).
    """
    if not all(n in names for n in FRAME_NEEDS):
        return None
    up = foot_frame(dict(zip(names, Lw)), Vw).up
    hs, ht = Xw @ up, Vw @ up
    top = float(np.percentile(hs, TOP_PERCENTILE))
    if ht.max() - top < CUT_MARGIN:
        return None
    kept = ht <= top - CUT_BELOW
    if kept.mean() < MIN_KEPT:
        return None
    if scan_normals is None:
        scan_normals = (vertex_normals(Xw, scan_faces) if scan_faces is not None
                        else point_cloud_normals(Xw))
    cap = _cap(Xw, scan_normals, up, hs, top)
    lid = cap is not None and _flatness(Xw, scan_normals, cap) > CAP_FLAT
    tilted = _tilted_cap(Xw, scan_normals, up, hs, top)
    if tilted is not None and (cap is None or tilted.sum() > cap.sum()):
        cap, lid = tilted, True
    # a strip that is no lid is left out all the same (leaving it in changed which 8 cm cut
    # scans fail, not how many: docs/method-notes.md); only the warning tells the two apart
    return AnkleCut(kept, cap, float(ht.max() - top), lid)


def _cap(Xw, N, up, hs, top):
    """The scan points on a flat cap at its top, or None. The seed is the points at the top
    facing up; the cap is then every point on the seed's plane facing along its normal, as
    the pose the cut is found from may be tilted against the cut by a few degrees (a thin
    strip at the top then seeds it: its mean normal, not its spread, gives the plane)."""
    seed = (hs > top - CAP_BAND) & (np.abs(N @ up) > CAP_FACING)
    if seed.sum() < CAP_MIN_POINTS:
        return None
    Ns = N[seed] * np.sign(N[seed] @ up)[:, None]       # point-cloud normals have no sign
    n = Ns.mean(axis=0)
    n /= np.linalg.norm(n)
    return _cap_on_plane(Xw, N, n, np.median(Xw[seed] @ n))


def _tilted_cap(Xw, N, up, hs, top):
    """A cap the pose is tilted against by more than _cap allows, or None. A cut scan's first
    poses are often pitched by 20-40 degrees (the template's ankle has nothing to match), so
    the cap's edge alone reaches the top and seeds nothing. A cap is the one large set of
    points sharing one normal: among the upper points facing roughly up, the normal most
    others share (within TILT_SAME) gives the plane; what lies on it must then be as flat as
    a lid (a plane through the foot's sides also holds a strip of points within 1 mm, but
    their normals fan out) and hold TILT_MIN_SHARE of the scan."""
    upper = (hs > top - TILT_BAND) & (np.abs(N @ up) > TILT_FACING)
    if upper.sum() < CAP_MIN_POINTS:
        return None
    Nu = N[upper] * np.sign(N[upper] @ up)[:, None]
    probe = np.linspace(0, len(Nu) - 1, min(TILT_PROBES, len(Nu))).astype(int)
    n = Nu[probe[np.argmax(((Nu[probe] @ Nu.T) > TILT_SAME).sum(axis=1))]]
    alike = (Nu @ n) > TILT_SAME
    n = Nu[alike].mean(axis=0)
    n /= np.linalg.norm(n)
    cap = _cap_on_plane(Xw, N, n, np.median(Xw[upper][alike] @ n))
    if cap is None or cap.sum() < TILT_MIN_SHARE * len(Xw):
        return None
    return cap if _flatness(Xw, N, cap) > TILT_FLAT else None


def _flatness(Xw, N, cap) -> float:
    """The median |cos| between the normals of the points `cap` and their own plane's: 1 for
    a lid; a strip of a foot's wall or of an open scan's rim within a millimetre of a plane
    has normals that fan out."""
    m = np.linalg.svd(Xw[cap] - Xw[cap].mean(axis=0), full_matrices=False)[2][2]
    return float(np.median(np.abs(N[cap] @ m)))


def _cap_on_plane(Xw, N, n, c):
    """The points on the plane x.n = c facing along n, the plane refitted on them twice,
    tighter each time (the whole disk, not only where it was seeded); None if too few."""
    for tol in (4 * CAP_PLANE, 2 * CAP_PLANE):
        near = (np.abs(Xw @ n - c) < tol) & (np.abs(N @ n) > CAP_FACING)
        if near.sum() < CAP_MIN_POINTS:
            return None
        P = Xw[near]
        m = np.linalg.svd(P - P.mean(axis=0), full_matrices=False)[2][2]
        n = m if m @ n > 0 else -m
        c = float(np.median(P @ n))
    cap = (np.abs(Xw @ n - c) < CAP_PLANE) & (np.abs(N @ n) > CAP_FACING)
    return cap if cap.sum() >= CAP_MIN_POINTS else None


def template_lid(V, F, names, L) -> np.ndarray | None:
    """The template's own flat lid at its top, or None: a scan annotated as a template keeps
    its scanner's cut (the shared in-store scans: 10 cm above the floor, capped), and a scan
    with more ankle than that has nothing there for the lid to match, while its ankle above
    the cut pulls the lid and the rim up (the api crops the scan at the lid instead and leaves
    the lid out of the data terms). V, L: the template and its landmarks (any frame; up is
    their foot frame's); F: its faces, or None (normals then estimated)."""
    if not all(n in names for n in FRAME_NEEDS):
        return None
    up = foot_frame(dict(zip(names, L)), V).up
    N = vertex_normals(V, F) if F is not None else point_cloud_normals(V)
    h = V @ up
    lid = _cap(V, N, up, h, float(np.percentile(h, TOP_PERCENTILE)))
    if lid is None or lid.mean() < LID_MIN_SHARE or _flatness(V, N, lid) <= LID_FLAT:
        return None
    return lid


def low_part(V, names, L) -> np.ndarray:
    """Which template vertices lie within LOW_PART of its sole (along its foot frame's up):
    what every scan of a foot has, however low the scanner cut it."""
    h = V @ foot_frame(dict(zip(names, L)), V).up
    return h <= h.min() + LOW_PART


def cut_warning(cut: AnkleCut, capped: str) -> str:
    """The warning a cut fit carries: where the cut is, and what was done about it. capped:
    what was left out of the scan at its top, "lid", "edge" (a strip, no flat lid) or ""."""
    left_out = {"lid": "; the flat cap on the scan's cut was left out",
                "edge": "; a strip of the scan's edge at the cut, facing up, was left out"}
    return (f"{CUT_WARNING} (by {100 * cut.below_top:.0f}% of the foot's length): the "
            f"template above the cut is not fitted, it only follows the rest"
            + left_out.get(capped, ""))
