"""A bare point cloud cut short at the toes or the heel: its end is a wall, not a cap.

A foot's ends are round: the points within a few spacings of a cloud's extreme along the foot's
long axis face along that axis (the toe tips, the back of the heel). A scanner's field of view,
or a platform the foot overhangs, cuts the foot square off instead, and the cloud then ends in
the walls of the section, facing across the axis. There its last ring of points stands for a
mesh's open edge (core.open_edge): the pairs onto it are dropped and the template past it is
left out of the fit, as for a mesh cut the same way. Without it the template past the cut
paired with the last ring and was pulled in (2 cm off the toes of ten clouds: the big toe's
tip 15 mm off; docs/method-notes.md, "A cloud cut short at one end").

Told apart at the rigid pose on both footbench suites' clouds and the standard suite's meshes
given as bare vertices (docs/method-notes.md, "An end that is a wall"): an end reads as cut
where ten or more of its wall's points have nothing ahead of them (whole ends mostly under 10,
up to 37 on a dense cloud with outliers; cut ends mostly 15-150) and half its points face across
(whole ends 0.02-0.50, 2 cm off the toes 0.33-0.87), in the band behind its extreme along the
axis or along the plane those points fix (the template's axis leans off a section square to the
foot; whole ends with ten such points read at most 0.46 either way). A random cloud's normals
can scatter enough to hide a wall: there an end whose last band spans across the foot like a
section does (_section_span; on smooth clouds only; "A section's span"). No whole cloud of either
suite reads as cut.
"""
from __future__ import annotations

import numpy as np

SURFACE_REACH = 2.5   # a point whose farthest of its k neighbours lies this many times farther
                      # than the cloud's median is not on the surface (an outlier: an end must not
                      # be read off those); a border's half-disc reaches ~1.4 times as far
BAND = 3.0            # spacings behind the surface's extreme along the axis: the end's points
MIN_BAND = 10         # an end of fewer points tells nothing
WALL_COS = 0.5        # a point whose normal is within 60 degrees of square to the axis faces across
WALL_SHARE = 0.5      # an end with this share of its points facing across is a cut
RING_DEPTH = 8.0      # spacings behind the extreme that a cut's last ring may reach (a ring on a
                      # section a few degrees off square to the template's axis)
AHEAD_COS = 0.5       # a wall point with none of its neighbours within 60 degrees of the way to the
                      # end (along its tangent plane) is on the last ring: its neighbours along the
                      # ring lie across that way, an inner point's ahead of it too
MIN_SEEDS = 10        # a cut's end has at least this many (whole ends: 0-12, mostly under 10, on
                      # a dense 30k-point cloud with outliers; cut ends 15-150)
MIN_RING = 8          # ring points that fix the cut's plane (fewer: the plane as it was)
PLANE_TILT = 0.87     # a plane fitted further than 30 degrees from square to the axis is not a cut's
RING_BAND = 1.5       # spacings: the points this close to the cut's plane (or past it) are its ring,
RING_COS = 0.8        # where not facing along the axis (a whole toe's tip just behind the plane),
AHEAD_M = 0.5         # or with no neighbour this far beyond them across the plane (spacings)
SECTION_SPAN = 0.4    # an end whose band spreads across its plane this share of the cloud's width
                      # is a section, wall or not (3 cm off the toes of random clouds 0.41-0.57;
                      # whole ends with MIN_RING or more seeds at most 0.32) ...
SPAN_TILT = 0.93      # ... where its plane is within 21 degrees of square to the axis ...
SPAN_ROUGH = 0.4      # ... and the cloud this smooth (_roughness: clean clouds 0.20-0.24, 3 mm of
                      # noise on a 26 cm foot 0.60-0.64)


def _surface(points, neighbours):
    """Per point: on the surface, not an outlier (its k neighbours within SURFACE_REACH times
    the cloud's median reach)."""
    reach = np.linalg.norm(points[neighbours[:, -1]] - points, axis=1)
    return reach < SURFACE_REACH * np.median(reach)


def end_walls(points, normals, neighbours, spacing, axis, surface=None):
    """{sign: (the end's band of points, the share of them facing across the axis, the end's
    height along sign x axis)} for both ends of the cloud along axis; an end of fewer than
    MIN_BAND surface points is left out. The end is the MIN_BAND-th farthest surface point, so
    that a few stray points near the surface do not make it."""
    surface = _surface(points, neighbours) if surface is None else surface
    h = points[surface] @ axis
    idx = np.flatnonzero(surface)
    out = {}
    if len(idx) < MIN_BAND:
        return out
    across = np.abs(normals[idx] @ axis) < WALL_COS
    for sign in (1.0, -1.0):
        hs = sign * h
        top = np.partition(hs, len(hs) - MIN_BAND)[len(hs) - MIN_BAND]
        band = hs > top - BAND * spacing
        if band.sum() >= MIN_BAND:
            out[sign] = (idx[band], float(across[band].mean()), float(top))
    return out


