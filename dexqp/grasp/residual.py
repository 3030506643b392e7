"""The paper's residual E(T) (section 2.2) in a canonical basis, and its derivatives.

The paper: "If we represent the six dimensional sub-space representing the forces and
moments that this contact can transmit to the object by a set of n orthogonal 6-D basis
vectors, then we may express the error of this system relative to the task as"

    E = T - sum_i MAG_i b_i,   MAG_i = min(T . b_i, M+_i) if T . b_i > 0 else max(T . b_i, M-_i)

with ``M+-_i`` "the positive or negative sense magnitude produced by the contact system
along the i-th basis vector". dexqp takes ``M+_b = h(b)`` and ``M-_b = -h(-b)`` (the
support function of :mod:`dexqp.grasp.wrench_set`, so ``M- <= 0 <= M+`` and ``MAG_b =
clip(T . b, M-_b, M+_b)``) and this basis (docs/definitions.md, "The paper's residual"):

**Canonical basis.** With S = span{w_ij} of rank r, P its orthogonal projector (6, 6) and
J the r coordinate axes that span S best (the r-subset maximising ``det P_JJ``, the first
in lexicographic order on a tie), the basis is

    B = P_J (P_JJ)^(-1/2)                                              (6, r), columns b_i

(``P_J`` the columns J of P, ``P_JJ`` its rows and columns J): the orthonormal basis of S
closest to the axes J, ``argmin |B - E_J|_F`` over orthonormal bases of S (orthogonal
Procrustes: ``B = Q polar(Q^T E_J)`` for any orthonormal Q of S, which is the formula).
It depends on S alone, not on the SVD, and is continuous in the sites while r and J stay
the same. At full rank P = I, J = all six and B = I: E reduces to the per-axis
deficiencies, ``E(T+) = delta+`` and ``E(T-) = -delta-`` for ``T+ = t+`` and ``T- =
-t-`` (:func:`paper_residual`; tested).

**Decomposition.** Since ``MAG_b = clip(T . b, M-_b, M+_b)`` and the b_i are orthonormal
in S,

    E(T) = (I - P) T + sum_b e_b b,      e_b = [T . b - h(b)]_+ - [-T . b - h(-b)]_+
    |E(T)|^2 = |(I - P) T|^2 + sum_b sum_(sigma = +-1) [sigma T . b - h(sigma b)]_+^2

the part of T outside the span plus a deficiency along each +-b with target ``sigma T .
b`` (at most one sense of each b is nonzero). The step QP models the second part as
:class:`dexqp.planning.terms.PaperResidual`'s slack rows, the first as least squares.

**Derivatives** with respect to site i's tangent coordinates s_i (du, dv) [m], on the
smooth piece where r, J, the branch of every MAG and every active edge stay the same
(the kinks of MAG, as the deficiency's): with ``A = W.reshape(N, 6) = U S V^T``, ``M^+ =
V_r S_r^-1 U_r^T`` and ``dA`` the rows of site i's ``dW``,

    dP   = X + X^T,   X = (I - P) dA^T (M^+)^T                      (the projector's)
    dB   = dP_J Y + P_J dY,   Y = (P_JJ)^(-1/2),   dY = V (V^T dP_JJ V o G) V^T
           G_ab = -1 / (sqrt(l_a l_b) (sqrt(l_a) + sqrt(l_b)))       (P_JJ = V diag(l) V^T)
    dh(b) = sum_k [h_k(b) > 0] (db . w_k,a_k + b . dw_k,a_k)         (dw only of site i)

and ``dE = -sum_b (dMAG_b b + MAG_b db)``. Units: E [N], dE [N / m].
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations

import numpy as np

#: singular values below RANK_TOL * max(1, s_max) count as zero (the rank of span{w_ij})
RANK_TOL = 1e-9


@dataclass(frozen=True)
class CanonicalBasis:
    """The canonical orthonormal basis of span{w_ij} (module docstring).

    Attributes:
        B: (6, r) the basis vectors b_i as columns (r the rank; (6, 0) for no wrench).
        axes: (r,) J, the coordinate axis each b_i is paired with (0..5 = Fx..Mz).
        P: (6, 6) the orthogonal projector onto the span.
        U, s, Vt: the rank-r part of the SVD of ``A = W.reshape(N, 6)`` (for derivatives).
        eig, eigvec: the eigendecomposition of ``P_JJ`` (for derivatives).
    """

    B: np.ndarray
    axes: np.ndarray
    P: np.ndarray
    U: np.ndarray
    s: np.ndarray
    Vt: np.ndarray
    eig: np.ndarray
    eigvec: np.ndarray

    @property
    def rank(self) -> int:
        return int(self.B.shape[1])


def best_axes(P: np.ndarray, r: int) -> np.ndarray:
    """J: the r coordinate axes maximising ``det P_JJ`` (the first in lexicographic order
    within a relative 1e-12 of the largest), as an (r,) int array."""
    if r >= 6:
        return np.arange(6)
    best, best_det = None, -np.inf
    for J in combinations(range(6), r):
        d = float(np.linalg.det(P[np.ix_(J, J)]))
        if d > best_det * (1.0 + 1e-12) + 1e-300:
            best, best_det = J, d
    return np.array(best, dtype=int)


def canonical_basis(W: np.ndarray, rank_tol: float = RANK_TOL) -> CanonicalBasis:
    """The canonical basis of span{w_ij} of the primitive wrenches W (n, k, 6)."""
    A = np.asarray(W, dtype=float).reshape(-1, 6)
    if A.size == 0 or not np.any(A):
        empty = (np.zeros((A.shape[0], 0)), np.zeros(0), np.zeros((0, 6)))
        none = (np.zeros(0), np.zeros((0, 0)))
        return CanonicalBasis(np.zeros((6, 0)), np.zeros(0, int), np.zeros((6, 6)), *empty, *none)
    U, s, Vt = np.linalg.svd(A, full_matrices=False)
    r = int(np.sum(s > rank_tol * max(1.0, s[0])))
    U, s, Vt = U[:, :r], s[:r], Vt[:r]
    if r == 6:
        P = np.eye(6)
    else:
        P = Vt.T @ Vt
    J = best_axes(P, r)
    PJJ = P[np.ix_(J, J)]
    lam, V = np.linalg.eigh(0.5 * (PJJ + PJJ.T))
    B = P[:, J] @ (V * lam**-0.5) @ V.T
    if r == 6:
        B = np.eye(6)
    return CanonicalBasis(B, J, P, U, s, Vt, lam, V)


def wrench_basis(W: np.ndarray, rank_tol: float = RANK_TOL) -> np.ndarray:
    """The canonical orthonormal basis of span{w_ij} as rows, (r, 6)
    (:func:`canonical_basis`)."""
    return canonical_basis(W, rank_tol).B.T


def magnitudes(W: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(M+, M-)``, each (r,) [N]: ``M+_b = h(b)``, ``M-_b = -h(-b)`` along the columns of
    B (6, r) (:func:`dexqp.grasp.wrench_set.support`)."""
    proj = np.einsum("dr,nkd->rnk", B, np.asarray(W, dtype=float))  # (r, n, k)
    Mp = np.maximum(proj.max(axis=2), 0.0).sum(axis=1)
    Mm = -np.maximum((-proj).max(axis=2), 0.0).sum(axis=1)
    return Mp, Mm


