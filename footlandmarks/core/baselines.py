"""Baselines from the paper's comparison, in the same core: non-rigid CPD.

(Scaled rigid ICP lives in rigid.py; the bench drives both.)

Non-rigid CPD (Myronenko and Song 2010, section 6, "motion coherence"): the
template moves by a displacement field v(z) = sum_m G(z, y_m) w_m with a
Gaussian kernel G of width beta, regularised by lambda; EM as in rigid CPD.

Honest about its shortcut: the EM runs on a subsample of the template (M
points) and of the target (N points) so that the dense M x N posterior stays
cheap; because v is a field defined everywhere, the full template and the
landmarks are then moved by evaluating v at their own positions. With
M = N = all points this is the full method.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from .gmm import posterior, sqdist


@dataclass
class GRBFField:
    """v(z) = sum_m exp(-|z - y_m|^2 / 2 beta^2) w_m, in the frame it was fitted in."""

    centres: np.ndarray
    weights: np.ndarray
    beta: float

    def __call__(self, Z: np.ndarray) -> np.ndarray:
        out = np.empty_like(np.asarray(Z, float))
        for a in range(0, len(Z), 4096):      # bounded memory for a 44k template
            G = np.exp(-sqdist(Z[a:a + 4096], self.centres) / (2.0 * self.beta ** 2))
            out[a:a + 4096] = G @ self.weights
        return out


def cpd_nonrigid(X: np.ndarray, Y: np.ndarray, beta: float = 2.0, lam: float = 3.0, w: float = 0.1,
                 max_iter: int = 100, tol: float = 1e-5):
    """Non-rigid CPD moving Y onto X (both already rigidly aligned).

    beta and lam are in the frame where the target has unit RMS radius (as in
    Myronenko's reference code, which normalises to unit variance).
    Returns (field mapping original-frame points to displacements, iterations).
    """
    X = np.asarray(X, float)
    Y = np.asarray(Y, float)
    c0 = X.mean(axis=0)
    scale = float(np.sqrt(np.mean(np.sum((X - c0) ** 2, axis=1))))
    Xn, Yn = (X - c0) / scale, (Y - c0) / scale
    N, D = Xn.shape
    M = len(Yn)
    G = np.exp(-sqdist(Yn, Yn) / (2.0 * beta ** 2))
    W = np.zeros((M, D))
    TY = Yn.copy()
    sigma2 = float(sqdist(Yn, Xn).sum() / (D * M * N))
    X32 = Xn.astype(np.float32)
    prev = np.inf
    it = 0
    for it in range(1, max_iter + 1):
        P, obj = posterior(TY, X32, sigma2, w)
        P1 = P.sum(axis=1, dtype=np.float64)
        Pt1 = P.sum(axis=0, dtype=np.float64)
        PX = (P @ X32).astype(np.float64)
        Np = float(P1.sum())
        # (G + lam sigma2 d(P1)^-1) W = d(P1)^-1 P X - Y, multiplied through by d(P1)
        A = G * P1[:, None]
        A[np.diag_indices(M)] += lam * sigma2
        W = sla.solve(A, PX - P1[:, None] * Yn, check_finite=False)
        TY = Yn + G @ W
        xPx = float(Pt1 @ np.sum(Xn * Xn, axis=1))
        yPy = float(P1 @ np.sum(TY * TY, axis=1))
        trPXY = float(np.sum(TY * PX))
        sigma2 = max((xPx - 2.0 * trPXY + yPy) / (Np * D), 1e-10)
        if abs(prev - obj) < tol * max(1.0, abs(obj)):
            break
        prev = obj
    field = GRBFField(Yn, W, beta)

    def displace(Z: np.ndarray) -> np.ndarray:
        return np.asarray(Z, float) + scale * field((np.asarray(Z, float) - c0) / scale)

    return displace, it
