"""Hand-built GT tables shared by the rule tests."""

from __future__ import annotations

import numpy as np
import pandas as pd


def track(ident: int, frames, left0: float, top0: float, vx: float = 1.0, vy: float = 0.0,
          w: float = 30.0, h: float = 20.0) -> pd.DataFrame:
    """A GT track (frame, id, left, top, width, height) moving at a constant (vx, vy) px/frame."""
    frames = np.asarray(list(frames), dtype=np.int64)
    k = frames - frames[0]
    return pd.DataFrame({"frame": frames, "id": ident, "left": left0 + vx * k,
                         "top": top0 + vy * k, "width": w, "height": h})
