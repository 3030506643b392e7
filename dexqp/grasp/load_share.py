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

The capacity along a unit direction d (:func:`load_capacity`) is the largest load
``lambda`` [N] such that every reserve stays non-negative under every load ``s d``,
``0 <= s <= lambda``. The loaded forces are affine in s, ``f'_i(s) = f_i + s g_i``, so
each reserve ``r_i(s) = mu f'_n,i(s) - |f'_t,i(s)|`` is concave in s: with ``r_i(0) >= 0``
the set where it is non-negative is an interval ``[0, s_i]``, and lambda is the smallest
s_i (0 when the squeeze itself leaves a cone; infinite when no contact ever slips). s_i
is the larger root of ``(mu f'_n)^2 = |f'_t|^2`` where ``f'_n >= 0``, found in closed form.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dexqp.errors import InputError

__all__ = ["LoadShare", "load_capacity", "load_share"]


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


def load_capacity(
    positions, normals, forces, mu: float, directions, center=None, stiffness=None
) -> np.ndarray:
    """(D,) [N] the largest load along each unit direction (D, 3) that the squeezed grasp
    carries with every contact sticking (module docstring; arguments as :func:`load_share`)."""
    d = np.asarray(directions, dtype=float).reshape(-1, 3)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    base = load_share(positions, normals, forces, mu, np.zeros((1, 3)), center, stiffness)
    unit = load_share(positions, normals, forces, mu, d, center, stiffness)
    n = np.asarray(normals, dtype=float).reshape(-1, 3)
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    f0 = base.forces[0]  # (n, 3)
    g = unit.forces - f0[None]  # (D, n, 3): the change per newton of load
    a_n = -np.einsum("ia,ia->i", f0, n)  # (n,)
    b_n = -np.einsum("dia,ia->di", g, n)  # (D, n)
    a_t = f0 + a_n[:, None] * n  # (n, 3)
    b_t = g + b_n[..., None] * n[None]  # (D, n, 3)
    # (mu (a_n + s b_n))^2 - |a_t + s b_t|^2 = A s^2 + B s + C
    A = (mu * b_n) ** 2 - np.einsum("dia,dia->di", b_t, b_t)
    B = 2.0 * (mu**2 * a_n[None] * b_n - np.einsum("ia,dia->di", a_t, b_t))
    C = np.broadcast_to((mu * a_n) ** 2 - np.einsum("ia,ia->i", a_t, a_t), A.shape)
    out = np.full(A.shape, np.inf)
    r0 = base.reserves[0]
    out[:, r0 < 0.0] = 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        disc = np.sqrt(np.maximum(B * B - 4.0 * A * C, 0.0))
        roots = np.stack([(-B - disc) / (2.0 * A), (-B + disc) / (2.0 * A)])
        lin = np.where(np.abs(B) > 0, -C / B, np.inf)
    roots = np.where(np.abs(A)[None] > 1e-300, roots, lin[None])
    for k in range(2):
        s = roots[k]
        # a crossing: s > 0 with the normal force still non-negative there (a root of the
        # squared condition where f'_n < 0 is the mirrored cone's, not this one's)
        ok = (s > 0) & np.isfinite(s) & (a_n[None] + s * b_n >= -1e-12) & (r0[None] >= 0)
        out = np.where(ok, np.minimum(out, s), out)
    # where the normal force reaches zero before any crossing, the contact leaves there
    with np.errstate(divide="ignore", invalid="ignore"):
        s_off = np.where(b_n < 0, -a_n[None] / b_n, np.inf)
    out = np.minimum(out, np.where(s_off > 0, s_off, np.inf))
    return out.min(axis=1)
