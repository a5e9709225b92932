"""The Gaussian-mixture E-step shared by rigid, affine and non-rigid CPD.

P[m, n] = exp(-|x_n - y_m|^2 / 2 s2) / (sum_k exp(-|x_n - y_k|^2 / 2 s2) + c),
c = (2 pi s2)^(D/2) w / (1 - w) M / N  (the uniform outlier component).
Each column is scaled by its smallest distance before the exponential, so a
tiny sigma (noise-free data near convergence) neither underflows to 0/0 nor
loses the nearest match. The M x N kernel is float32: it halves the cost, and
every sum over it is taken in float64.

No entry is ever a denormal float32 (below 1.2e-38): x86 handles those in
microcode, 10-20x slower per operation, and as sigma shrinks a few percent of
the kernel fell there, which made the rigid stage's E-steps 2x slower. So the
exponent is floored at EXP_FLOOR (a weight of 4e-18 against the nearest
component's 1), and a column whose largest posterior would be below 1e-12 (a
scan point far from every template point, taken by the outlier term) is set to
zero instead of scaled into the denormals; products with coordinates then stay
normal too. Either changes a posterior by less than 1e-12.
"""
from __future__ import annotations

import numpy as np

EXP_FLOOR = np.float32(-40.0)
_TINY_SCALE = 1e-12


def sqdist(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """|a_i - b_j|^2 for all pairs, clipped at 0 (rounding), dtype of A @ B.T.

    A may be a stack (S, M, D): then (S, M, N), one block per A[s]."""
    d = A @ B.T
    d *= -2.0
    d += _squared_norms(A)[..., None]
    d += _squared_norms(B)[None, :]
    np.maximum(d, d.dtype.type(0.0), out=d)      # a scalar of d's type: numpy's fast path
    return d


def _squared_norms(A):
    """(A * A).sum(-1) for D = 3 columns, summed in the same order, without numpy's slow
    reduction over a length-3 axis (it was a quarter of a small CPD's E-step)."""
    if A.shape[-1] != 3:
        return (A * A).sum(-1)
    x, y, z = A[..., 0], A[..., 1], A[..., 2]
    return x * x + y * y + z * z


def posterior(TY: np.ndarray, X32: np.ndarray, sigma2, w: float):
    """(P as float32 M x N, negative log-likelihood per target point incl. the sigma term).

    TY may be a stack (S, M, D) of moving sets with sigma2 an (S,) array, one mixture each
    (several CPD starts in one pass): then P is (S, M, N) and the likelihoods an (S,) array.
    Every entry is computed as the unstacked call would."""
    M, D = TY.shape[-2:]
    N = len(X32)
    stacked = TY.ndim == 3
    s2 = np.asarray(sigma2, float)[:, None] if stacked else float(sigma2)
    P = sqdist(TY.astype(np.float32), X32)
    dmin = P.min(axis=-2).astype(np.float64)
    P -= dmin.astype(np.float32)[..., None, :]
    P *= (-0.5 / s2).astype(np.float32)[:, :, None] if stacked else np.float32(-0.5 / s2)
    np.maximum(P, EXP_FLOOR, out=P)
    np.exp(P, out=P)
    log_c = (D / 2.0) * np.log(2.0 * np.pi * s2) + np.log(w / (1.0 - w) * M / N) if w > 0 else -np.inf
    # den_n = sum_m exp(-(d - dmin)/2s2) + c exp(dmin / 2 s2)   (everything times exp(dmin/2s2))
    shifted_c = np.exp(np.minimum(log_c + dmin / (2.0 * s2), 700.0)) if w > 0 else 0.0
    den = P.sum(axis=-2, dtype=np.float64) + shifted_c
    scale = 1.0 / den
    scale[scale < _TINY_SCALE] = 0.0
    P *= scale.astype(np.float32)[..., None, :]
    log_s2 = np.log(s2[:, 0]) if stacked else np.log(s2)
    nll = np.sum(dmin / (2.0 * s2) - np.log(den), axis=-1) / N + D / 2.0 * log_s2
    return P, (nll if stacked else float(nll))
