"""uavdt-refine: find and fix annotation errors in UAVDT ground truth.

Data flows one way: files -> tables -> tracker / rules -> flags -> review journal -> export.
"""

from sftrack import __version__

__all__ = ["__version__"]
