"""Foot measurements for footwear sizing, from landmarks and the foot's surface.

Vocabulary of ISO/TS 19408 and ISO 7250; each definition below is what this
code computes (README, "Foot measurements", has the same text and a figure).

Frame, from the landmarks:
* foot axis a: from the heel (pternion) to the tip of the second toe;
* medio-lateral m: lateral_extreme - medial_extreme, made perpendicular to a;
* up u: a x m, signed so the heel lies above the lower heel point, then replaced by the
  normal of the plane fitted to the lowest 5 % of the surface along it (heel pad and ball:
  the floor), so a tilted heel-toe line does not tilt the ground;
* ground: the plane perpendicular to u through the lowest surface point (0.5th percentile);
* a_h: the foot axis projected onto the ground, and m_h = u x a_h (towards lateral).

Measurements (lengths in the units of the input):
* foot_length: from the heel to the farthest toe tip, along a_h;
* ball_width: medial to lateral extreme (first and fifth metatarsal heads), along m_h;
* ball_girth: perimeter of the convex hull (a tape) of the surface section by the
  vertical plane through the medial and lateral extremes;
* heel_width: width along m_h of the surface section perpendicular to a_h at 16 %
  of the foot length from the heel, taken between 2 % and 25 % of the foot length
  above the ground (the heel's bulge, not the floor contact or the ankle);
* instep_height: highest surface point above the ground in the section
  perpendicular to a_h at 50 % of the foot length;
* instep_girth: perimeter of the convex hull of that same section, below 30 % of
  the foot length above the ground (a foot scan cut at the ankle stays closed);
* arch_height: greatest height above the ground of the arch landmarks (arch1-3);
* big_toe_angle: angle in the ground plane between a_h and the line from the medial
  extreme to the big toe tip, positive when the toe points laterally (valgus), degrees.

A measurement whose landmarks are missing is reported as missing (value None)
with the landmarks it needs, never guessed.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

TOES = ("big_toe_tip", "toe2_tip", "toe3_tip", "toe4_tip", "toe5_tip")
FRAME_NEEDS = ("heel", "toe2_tip", "medial_extreme", "lateral_extreme", "lower_heel")
NEEDS = {
    "foot_length": FRAME_NEEDS + ("big_toe_tip",),
    "ball_width": FRAME_NEEDS,
    "ball_girth": FRAME_NEEDS,
    "heel_width": FRAME_NEEDS + ("big_toe_tip",),
    "instep_height": FRAME_NEEDS + ("big_toe_tip",),
    "instep_girth": FRAME_NEEDS + ("big_toe_tip",),
    "arch_height": FRAME_NEEDS + ("arch1", "arch2", "arch3"),
    "big_toe_angle": FRAME_NEEDS + ("big_toe_tip",),
}
UNITS = {"big_toe_angle": "deg"}


@dataclass
class Measurement:
    name: str
    value: float | None           # None when the landmarks it needs are missing (or no section)
    unit: str                     # "length" (the input's units) or "deg"
    needs: tuple
    missing: tuple = ()

    def as_dict(self) -> dict:
        return {"value": self.value, "unit": self.unit, "needs": list(self.needs),
                "missing": list(self.missing)}


@dataclass
class FootFrame:
    heel: np.ndarray
    axis: np.ndarray      # a_h, unit, in the ground plane
    lateral: np.ndarray   # m_h, unit
    up: np.ndarray        # u, unit
    ground: float         # height of the ground along u

    def height(self, P):
        return np.asarray(P) @ self.up - self.ground

    def along(self, P):
        return (np.asarray(P) - self.heel) @ self.axis

    def across(self, P):
        return (np.asarray(P) - self.heel) @ self.lateral


def foot_frame(lm: dict, surface: np.ndarray) -> FootFrame:
    heel, toe2 = np.asarray(lm["heel"], float), np.asarray(lm["toe2_tip"], float)
    a = _unit(toe2 - heel)
    m = np.asarray(lm["lateral_extreme"], float) - np.asarray(lm["medial_extreme"], float)
    m = _unit(m - (m @ a) * a)
    u = _unit(np.cross(a, m))
    if u @ (heel - np.asarray(lm["lower_heel"], float)) < 0:
        u = -u
    # the landmarks only say which side is down; the ground is the plane of the lowest
    # surface points (heel pad and ball), whatever the heights of heel and toe
    h = surface @ u
    low = surface[h <= np.percentile(h, 5.0)]
    if len(low) >= 3:
        _, _, vt = np.linalg.svd(low - low.mean(axis=0), full_matrices=False)
        n = vt[2] if vt[2] @ u > 0 else -vt[2]
        if n @ u > 0.8:                 # a plausible floor; else keep the landmark frame
            u = n
    ground = float(np.percentile(surface @ u, 0.5))
    a_h = _unit(a - (a @ u) * u)
    m_h = _unit(np.cross(u, a_h))
    if m_h @ m < 0:
        m_h = -m_h
    return FootFrame(heel, a_h, m_h, u, ground)


def foot_measurements(landmarks: dict, surface_points: np.ndarray,
                      surface_faces: np.ndarray | None = None) -> dict:
    """{name: Measurement} for every measurement in NEEDS; missing ones have value None."""
    lm = {k: np.asarray(v, float) for k, v in landmarks.items()}
    P = np.asarray(surface_points, float)
    out = {}
    have_frame = all(n in lm for n in FRAME_NEEDS)
    frame = foot_frame(lm, P) if have_frame else None
    for name, needs in NEEDS.items():
        missing = tuple(n for n in needs if n not in lm)
        unit = UNITS.get(name, "length")
        if missing:
            out[name] = Measurement(name, None, unit, needs, missing)
            continue
        value = _MEASURE[name](lm, frame, P, surface_faces)
        out[name] = Measurement(name, None if value is None else float(value), unit, needs)
    return out


def measurement_values(ms: dict) -> dict:
    return {k: m.value for k, m in ms.items()}


# ----------------------------------------------------------------------------- each measurement

def _length(lm, f, P, F):
    return max(f.along(lm[t]) for t in TOES if t in lm)


def _ball_width(lm, f, P, F):
    return abs(f.across(lm["lateral_extreme"]) - f.across(lm["medial_extreme"]))


def _ball_girth(lm, f, P, F):
    a, b = lm["medial_extreme"], lm["lateral_extreme"]
    n = _unit(np.cross(b - a, f.up))          # the vertical plane through both points
    return _section_perimeter(P, F, a, n, max_height=None, frame=f)


def _heel_width(lm, f, P, F):
    L = _length(lm, f, P, F)
    sec = _section_points(P, F, f.heel + 0.16 * L * f.axis, f.axis)
    if sec is None:
        return None
    h = f.height(sec)
    keep = (h > 0.02 * L) & (h < 0.25 * L)
    if keep.sum() < 3:
        return None
    w = f.across(sec[keep])
    return float(w.max() - w.min())


def _instep_height(lm, f, P, F):
    L = _length(lm, f, P, F)
    sec = _section_points(P, F, f.heel + 0.5 * L * f.axis, f.axis)
    return None if sec is None else float(f.height(sec).max())


def _instep_girth(lm, f, P, F):
    L = _length(lm, f, P, F)
    return _section_perimeter(P, F, f.heel + 0.5 * L * f.axis, f.axis, max_height=0.3 * L, frame=f)


def _arch_height(lm, f, P, F):
    return max(f.height(lm[n]) for n in ("arch1", "arch2", "arch3"))


def _big_toe_angle(lm, f, P, F):
    d = lm["big_toe_tip"] - lm["medial_extreme"]
    x, y = d @ f.axis, d @ f.lateral
    return float(np.degrees(np.arctan2(y, x)))


_MEASURE = {"foot_length": _length, "ball_width": _ball_width, "ball_girth": _ball_girth,
            "heel_width": _heel_width, "instep_height": _instep_height,
            "instep_girth": _instep_girth, "arch_height": _arch_height,
            "big_toe_angle": _big_toe_angle}


# ----------------------------------------------------------------------------- sections

def _section_points(P, F, origin, normal):
    """Points of the surface's section by a plane: mesh edge crossings, or a thin slab of points."""
    s = (P - origin) @ normal
    if F is not None and len(F):
        pts = []
        for i, j in ((0, 1), (1, 2), (2, 0)):
            a, b = F[:, i], F[:, j]
            cross = (s[a] > 0) != (s[b] > 0)
            if cross.any():
                t = s[a[cross]] / (s[a[cross]] - s[b[cross]])
                pts.append(P[a[cross]] + t[:, None] * (P[b[cross]] - P[a[cross]]))
        sec = np.vstack(pts) if pts else np.zeros((0, 3))
    else:
        spacing = _spacing(P)
        sec = P[np.abs(s) < 1.5 * spacing]
        sec = sec - np.outer((sec - origin) @ normal, normal)      # onto the plane
    return sec if len(sec) >= 3 else None


