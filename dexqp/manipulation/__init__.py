"""Manipulation (paper section 4): a commanded object motion, carried out by rule 2 (move
the object while the conditioning meets the task) and rule 1 (restore the conditioning:
migrate every site, or lift a redundant finger while a stable subset holds the object,
relocate its site and place it), each state ranked in the manipulation space M.

A layer above planning and validation, below io (tests/test_architecture.py).
"""
