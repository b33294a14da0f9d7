"""SFTrack: multi-object tracking of small, fast objects seen from UAVs (IROS 2024), as a library.

No dataset knowledge lives here: boxes, Kalman filter, camera motion, appearance cues,
association, the tracker, metrics and synthetic sequences.
"""

__version__ = "0.1.0"