def _section_perimeter(P, F, origin, normal, max_height, frame):
    sec = _section_points(P, F, origin, normal)
    if sec is None:
        return None
    if max_height is not None:
        sec = sec[frame.height(sec) < max_height]
        if len(sec) < 3:
            return None
    e1 = _unit(np.cross(normal, frame.up)) if abs(normal @ frame.up) < 0.99 else frame.axis
    e2 = np.cross(normal, e1)
    uv = np.c_[(sec - origin) @ e1, (sec - origin) @ e2]
    return _hull_perimeter(uv)


def _hull_perimeter(uv: np.ndarray) -> float:
    """Perimeter of the 2D convex hull (Andrew's monotone chain): what a tape measure follows."""
    pts = np.unique(np.round(uv, 12), axis=0)
    if len(pts) < 3:
        return 0.0
    def half(points):
        h = []
        for p in points:
            while len(h) >= 2 and _cross2(h[-2], h[-1], p) <= 0:
                h.pop()
            h.append(p)
        return h
    lower, upper = half(pts), half(pts[::-1])
    hull = np.array(lower[:-1] + upper[:-1])
    return float(np.sum(np.linalg.norm(hull - np.roll(hull, -1, axis=0), axis=1)))


def _cross2(o, a, b):
    return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])


def _spacing(P):
    """Typical sampling gap: median distance to the 6th nearest point (near-duplicates don't count)."""
    from scipy.spatial import cKDTree
    sample = P[:: max(1, len(P) // 2000)]
    d, _ = cKDTree(P).query(sample, k=min(7, len(P)))
    return float(np.median(d[:, -1]))


def _unit(v):
    n = np.linalg.norm(v)
    return v / n if n > 0 else v
