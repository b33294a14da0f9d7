"""SFTrack: multi-object tracking of small, fast objects seen from UAVs (IROS 2024), as a library.

No dataset knowledge lives here: boxes, Kalman filter, camera motion, appearance cues,
association, the tracker and metrics. Synthetic sequences to try it on are made by the toolkit
(``uavdt_refine.synth``).
"""

__version__ = "0.1.0"
