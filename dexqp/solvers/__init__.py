"""The one QP gateway: every QP of the package is solved here, by a named backend.

Imports only :mod:`dexqp.errors`, numpy, scipy and the backends themselves.
"""
