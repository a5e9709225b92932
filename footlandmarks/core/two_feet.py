"""Two feet in one scan: which points are which foot, and which foot to keep.

Two feet apart are separate parts (scan_cleanup.two_parts); two that touch are one part,
and one template registered onto both comes out stretched over them (diagnostics.stretch:
1.5-3x along one axis, clean feet 0.70-1.29). For such a fit predict_landmarks asks
`touching_feet` for a cut. Either way `one_foot_of_two` registers each foot and keeps one
when both fit like feet.

The cut is the spectral one: the Fiedler vector (second eigenvector of the normalised
Laplacian) of the scan's k-nearest-neighbour graph, swept for the split of lowest
conductance. Two feet joined at a contact patch are two dense blobs with few edges between;
the sweep finds that neck, putting 96-99.8 % of the points on their own foot's side (the
rest lie at the contact). A single foot has no neck and is cut across or along its length,
so the sides must look like two feet: each about as long as the other and elongated
(touching pairs 0.87-1.00 and 1.80-2.28; the 40 standard single feet: 7 pass, their
squatter sides 1.10-1.68). What decides is the registration: each side must fit like a foot,
and the two fits together must lie much closer to the scan than the one stretched fit
(touching pairs 0.33-0.69 of its distance, the seven single feet cut in two 0.94-1.00).
"""
from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix, diags, identity
from scipy.sparse.csgraph import connected_components
from scipy.sparse.linalg import ArpackError, ArpackNoConvergence, eigsh
from scipy.spatial import cKDTree

from .diagnostics import STRETCH_LIMITS
from .partial import principal_extents
from .rigid import symmetric_fit_score
from .scan_cleanup import floor_warning

SPLIT_STRETCH = (0.65, 1.35)  # a fit stretched beyond this tries the cut, and each foot's fit must
                              # stay inside it (feet: 0.70-1.29 on both suites and the real scans;
                              # one template over two touching feet 1.46-3x; warned beyond
                              # diagnostics.STRETCH_LIMITS)
REFIT_MOVED = 0.005           # the kept foot is fitted again when the nearer-template test moves
                              # more than this share of its points
TWO_FEET_GAIN = 0.8           # the two feet's fits, together, against the whole fit: mean distance
                              # between fit and scan both ways (touching pairs 0.33-0.69; a single
                              # foot's halves 0.94-1.00)
TWO_FEET_WARNING = "the scan held two feet"
SPLIT_POINTS = 1500           # the graph is built on a stride subset of this many points
SPLIT_NEIGHBORS = 10
PART_SHARE = (0.3, 0.7)       # each foot holds this share of the points, at least / at most
PART_LENGTHS = 0.75           # the shorter part is at least this long against the longer
PART_ELONGATION = 1.5         # each part's length / width (feet 1.80-2.28; a foot's halves 1.10-1.68)


def stretched(singular_values, limits=STRETCH_LIMITS) -> bool:
    """Whether a fit's overall stretch (diagnostics.stretch) leaves `limits`."""
    return singular_values is not None and not (
        limits[0] <= float(np.min(singular_values)) <= float(np.max(singular_values)) <= limits[1])


def one_foot_of_two(X: np.ndarray, floor_kept: np.ndarray | None, opts, register, whole=None,
                    labels=None, both=False):
    """The Result for one foot when the scan X holds two, else None; both=True: the two
    Results, [the one asked for, the other] (as with other_foot toggled), from the same fits.

    Two touching feet (whole: the Result of the one template stretched over all of X): cut
    where they touch (touching_feet). Two feet apart (labels: 0/1 per point of X less its
    floor, from scan_cleanup.two_parts): those parts. floor_kept: mask of X without its floor (None: no
    floor). register(indices into X, options, step name) -> Result registers those points,
    its scan_kept over all of X. Each foot is registered with side="auto" and must fit like
    one foot (inside SPLIT_STRETCH), and a cut's two fits together must lie much closer to
    the scan than the whole fit did (TWO_FEET_GAIN: a single foot's halves fit like feet
    too). Kept: the foot on the side asked for (the template's own unless side="mirrored";
    of two same-side feet the better fit), or the other one with opts.other_foot;
    the points near the contact go to the foot whose fitted template is nearer, and the
    kept foot is fitted again when that moved more than REFIT_MOVED of its points, or with
    the caller's side when that was fixed (that side is the picked foot's: the other foot,
    other_foot=True, keeps the side its own fit found). Two or three more registrations, on
    such scans only (one or two more for the second foot with both=True)."""
    kept = np.arange(len(X)) if floor_kept is None else np.flatnonzero(floor_kept)
    if labels is None:
        labels = touching_feet(X[kept])
        if labels is None:
            return None
    parts = [kept[labels == j] for j in (0, 1)]
    fits = [register(idx, opts.replace(side="auto"), f"{j + 1}/2") for j, idx in enumerate(parts)]
    if any(stretched(f.stretch, SPLIT_STRETCH) for f in fits):
        return None                        # not two feet after all
    if whole is not None:
        both_fits = np.vstack([f.deformed_vertices for f in fits])
        tree = cKDTree(X[kept])            # one scan tree for both scores
        if (symmetric_fit_score(both_fits, X[kept], trim=1.0, tree_x=tree) > TWO_FEET_GAIN
                * symmetric_fit_score(whole.deformed_vertices, X[kept], trim=1.0, tree_x=tree)):
            return None
    wanted = "mirrored" if opts.side == "mirrored" else "same"
    match = [j for j, f in enumerate(fits) if f.side == wanted]
    j = match[0] if len(match) == 1 else int(np.argmin([f.fit_residual for f in fits]))
    # a cut leaves 0.2-8 % of the points near the contact on the wrong side; the fitted
    # feet tell better whose they are (mean over 30 pairs 3.70 -> 3.14 mm)
    nearer = np.argmin(np.stack([cKDTree(f.deformed_vertices).query(X[kept])[0] for f in fits]), axis=0)
    feet = []
    for other in ((opts.other_foot, not opts.other_foot) if both else (opts.other_foot,)):
        k = 1 - j if other else j
        feet.append(_one_foot(X, kept[nearer == k], parts[k], fits[k], opts.replace(other_foot=other),
                              register, floor_kept, whole is not None))
    return feet if both else feet[0]


