"""The decorator for the tracker's compiled kernels (numba).

A frame of aerial traffic holds a few dozen boxes, so in the tracker numpy's cost per call, not
the arithmetic, was the bill: about 400 array calls a frame. A kernel does one step's work in a
single call, in plain loops.

Kernels use only IEEE operations, in the order of the numpy expressions they stand for, and no
``fastmath``, so they give the same bits (the tests check that against those expressions).
Compiled code is cached beside the source (``cache=True``): the first run of a fresh checkout
compiles once, later processes load it in a fraction of a second.
"""

from __future__ import annotations

import numba

#: ``@kernel`` compiles a function in nopython mode, cached, releasing the GIL.
kernel = numba.njit(cache=True, nogil=True)
