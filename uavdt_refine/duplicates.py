"""Moved to :mod:`uavdt_refine.rules.duplicates`. This name stays only for ``uavdt_refine/synth.py``
(which imports ``twin_pairs`` from here) until that file, being moved into a package by another
change, imports from the new place; then delete it."""

from uavdt_refine.rules.duplicates import twin_pairs

__all__ = ["twin_pairs"]
