"""Manipulation (paper section 4): a commanded object motion, carried out by rule 2 (move
the object while the conditioning meets the task) and rule 1 (restore the conditioning:
migrate every site, or lift a redundant finger while a stable subset holds the object,
relocate its site and place it), each state ranked in the manipulation space M.

A layer above planning and validation, below io (tests/test_architecture.py).
"""

from dexqp.manipulation.motion import Motion, MSpaceWeights  # noqa: F401 (re-exported)
from dexqp.manipulation.result import ManipulationResult  # noqa: F401 (re-exported)

__all__ = ["ManipulationResult", "MSpaceWeights", "Motion", "manipulate"]


def __getattr__(name: str):
    """``manipulate`` is loaded on first use (it needs the planner, the hand and scipy)."""
    if name == "manipulate":
        from dexqp.manipulation.sequence import manipulate

        return manipulate
    raise AttributeError(f"module 'dexqp.manipulation' has no attribute {name!r}")
