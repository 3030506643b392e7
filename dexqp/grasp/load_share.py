"""How a squeezed grasp shares an external load: the contacts as linear springs.

A grasp squeezes the object with internal forces ``f_i`` [N] (zero net wrench,
:mod:`dexqp.grasp.internal_forces`) and an external force ``w`` [N] acts at the centre
of mass c. Each contact i (position ``p_i``, outward unit normal ``n_i``) is a spring of
stiffness ``K_i`` (3, 3) [N/m] that sticks: when the object moves by the small twist
``u = (d, t)`` (translation d [m], rotation t [rad]) the contact point moves by
``B_i u``, ``B_i = [I, -[p_i - c]x]``, and its force on the object changes by
``-K_i B_i u``. Equilibrium,

    sum_i B_i^T K_i B_i u = (w, 0)          (K u = w, K the grasp stiffness (6, 6)),

gives u and the loaded forces ``f'_i = f_i - K_i B_i u``. Contact i keeps sticking
while its friction reserve stays non-negative,

    r_i = mu f'_n,i - |f'_t,i|,     f'_n,i = -n_i . f'_i,   f'_t,i = f'_i + f'_n,i n_i,

(the exact circular cone; a negative normal force gives a negative reserve). The grasp
is predicted to hold the load when every reserve is non-negative: the squeeze carries
each contact's share of it. Only the ratios of the stiffnesses matter (u scales as
1/K, the forces do not).

Two regimes this describes: equal stiffness ``K_i = k I`` (the validation's fingertips
mode, stiff position servos on each fingertip) and a hand's fingers, each with the
fingertip stiffness ``K_i = (J_i K_p^-1 J_i^T)^-1`` of its joints' servos
(:mod:`dexqp.validation.hand`). It neglects slip (a contact past its cone passes load to
the others: a negative reserve predicts a slip, not that the grasp is lost), contacts
lost or made as the object moves, and the moments of the contact's rotation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dexqp.errors import InputError

__all__ = ["LoadShare", "load_share"]


@dataclass(frozen=True)
class LoadShare:
    """The loaded contacts, per load (module docstring).

    Attributes:
        loads: (D, 3) [N] the external forces at the centre of mass.
        twists: (D, 6) the object's small motion u = (d [m], t [rad]) under each.
        forces: (D, n, 3) [N] the loaded contact forces f'_i on the object.
        reserves: (D, n) [N] the friction reserves r_i.
    """

    loads: np.ndarray
    twists: np.ndarray
    forces: np.ndarray
    reserves: np.ndarray

    @property
    def worst(self) -> np.ndarray:
        """(D,) [N] the smallest reserve per load."""
        return self.reserves.min(axis=1)

    @property
    def held(self) -> np.ndarray:
        """(D,) bool: every contact keeps sticking under the load."""
        return self.worst >= 0.0


def _skew(r: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])


def load_share(
    positions, normals, forces, mu: float, loads, center=None, stiffness=None
) -> LoadShare:
    """The contacts' forces and friction reserves under each load (module docstring).

    Args:
        positions: (n, 3) [m] contact points; normals: (n, 3) outward unit normals.
        forces: (n, 3) [N] the squeeze (internal forces on the object).
        mu: friction coefficient (> 0).
        loads: (D, 3) [N] external forces at the centre of mass.
        center: (3,) [m] the centre of mass (default the origin).
        stiffness: None (equal stiffness, ``K_i = I``) or (n, 3, 3) [N/m] per contact,
            symmetric positive semi-definite.

    Raises:
        InputError: mismatched shapes, or a grasp stiffness K that is singular (the
            contacts do not restrain every motion of the object: fewer than three
            contacts off one line, or stiffnesses that leave a motion free).
    """
    p = np.asarray(positions, dtype=float).reshape(-1, 3)
    n = np.asarray(normals, dtype=float).reshape(-1, 3)
    f = np.asarray(forces, dtype=float).reshape(-1, 3)
    w = np.asarray(loads, dtype=float).reshape(-1, 3)
    if n.shape != p.shape or f.shape != p.shape:
        raise InputError("forces", f"({len(p)}, 3) normals and forces", (n.shape, f.shape))
    if not mu > 0:
        raise InputError("mu", "a friction coefficient > 0", mu)
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    c = np.zeros(3) if center is None else np.asarray(center, dtype=float).reshape(3)
    Ks = np.tile(np.eye(3), (len(p), 1, 1)) if stiffness is None else np.asarray(stiffness)
    if Ks.shape != (len(p), 3, 3) or not np.all(np.isfinite(Ks)):
        raise InputError("stiffness", f"({len(p)}, 3, 3) finite stiffness matrices", Ks.shape)
    B = np.array([np.hstack([np.eye(3), -_skew(r - c)]) for r in p])  # (n, 3, 6)
    K = np.einsum("iak,iab,ibl->kl", B, Ks, B)
    if np.linalg.matrix_rank(K, tol=1e-9 * max(np.abs(K).max(), 1e-300)) < 6:
        raise InputError(
            "stiffness", "contacts that restrain every motion of the object", "a singular K"
        )
    rhs = np.hstack([w, np.zeros((len(w), 3))])  # (D, 6)
    u = np.linalg.solve(K, rhs.T).T  # (D, 6)
    df = -np.einsum("iab,ibk,dk->dia", Ks, B, u)  # (D, n, 3)
    loaded = f[None] + df
    fn = -np.einsum("dia,ia->di", loaded, n)
    ft = np.linalg.norm(loaded + fn[..., None] * n[None], axis=2)
    return LoadShare(loads=w, twists=u, forces=loaded, reserves=mu * fn - ft)
