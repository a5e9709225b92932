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
MIN_KEPT = 0.4           # a cut leaving less of the template than this is no ankle cut (a sole)
MISPOSED = 0.022         # a rigid fit this far from the scan (trimmed symmetric distance, template
                         # lengths, ~6 mm; standard and hard suites: at most 0.0198) that shows no
                         # cut is tried again from the template's lowest part, ...
LOW_PART = 0.3           # ... its vertices up to this height above its sole (~8 cm)
CUT_WARNING = "the scan is cut lower at the ankle than the template"


@dataclass
class AnkleCut:
    template_kept: np.ndarray    # bool per template vertex: below the cut, in the data terms
    scan_cap: np.ndarray | None  # bool per scan point: the cap closing the cut (None: open)
    below_top: float             # how far the template reached above the cut (template lengths)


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
    return AnkleCut(kept, _cap(Xw, scan_normals, up, hs, top), float(ht.max() - top))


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
    c = np.median(Xw[seed] @ n)
    for tol in (4 * CAP_PLANE, 2 * CAP_PLANE):          # refit on the whole disk, tighter
        near = (np.abs(Xw @ n - c) < tol) & (np.abs(N @ n) > CAP_FACING)
        if near.sum() < CAP_MIN_POINTS:
            return None
        P = Xw[near]
        m = np.linalg.svd(P - P.mean(axis=0), full_matrices=False)[2][2]
        n = m if m @ n > 0 else -m
        c = float(np.median(P @ n))
    cap = (np.abs(Xw @ n - c) < CAP_PLANE) & (np.abs(N @ n) > CAP_FACING)
    return cap if cap.sum() >= CAP_MIN_POINTS else None


def low_part(V, names, L) -> np.ndarray:
    """Which template vertices lie within LOW_PART of its sole (along its foot frame's up):
    what every scan of a foot has, however low the scanner cut it."""
    h = V @ foot_frame(dict(zip(names, L)), V).up
    return h <= h.min() + LOW_PART


def cut_warning(cut: AnkleCut, capped: bool) -> str:
    """The warning a cut fit carries: where the cut is, and what was done about it."""
    return (f"{CUT_WARNING} (by {100 * cut.below_top:.0f}% of the foot's length): the "
            f"template above the cut is not fitted, it only follows the rest"
            + ("; the flat cap on the scan's cut was left out" if capped else ""))