def paper_residual(W: np.ndarray, T, rank_tol: float = RANK_TOL) -> np.ndarray:
    """The paper's residual ``E(T) = T - sum_b MAG_b b`` (6,) [N] in the canonical basis
    (module docstring; docs/definitions.md)."""
    T = np.asarray(T, dtype=float)
    basis = canonical_basis(W, rank_tol)
    if basis.rank == 0:
        return T.copy()
    B = basis.B
    Mp, Mm = magnitudes(W, B)
    mag = np.clip(B.T @ T, Mm, Mp)
    return T - B @ mag


def projector_derivative(basis: CanonicalBasis, dA: np.ndarray) -> np.ndarray:
    """dP (6, 6) for a change dA (N, 6) of the stacked wrenches at constant rank."""
    if basis.rank == 6 or basis.rank == 0:
        return np.zeros((6, 6))
    Mplus_T = (basis.U / basis.s) @ basis.Vt  # (N, 6): (M^+)^T with M = A^T
    X = (np.eye(6) - basis.P) @ dA.T @ Mplus_T
    return X + X.T


def basis_derivative(basis: CanonicalBasis, dP: np.ndarray) -> np.ndarray:
    """dB (6, r) from dP (module docstring)."""
    J, lam, V = basis.axes, basis.eig, basis.eigvec
    if basis.rank == 6 or basis.rank == 0:
        return np.zeros((6, basis.rank))
    sq = np.sqrt(lam)
    G = -1.0 / (np.outer(sq, sq) * (sq[:, None] + sq[None, :]))
    Y = (V * lam**-0.5) @ V.T
    dY = V @ ((V.T @ dP[np.ix_(J, J)] @ V) * G) @ V.T
    return dP[:, J] @ Y + basis.P[:, J] @ dY


@dataclass(frozen=True)
class ResidualModel:
    """E(T) and its derivatives at one set of sites (module docstring).

    Attributes:
        T: (6,) the task vector [N].
        basis: the :class:`CanonicalBasis`.
        E: (6,) E(T) [N]; dE: (6, n, 2) dE / ds_i [N / m].
        outside: (6,) ``(I - P) T`` [N]; d_outside: (6, n, 2) its derivative [N / m].
        targets: (2r,) ``sigma T . b`` for the directions ``+b_1..+b_r, -b_1..-b_r``;
            d_targets (2r, n, 2) [N / m].
        supports: (2r,) ``h(sigma b)`` [N]; d_supports (2r, n, 2) [N / m] (active pieces).
        directions: (2r, 6) the directions ``sigma b``.
    """

    T: np.ndarray
    basis: CanonicalBasis
    E: np.ndarray
    dE: np.ndarray
    outside: np.ndarray
    d_outside: np.ndarray
    targets: np.ndarray
    d_targets: np.ndarray
    supports: np.ndarray
    d_supports: np.ndarray
    directions: np.ndarray

    @property
    def deficiencies(self) -> np.ndarray:
        """(2r,) ``[sigma T . b - h(sigma b)]_+`` [N]: ``|E|^2 = |outside|^2 + sum of their
        squares``."""
        return np.maximum(0.0, self.targets - self.supports)


