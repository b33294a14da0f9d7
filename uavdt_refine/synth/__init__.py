"""Datasets with known annotation errors: synthetic UAVDT-layout roots and semi-real ones.

Two builders, one truth format:

- :func:`synthesize_dataset` renders sequences of a synthetic world (images, detections) and
  writes them in the UAVDT layout with annotation errors injected into the published GT.
- :func:`build_semireal` takes real UAVDT ground truth as the truth, injects errors into it and
  simulates detections from it (no images).

Both write ``OUT/truth/`` next to the dataset: the clean GT, what was injected, the camera
motion and where each detection came from (:mod:`~uavdt_refine.synth.dataset` lists the files).

The stages, one module each, in the order a dataset is made:

- :mod:`~uavdt_refine.synth.geometry`: coordinate conventions, affines, vehicle shapes.
- :mod:`~uavdt_refine.synth.ground`: the painted ground (roads, parking lots, trees, bridges,
  decoys).
- :mod:`~uavdt_refine.synth.world`: one sequence's world, traffic, camera and truth
  (:func:`simulate_scene`).
- :mod:`~uavdt_refine.synth.render`: its frames as images (:func:`render_frame`).
- :mod:`~uavdt_refine.synth.detector`: simulated detections for any truth table
  (:func:`simulate_detections`).
- :mod:`~uavdt_refine.synth.inject`: annotation errors (:func:`inject_errors`).
- :mod:`~uavdt_refine.synth.dataset`: the UAVDT layout and truth folder, the synthetic builder.
- :mod:`~uavdt_refine.synth.semireal`: the semi-real builder.
- :mod:`~uavdt_refine.synth.families`: named detector and annotation families for it.

The world, the renderer and the detector simulator know nothing of the UAVDT files; the tracker
library (:mod:`sftrack`) knows nothing of any of this.
"""

from uavdt_refine.synth.dataset import (
    DETECTOR_NAME,
    MOTION_COLUMNS,
    TRUTH_FOLDER,
    read_camera_motion,
    sequence_names,
    synthesize_dataset,
)
from uavdt_refine.synth.detector import (
    DetectionConfig,
    camera_motion_array,
    scene_motion_from_tracks,
    scene_similarity_from_tracks,
    simulate_detections,
)
from uavdt_refine.synth.families import FAMILIES, FAMILY_NAMES, Family
from uavdt_refine.synth.inject import (
    ADDED_KINDS,
    EXCLUDED_KINDS,
    INJECTED_COLUMNS,
    INJECTED_KINDS,
    MOVED_KINDS,
    REMOVED_KINDS,
    InjectionConfig,
    apply_injection,
    inject_errors,
    read_injected,
)
from uavdt_refine.synth.render import render_frame, render_frames
from uavdt_refine.synth.semireal import (
    build_semireal,
    detections_of,
    detector_truth_from_whole,
    one_box_per_object,
    semireal_selection,
)
from uavdt_refine.synth.world import Scene, SceneConfig, simulate_scene

__all__ = [
    "ADDED_KINDS",
    "DETECTOR_NAME",
    "EXCLUDED_KINDS",
    "FAMILIES",
    "FAMILY_NAMES",
    "INJECTED_COLUMNS",
    "INJECTED_KINDS",
    "MOTION_COLUMNS",
    "MOVED_KINDS",
    "REMOVED_KINDS",
    "TRUTH_FOLDER",
    "DetectionConfig",
    "Family",
    "InjectionConfig",
    "Scene",
    "SceneConfig",
    "apply_injection",
    "build_semireal",
    "camera_motion_array",
    "detections_of",
    "detector_truth_from_whole",
    "inject_errors",
    "one_box_per_object",
    "read_camera_motion",
    "read_injected",
    "render_frame",
    "render_frames",
    "scene_motion_from_tracks",
    "scene_similarity_from_tracks",
    "semireal_selection",
    "sequence_names",
    "simulate_detections",
    "simulate_scene",
    "synthesize_dataset",
]
