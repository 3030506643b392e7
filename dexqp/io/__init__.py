"""What users touch: task files, the command line, backend comparison and plots.

``taskfile`` (TOML/JSON task files to a :class:`dexqp.planning.problem.GraspProblem`),
``cli`` (the ``dexqp`` command), ``compare`` (plans with several backends) and
``plotting``. The top layer: it may import every other, and none imports it.
"""