def residual_model(W: np.ndarray, dW: np.ndarray, T, rank_tol: float = RANK_TOL):
    """:class:`ResidualModel` of E(T) at the wrenches W (n, k, 6) with their derivatives
    dW (n, k, 6, 2) [N / m] along each site's tangent coordinates."""
    W = np.asarray(W, dtype=float)
    dW = np.asarray(dW, dtype=float)
    T = np.asarray(T, dtype=float)
    n, k = W.shape[:2]
    basis = canonical_basis(W, rank_tol)
    r = basis.rank
    B = basis.B
    Dirs = np.concatenate([B.T, -B.T]) if r else np.zeros((0, 6))  # (2r, 6)
    proj = np.einsum("md,nkd->mnk", Dirs, W)  # (2r, n, k)
    active = proj.argmax(axis=2)  # (2r, n)
    p_act = np.take_along_axis(proj, active[..., None], axis=2)[..., 0]  # (2r, n)
    on = p_act > 0.0
    h = np.where(on, p_act, 0.0).sum(axis=1)  # (2r,)
    Tb = B.T @ T
    tau = np.concatenate([Tb, -Tb])
    Mp, Mm = h[:r], -h[r:]
    mag = np.clip(Tb, Mm, Mp)
    E = T - B @ mag
    outside = T - basis.P @ T
    dE = np.zeros((6, n, 2))
    d_out = np.zeros((6, n, 2))
    d_tau = np.zeros((2 * r, n, 2))
    d_h = np.zeros((2 * r, n, 2))
    upper, lower = Tb > Mp, Tb < Mm
    for i in range(n):
        for a in range(2):
            dA = np.zeros((n, k, 6))
            dA[i] = dW[i, :, :, a]
            dP = projector_derivative(basis, dA.reshape(-1, 6))
            dB = basis_derivative(basis, dP)  # (6, r)
            dDirs = np.concatenate([dB.T, -dB.T]) if r else np.zeros((0, 6))
            # dh(d) = sum_k on (dd . w_k,a + d . dw_k,a), dw only of site i
            w_act = W[np.arange(n)[None, :], active]  # (2r, n, 6)
            dh = np.einsum("md,mnd->mn", dDirs, w_act)
            dh[:, i] += np.einsum("md,md->m", Dirs, dW[i, active[:, i], :, a])
            d_h[:, i, a] = np.where(on, dh, 0.0).sum(axis=1)
            dTb = dB.T @ T
            d_tau[:, i, a] = np.concatenate([dTb, -dTb])
            dmag = np.where(upper, d_h[:r, i, a], np.where(lower, -d_h[r:, i, a], dTb))
            dE[:, i, a] = -(B @ dmag + dB @ mag)
            d_out[:, i, a] = -dP @ T
    return ResidualModel(T, basis, E, dE, outside, d_out, tau, d_tau, h, d_h, Dirs)


def residual_parts(W: np.ndarray, T, rank_tol: float = RANK_TOL):
    """``(E, e)`` at W (n, k, 6) for T: E(T) (6,) [N] and e (2r,) the deficiencies
    ``[sigma T . b - h(sigma b)]_+`` [N] along ``+b_1..+b_r, -b_1..-b_r``, so that
    ``|E|^2 = |(I - P) T|^2 + |e|^2`` (module docstring)."""
    T = np.asarray(T, dtype=float)
    basis = canonical_basis(W, rank_tol)
    if basis.rank == 0:
        return T.copy(), np.zeros(0)
    B = basis.B
    Mp, Mm = magnitudes(W, B)
    Tb = B.T @ T
    E = T - B @ np.clip(Tb, Mm, Mp)
    return E, np.maximum(0.0, np.concatenate([Tb - Mp, Mm - Tb]))


def weighted_residual(W: np.ndarray, T_plus, T_minus, w_plus: float, w_minus: float):
    """``(value, l1)``: the paper-residual objective ``w+ |E(T+)|^2 + w- |E(T-)|^2``
    [N^2] (T- the negative-sense task vector, ``-t-``) and ``w+ |e(T+)|_1 + w- |e(T-)|_1``
    [N], the weighted sum of the deficiencies along +-b (:func:`residual_parts`; the
    hand's exact penalty counts it)."""
    Ep, ep = residual_parts(W, T_plus)
    Em, em = residual_parts(W, T_minus)
    value = float(w_plus * Ep @ Ep + w_minus * Em @ Em)
    return value, float(w_plus * ep.sum() + w_minus * em.sum())
