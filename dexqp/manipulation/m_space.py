"""The manipulation space M (paper section 4): each state's stability xi, manipulability pi
and proximity to the goal zeta, each in [0, 1], 1 best, and the task's rank
``T = A xi + B pi + C zeta`` (:class:`dexqp.manipulation.motion.MSpaceWeights`).

Stability, from the contacts in use (docs/manipulation.md):

    xi = 0                                                   without force closure
    xi = (1 - sum_j w_j delta_j / sum_j w_j t_j) * min(1, e / e_ref)     otherwise

``delta_j`` [N] the task's deficiencies along its directions, ``t_j`` [N] their
thresholds, ``w_j`` their weights (:class:`dexqp.planning.problem.Task`); the first factor
is the fraction of the task covered (1 when the task is met). ``e`` is the signed L1
epsilon of the contacts [N per N of normal force] (:func:`dexqp.grasp.metrics.epsilon_l1`)
and ``e_ref`` = :data:`EPSILON_REF` (0.1, the epsilon above which planned grasps were
measured to hold in simulation: :data:`dexqp.planning.problem.AUTO_MIN_EPSILON`).

Manipulability, from the fingers in contact (:func:`finger_conditioning`):

    pi = min_f  m_f * j_f,      m_f = 1 / (1 + E_f),      j_f = min_k clip(g_fk / h_k, 0, 1)

``E_f = |r_f|^2`` the finger's manipulability error (dimensionless,
:mod:`dexqp.hand.manipulability`: what the task asks of the finger against what its
Jacobian can transmit); ``g_fk`` [rad] the margin of joint k of the finger to the limit the
commanded motion drives it towards (``upper - theta_k`` when ``thetadot_k > 0``,
``theta_k - lower`` when ``thetadot_k < 0``, with ``thetadot = J_f^+ v_f`` the joint rates
that follow the fingertip's velocity ``v_f`` under the motion; a joint the motion does not
move, ``|thetadot_k| <= 1e-6 max |thetadot|``, counts as a full margin) and ``h_k`` [rad]
half its range. A finger resting at a limit the motion moves it away from is not penalised.

Proximity to the goal: ``zeta = 1 - |1 - s|`` with ``s`` the fraction of the motion done
(remaining over total rotation and translation alike, since both advance with ``s``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dexqp.manipulation.motion import MSpaceWeights
from dexqp.manipulation.result import MSpacePoint

#: e_ref [N]: the L1 epsilon at which xi's epsilon factor saturates
EPSILON_REF = 0.1
#: a joint rate below this fraction of the largest counts as "not moved by the motion"
RATE_FLOOR = 1e-6


def coverage(deficiencies, thresholds, weights) -> float:
    """``1 - sum_j w_j delta_j / sum_j w_j t_j`` in [0, 1] (1 with no threshold)."""
    d = np.maximum(np.asarray(deficiencies, dtype=float), 0.0)
    t = np.asarray(thresholds, dtype=float)
    w = np.asarray(weights, dtype=float)
    total = float(w @ t)
    if total <= 0:
        return 1.0
    return float(np.clip(1.0 - float(w @ d) / total, 0.0, 1.0))


def stability(closed: bool, deficiencies, thresholds, weights, epsilon: float) -> float:
    """xi (module docstring) in [0, 1]."""
    if not closed:
        return 0.0
    factor = float(np.clip(epsilon / EPSILON_REF, 0.0, 1.0))
    return coverage(deficiencies, thresholds, weights) * factor


def directional_margins(theta, thetadot, lower, upper) -> np.ndarray:
    """g_k [rad]: each joint's distance to the limit its rate drives it towards; a joint
    with ``|thetadot_k| <= RATE_FLOOR max |thetadot|`` gets its half range (never limiting)."""
    theta, thetadot = np.asarray(theta, float), np.asarray(thetadot, float)
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    half = 0.5 * (upper - lower)
    floor = RATE_FLOOR * max(float(np.max(np.abs(thetadot), initial=0.0)), 1e-300)
    g = np.where(thetadot > 0, upper - theta, theta - lower)
    return np.where(np.abs(thetadot) <= floor, half, np.maximum(g, 0.0))


def margin_factor(margins, lower, upper) -> float:
    """``j = min_k clip(g_k / h_k, 0, 1)``, h_k half the range (a joint of zero range: 1)."""
    half = 0.5 * (np.asarray(upper, float) - np.asarray(lower, float))
    g = np.asarray(margins, float)
    ratio = np.where(half > 0, g / np.where(half > 0, half, 1.0), 1.0)
    return float(np.clip(ratio, 0.0, 1.0).min(initial=1.0))


@dataclass(frozen=True)
class FingerConditioning:
    """One finger's part of pi.

    Attributes:
        finger: its name.
        error: E_f = |r_f|^2.
        margin: min_k g_fk [rad], the smallest directional joint margin.
        factor: m_f * j_f in [0, 1].
    """

    finger: str
    error: float
    margin: float
    factor: float


def finger_conditioning(
    finger: str, error: float, theta, thetadot, lower, upper
) -> FingerConditioning:
    """``m_f j_f`` of one finger from its error E_f and its joints (theta, the motion's
    joint rates thetadot, limits lower and upper, all (m_f,) [rad], [rad/s])."""
    g = directional_margins(theta, thetadot, lower, upper)
    m = 1.0 / (1.0 + max(float(error), 0.0))
    j = margin_factor(g, lower, upper)
    return FingerConditioning(finger, float(error), float(g.min(initial=np.inf)), m * j)


def manipulability(fingers) -> float:
    """pi = min_f m_f j_f over the fingers in contact (1 with none)."""
    return float(min((f.factor for f in fingers), default=1.0))


def proximity(s: float) -> float:
    """zeta = 1 - |1 - s| in [0, 1]."""
    return float(np.clip(1.0 - abs(1.0 - float(s)), 0.0, 1.0))


def point(xi: float, pi: float, zeta: float, weights: MSpaceWeights) -> MSpacePoint:
    """The state in M with its rank T."""
    return MSpacePoint(float(xi), float(pi), float(zeta), weights.score(xi, pi, zeta))
