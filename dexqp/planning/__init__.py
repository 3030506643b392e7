"""Planning: the grasp problem, the plan state, the step QP, the migration planner.

``problem`` (task, contact model, sites, settings), ``step`` (one migration step as a
QP), ``planner`` (the loop), ``result`` (what a plan returns) and ``analysis`` (the
final grasp's metrics and forces). Imports every layer below, never :mod:`dexqp.io`.
"""