def _one_foot(X, mine, part, fit, opts, register, floor_kept, touching):
    """The Result for the foot of `part` (fit: its first registration), its points `mine` as
    the nearer-template test gives them; opts.other_foot: it is the foot not asked for."""
    # a side the caller fixed is the side of the foot it picks; the other foot (other_foot)
    # keeps the side its own fit found (forcing the caller's on it gave it mirrored landmarks)
    own_side = opts.side != "auto" and not opts.other_foot
    ask = opts.replace(side=fit.side) if opts.side != "auto" and opts.other_foot else opts
    if own_side or len(np.setxor1d(mine, part)) > REFIT_MOVED * len(part):
        why = "side as asked" if own_side else "contact refined"
        chosen = register(mine, ask, f"again, {why}")
    else:
        chosen, mine = fit, part
    chosen.feet_in_scan = 2
    which = (f"the {chosen.target_side} foot" if chosen.target_side else
             "the foot on the template's side" if chosen.side == "same" else "the mirrored foot")
    how = "touching each other: they were cut apart where they touch" if touching else "apart"
    chosen.warnings.insert(0, f"{TWO_FEET_WARNING} {how}; the landmarks are for {which} "
                              f"({len(mine)} of {len(X)} points), the other was left out "
                              f"(other_foot={not opts.other_foot}, in Blender \"Other Foot\" "
                              f"{'off' if opts.other_foot else 'on'}, gives that one)")
    if floor_kept is not None:             # left out before the cut: the feet's fits never saw it
        chosen.warnings.insert(1, floor_warning(1.0 - float(floor_kept.mean())))
    return chosen


def touching_feet(X: np.ndarray) -> np.ndarray | None:
    """A 0/1 label per point of X when X looks like two feet side by side, joined where they
    touch; None when it does not (or is too small to tell)."""
    stride = max(1, len(X) // SPLIT_POINTS)
    P = X[::stride]
    if len(P) < 200:
        return None
    k = min(SPLIT_NEIGHBORS, len(P) - 1)
    _, nb = cKDTree(P).query(P, k=k + 1)
    n = len(P)
    W = coo_matrix((np.ones(n * k), (np.repeat(np.arange(n), k), nb[:, 1:].ravel())), shape=(n, n))
    W = ((W + W.T) > 0).astype(float).tocsr()
    # stray points form components of their own (eigenvalue 0): work on the largest one
    _, comp = connected_components(W, directed=False)
    main = np.flatnonzero(comp == np.argmax(np.bincount(comp)))
    if len(main) < 0.9 * n:
        return None
    W = W[main][:, main]
    side = _fiedler_cut(W)
    if side is None:
        return None
    labels = np.full(n, -1)                # -1: a stray point, off the main component
    labels[main] = side
    parts = [P[labels == j] for j in (0, 1)]
    share = len(parts[0]) / (len(parts[0]) + len(parts[1]))
    if not PART_SHARE[0] <= share <= PART_SHARE[1]:
        return None
    ext = [principal_extents(Q) for Q in parts]
    lengths = sorted(e[0] for e in ext)
    if lengths[0] < PART_LENGTHS * lengths[1] or min(e[0] / e[1] for e in ext) < PART_ELONGATION:
        return None
    # every point of X as its nearest graph point's side (stray points: their nearest labelled one)
    good = labels >= 0
    return labels[good][cKDTree(P[good]).query(X)[1]]


def _fiedler_cut(W) -> np.ndarray | None:
    """0/1 per node: the lowest-conductance sweep cut along the Fiedler vector of W."""
    n = W.shape[0]
    deg = np.asarray(W.sum(axis=1)).ravel()
    Dm = diags(1.0 / np.sqrt(deg))
    L = (identity(n) - Dm @ W @ Dm).tocsc()
    try:
        # shift-invert just below 0 (L is positive semi-definite): the two smallest, fast
        vals, vecs = eigsh(L, k=2, sigma=-1e-3, which="LM")
    except (ArpackNoConvergence, ArpackError, RuntimeError):
        return None
    f = Dm @ vecs[:, np.argsort(vals)[1]]
    order = np.argsort(f, kind="stable")
    pos = np.empty(n, int)
    pos[order] = np.arange(n)
    # cut(m) = edges with one end among the first m of the order: edge (i, j) is cut for
    # min(pos) < m <= max(pos)
    E = coo_matrix(W)
    upper = E.row < E.col
    lo = np.minimum(pos[E.row[upper]], pos[E.col[upper]])
    hi = np.maximum(pos[E.row[upper]], pos[E.col[upper]])
    cut = np.cumsum(np.bincount(lo + 1, minlength=n + 1) - np.bincount(hi + 1, minlength=n + 1))[1:n]
    vol = np.cumsum(deg[order])[:-1]
    cond = cut / np.minimum(vol, deg.sum() - vol)
    m = np.arange(1, n)
    ok = (m >= PART_SHARE[0] * n) & (m <= PART_SHARE[1] * n)
    if not ok.any():
        return None
    best = m[ok][np.argmin(cond[ok])]
    return (pos >= best).astype(int)