def cut_ends(points: np.ndarray, normals: np.ndarray, neighbours: np.ndarray, spacing: float,
             axis: np.ndarray) -> tuple[np.ndarray, list[float]] | None:
    """(per point: on the last ring of an end cut square off, [the sign of each such end along
    axis]), or None where both ends are round. normals: unit, sides arbitrary; neighbours:
    each point's k nearest (itself first), as core.cloud_border.CloudBorder holds them; axis:
    the foot's long axis (the template's principal axis at the rigid pose; its footprint's
    axis was tried, docs/method-notes.md)."""
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    surface = _surface(points, neighbours)
    h = points @ axis
    across = np.abs(normals @ axis) < WALL_COS
    ring = np.zeros(len(points), bool)
    ends = []
    rough = None
    for sign, (_, wall, top) in end_walls(points, normals, neighbours, spacing, axis, surface).items():
        hs = sign * h
        cand = np.flatnonzero(surface & across & (hs > top - RING_DEPTH * spacing))
        n = normals[cand]
        u = sign * (axis - (n @ axis)[:, None] * n)          # towards the end, along the surface
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        r = points[neighbours[cand, 1:]] - points[cand, None, :]
        ahead = np.einsum("ikj,ij->ik", r, u) > AHEAD_COS * np.linalg.norm(r, axis=2)
        last = cand[~ahead.any(axis=1)]
        if len(last) < MIN_RING:
            continue
        # the points ahead-free are some of the ring (a jagged ring's points have a neighbour a
        # little ahead) and a few inner points of a random cloud's sparser patches; the cut is a
        # plane, which the ring's fix, and the ring is the wall along it. An end whose band
        # across the axis is not half wall may still be one along that plane
        c, m, own = _cut_plane(points, last, spacing, sign * axis)
        g = (points - c) @ m
        band = _plane_band(g, surface, spacing)
        walled = len(last) >= MIN_SEEDS and (wall >= WALL_SHARE or _plane_wall_share(band, across) >= WALL_SHARE)
        if not walled:
            # a random cloud's normals scatter, so its wall can read as round; but a round end's
            # last few spacings are one toe's or the heel's cap, and a section spans the foot.
            # Only where the seeds can fix a plane: a section near square to the axis, on a
            # smooth cloud (a noisy one's seeds are its noise, their plane tilts at random, and
            # a band along a tilted plane spans a round end too)
            if not own or m @ (sign * axis) < SPAN_TILT or _section_span(
                    points, band, m, surface, axis) < SECTION_SPAN:
                continue
            rough = _roughness(points, normals, neighbours, spacing) if rough is None else rough
            if rough > SPAN_ROUGH:
                continue
        on = np.flatnonzero(surface & (g > -RING_BAND * spacing))
        # the wall along the plane, and where the cut passes through a toe's round tip (facing
        # along the axis) the points with nothing beyond them (a whole tip just behind the
        # plane has its own apex ahead of the rest)
        beyond = np.einsum("ikj,j->ik", points[neighbours[on, 1:]] - points[on, None, :], m).max(axis=1)
        ring[on[(np.abs(normals[on] @ axis) < RING_COS) | (beyond < AHEAD_M * spacing)]] = True
        ends.append(sign)
    return (ring, ends) if ends and ring.any() else None


def _cut_plane(points, last, spacing, end):
    """(a point on, the unit normal towards the end of, whether the points fixed it) the plane a
    cut's ring points fix: fitted twice, the second time on those within RING_BAND spacings of
    the first; square to the axis (end: the axis, signed towards the end) where fewer than
    MIN_RING or tilted past PLANE_TILT."""
    m = end
    for _ in range(2):
        c = points[last].mean(axis=0)
        if len(last) >= MIN_RING:
            w = np.linalg.svd(points[last] - c, full_matrices=False)[2][2]
            w = w if w @ end > 0 else -w
            m = w if w @ end >= PLANE_TILT else end
        last = last[(points[last] - c) @ m > -RING_BAND * spacing]
    return c, m, m is not end


def _roughness(points, normals, neighbours, spacing):
    """The median distance of a point's neighbours from its tangent plane, in spacings."""
    d = np.einsum("ikj,ij->ik", points[neighbours[:, 1:]] - points[:, None, :], normals)
    return float(np.median(np.abs(d))) / spacing


def _plane_band(g, surface, spacing):
    """The surface points within BAND spacings behind the end's extreme along the ring's plane
    (g: each point's height along the plane's normal; the extreme its MIN_BAND-th highest), or
    None where fewer than MIN_BAND."""
    gs = g[surface]
    if len(gs) < MIN_BAND:
        return None
    top = np.partition(gs, len(gs) - MIN_BAND)[len(gs) - MIN_BAND]
    band = surface & (g > top - BAND * spacing)
    return band if band.sum() >= MIN_BAND else None


def _section_span(points, band, m, surface, axis):
    """How far the end's band along the ring's plane (_plane_band; normal m) spreads across that
    plane, over the whole cloud's width across the axis (each their longest extent)."""
    if band is None:
        return 0.0
    return _longest_extent(points[band], m) / _longest_extent(points[surface], axis)


def _longest_extent(P, normal):
    """P's extent along its principal direction square to the unit vector normal."""
    Q = P - P.mean(axis=0)
    Q = Q - np.outer(Q @ normal, normal)
    return float(np.ptp(Q @ np.linalg.svd(Q, full_matrices=False)[2][0]))


def _plane_wall_share(band, across):
    """The share of the end's band along the ring's plane (_plane_band) that faces across the
    axis. The template's axis at the rigid pose leans 12-22 degrees off a section square to the
    foot, so the band along the axis can hold one corner of the ring and the round surface behind
    it (3 cm off the toes of 20 random clouds: 0.17-0.45 in the 8 missed); along the plane it holds
    the wall (docs/method-notes.md, "An end that is a wall")."""
    return 0.0 if band is None else float(across[band].mean())
