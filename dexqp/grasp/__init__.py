"""The contact system: contact wrenches, the grasp wrench set, metrics and forces.

``contact`` (friction pyramid, primitive wrenches and their derivative wrench
systems), ``soft_contact``, ``wrench_set`` (support, deficiency, the paper's
residual), ``metrics`` (force closure, epsilons) and ``forces`` (grasp force
optimisation). Imports :mod:`dexqp.geometry` and :mod:`dexqp.solvers`, nothing above.
"""
