"""The manipulator: a hand from a URDF, its fingers' manipulability, inverse kinematics.

``model`` (kinematics through Pinocchio), ``manipulability`` (ellipsoids and the
error of each finger against the task), ``ik`` (projection of the hand onto sites,
inverse kinematics as QPs) and ``setup`` (a hand placed for a grasp problem).
Imports :mod:`dexqp.grasp`, :mod:`dexqp.geometry`, :mod:`dexqp.solvers`, nothing above.
"""
