"""Finding the foot in a scan that holds more leg than the template.

A scan with 15 cm or more of leg above the ankle fools the rigid stage: the
template alone, aligned by CPD to foot plus leg, lies along the leg or upside
down (180-300 mm off), and a crop taken from that pose cuts the wrong part.
Giving the template a leg of its own, a tube of points standing on its ankle
opening, makes the likelier pose the true one: the scan's leg then has
something to match. The tube's length must be about the scan's (a 40 cm tube
against a 5 cm leg, or the other way round, fails), so a few lengths are
tried and the one whose fit leaves the fewest unmatched points both ways (the
trimmed symmetric distance) is kept. Only the crop comes from this pose, and
only when what it cuts off is shaped like a leg (leg_like: a second foot
touching the first can pass for one otherwise); the landmarks still come from
the template alone, fitted to what is left.
"""
from __future__ import annotations

import numpy as np

from .geometry import MIRROR, even_subsample, normalizing_similarity, plane_basis
from .rigid import symmetric_fit_score

LEG_LENGTHS = (0.25, 0.5, 1.0, 1.5)   # tube lengths tried, in template lengths (~6-40 cm)
LEG_POINTS = 3000                     # template points (an even subset) in the legged template
LEG_WIDTH = 2.0                       # a leg's slices stay within this many ankle radii (legs of
                                      # 15-60 cm, upright or tilted 30 deg: 0.36-0.66, the template's
                                      # rounded top measuring wide; a calf is ~1.6 ankles wide; a
                                      # second foot beside the first: 3.3)
RIM_BAND = 0.03                       # the ankle opening: template points this close (template
                                      # lengths) to its top


def ankle(V: np.ndarray, up: np.ndarray):
    """(centre on the top, radius, number of points) of the template's ankle opening: its
    points within RIM_BAND of its top along up."""
    h = V @ up
    top = float(h.max())
    rim = V[h > top - RIM_BAND]
    c = rim.mean(axis=0) - (rim.mean(axis=0) @ up - top) * up
    return c, float(np.median(np.linalg.norm(_across(rim - c, up), axis=1))), len(rim)


def _across(D, up):
    return D - np.outer(D @ up, up)


def leg_like(P: np.ndarray, up: np.ndarray, radius: float, slices: int = 8) -> bool:
    """Whether P (points above a foot) is shaped like a leg along up: in slices across up,
    the points stay within LEG_WIDTH ankle radii of the slice's centre (a leg, upright or
    tilted, is a tube about as wide as the ankle; a second foot lying beside the first,
    taken for a leg by a template stood on its side, spans a foot's length)."""
    h = P @ up
    edges = np.linspace(h.min(), h.max(), slices + 1)
    spread = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        Q = P[(h >= lo) & (h <= hi)]
        if len(Q) >= 20:
            spread.append(np.percentile(np.linalg.norm(_across(Q - Q.mean(axis=0), up), axis=1), 90))
    return bool(spread) and float(np.median(spread)) <= LEG_WIDTH * radius


def with_leg(V: np.ndarray, up: np.ndarray, length: float, rng: np.random.Generator) -> np.ndarray:
    """V (template points, normalised to unit length) with a tube of `length` standing on its
    top, as densely sampled as V's own wall just below the top (so an even subset of the
    legged template weighs the tube by its area, like the scan's leg)."""
    c, r, n_rim = ankle(V, up)
    a, b = plane_basis(up)
    n = int(n_rim * length / RIM_BAND)
    th, z = rng.uniform(0.0, 2.0 * np.pi, n), rng.uniform(0.0, length, n)
    return np.vstack([V, c + r * (np.outer(np.cos(th), a) + np.outer(np.sin(th), b)) + np.outer(z, up)])


def above_with_leg(Xn: np.ndarray, Vn: np.ndarray, up: np.ndarray, margin: float, rigid, rng):
    """Which of the scan points Xn (normalised) lie more than `margin` (template lengths) above
    the template's top, in the pose found for the template given a leg; None if none do.

    Vn: the template normalised to unit length; up: its up direction;
    rigid(Xn, Yn) -> (T Yn -> Xn, mirrored?): the rigid stage to use.
    """
    Vs = Vn[even_subsample(Vn, LEG_POINTS, rng)]
    best = None
    for length in LEG_LENGTHS:
        legged = with_leg(Vs, up, length, rng)
        nl = normalizing_similarity(legged)      # its length is foot plus leg, like the scan's
        Ln = nl.apply(legged)
        T, mirrored = rigid(Xn, Ln)
        M = MIRROR if mirrored else np.eye(3)
        score = symmetric_fit_score(T.apply(Ln @ M.T), Xn)
        if best is None or score < best[0]:
            best = (score, T, M, nl)
    _, T, M, nl = best
    Xw = T.inverse().apply(Xn) @ M           # the scan in the legged template's own frame
    top = float(np.max(nl.apply(Vs) @ up))
    above = Xw @ up > top + margin * nl.s
    if not above.any() or not leg_like(Xw[above], up, ankle(nl.apply(Vs), up)[1]):
        return None
    return above
