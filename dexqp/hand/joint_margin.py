"""The joint-limit margin: a residual that keeps a finger's joints off their limits.

For joint k of a finger at ``theta_k`` in ``[lower_k, upper_k]`` [rad] and a margin
``g > 0`` [rad], with ``d_k = min(theta_k - lower_k, upper_k - theta_k)`` the distance to
the nearer limit:

    l_k = max(0, g - d_k) / g                      (dimensionless, in [0, 1] within limits)

0 while the joint is at least g from both limits, 1 at a limit; its derivative is
``dl_k / dtheta_k = -1 / g`` near the lower limit and ``+1 / g`` near the upper one (0
outside the band). The planner adds ``l`` to each finger's manipulability residual r
(:meth:`dexqp.hand.setup.HandSetup.finger_terms`), so that ``lambda_m |r|^2`` in the merit
and the step QP's linearised residual push a joint out of the band of width g at its
limits: the grasp keeps every joint free to move both ways. This matters where a finger
must follow a moving object (``dexqp.manipulate``): a Utah/MIT finger with its
abduction at a limit can move its pad only in the plane of its three parallel flexion
axes.
"""

from __future__ import annotations

import numpy as np

__all__ = ["joint_margin_residual"]


def joint_margin_residual(theta, lower, upper, margin: float) -> tuple[np.ndarray, np.ndarray]:
    """``(l, dl/dtheta)``: the residual l (m,) of the module docstring and its diagonal
    derivative (m,) [1/rad], for joints theta, lower, upper (m,) [rad] and margin g > 0."""
    theta = np.asarray(theta, dtype=float)
    lower = np.asarray(lower, dtype=float)
    upper = np.asarray(upper, dtype=float)
    g = float(margin)
    to_lower, to_upper = theta - lower, upper - theta
    near_lower = to_lower <= to_upper
    d = np.where(near_lower, to_lower, to_upper)
    inside = d < g
    value = np.where(inside, (g - d) / g, 0.0)
    slope = np.where(inside, np.where(near_lower, -1.0, 1.0) / g, 0.0)
    return value, slope
