"""The template's narrow gaps: the vertices a ball of a given radius cannot touch from outside.

Between the toes (most between the big toe and the second) and in the creases under them
the template's surface folds into gaps a few millimetres wide. Scanners rarely see into
them, and their surface reconstruction bridges them with a skin (webbed toes); pulled onto
that skin, the template's gap walls drag the toes with them (standard case_011 webbed by an
8 mm closing: 1.87 -> 4.39 mm). Pairing with nothing (neither their own pairs nor the pulls
of the scan points closest to them), the gaps follow the toes around them, which place them
as well where the scan does show them (docs/method-notes.md, "Webbed toes").

A surface point lies in a gap where a ball tangent to it from outside holds other surface:
the points a rolling ball of that radius cannot touch, those morphological closing with it
bridges.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .partial import principal_coordinates

PENETRATION = 0.15       # the ball must take in other surface by this share of its radius: a
                         # mesh's vertex normals tilt by some degrees, and a neighbour one
                         # spacing away then sits a little inside the ball on flat surface


def narrow_gaps(V: np.ndarray, N: np.ndarray, radius: float, at: np.ndarray | None = None) -> np.ndarray:
    """Per vertex of V (outward unit normals N), or of V[at]: True where a ball of at most
    `radius` touching it from outside holds another vertex of V deeper than PENETRATION x its
    radius (a gap narrower than about 1.85 radius). Balls of a quarter, half, three quarters
    and the whole radius are tried: in a gap much narrower than the ball the far wall only
    grazes the big ball's inside (its nearest point lies the gap's width in), a small ball's
    it fills."""
    tree = cKDTree(V, balanced_tree=False)
    P, M = (V, N) if at is None else (V[at], N[at])
    out = np.zeros(len(P), bool)
    for share in (0.25, 0.5, 0.75, 1.0):
        r = share * radius
        # only whether a vertex lies that deep in: a bounded query stops at the bound
        out |= np.isfinite(tree.query(P + r * M, distance_upper_bound=r * (1.0 - PENETRATION))[0])
    return out


def template_length(V: np.ndarray) -> float:
    """The template's extent along its longest principal axis (heel to toe for a foot)."""
    return float(np.ptp(principal_coordinates(V)[:, 0]))
