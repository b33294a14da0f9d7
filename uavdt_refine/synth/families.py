"""Families of semi-real datasets: detectors and annotators that differ in kind, not in seed.

The scan's settings were fitted to the semi-real sets of one detector simulator and one error
generator (the ``default`` family), so figures on those sets measure how well the scan learned
that generator. Each other family changes one kind of behaviour that a real detector or the
real UAVDT annotators show and that the default generator lacks, so a figure that holds only
on ``default`` shows up as a drop on the others. A family is presets for
:class:`~uavdt_refine.synth.detector.DetectionConfig` and
:class:`~uavdt_refine.synth.inject.InjectionConfig`, not a simulator of its own;
:func:`~uavdt_refine.synth.semireal.build_semireal` takes one by name (``family=``), as does
``uavdt-refine synth --from-gt GT --family NAME``.

- ``default``: today's semi-real sets (byte-identical).
- ``fixed-sources``: many persistent false detections fixed in the world (they move with the
  scene's full motion: zoom, rotation and shift), starting and stopping in mid-image, scores
  regardless of size.
- ``skipped-parked``: the published gt file skips whole still-standing tracks, which the whole
  file keeps marked out of view; the default errors besides.
- ``tiny-noisy``: a detector weak on tiny objects, with heavy score noise and double boxes on
  trucks and buses.
- ``confident-small``: a detector fine-tuned on UAVDT: high recall and confident scores down to
  the smallest objects, few persistent false sources, more localisation jitter, now and then a
  duplicate box that non-maximum suppression let through.
- ``loose-boxes``: a detector trained on another dataset's box convention: boxes larger than
  the annotation, the more so on small objects, sitting lower (the shadow included), trucks
  and buses boxed tighter; the default errors otherwise. A held-out family: nothing is tuned
  on it.
- ``low-scores``: a detector of another score scale: every score squashed (``0.4 * s ** 2``),
  the ranking kept; the default detector and errors otherwise. A held-out family: nothing is
  tuned on it.
- ``camera-blur``: frame-level failures (motion blur, compression bursts, exposure changes):
  episodes whose rate and length follow the scene's motion, in which most objects go
  undetected together (the small ones most) and the survivors' boxes stretch along the
  motion and score lower; the default detector and errors otherwise. A held-out family:
  nothing is tuned on it.

A family also says which scene motion moves its world-fixed false sources: ``translation``
(:func:`~uavdt_refine.synth.detector.scene_motion_from_tracks`, the default family's) or
``similarity``, the full motion of the ground
(:func:`~uavdt_refine.synth.detector.scene_similarity_from_tracks`).
"""

from __future__ import annotations

from dataclasses import dataclass

from uavdt_refine.synth.detector import DetectionConfig
from uavdt_refine.synth.inject import InjectionConfig


@dataclass(frozen=True)
class Family:
    """A named family: the detector and the injection it builds with, and what it stands for."""

    name: str
    detection: DetectionConfig
    injection: InjectionConfig
    stands_for: str
    scene_motion: str = "translation"
    """How the false sources move with the scene: 'translation' or 'similarity'."""

    def __post_init__(self) -> None:
        if self.scene_motion not in SCENE_MOTIONS:
            raise ValueError(f"family {self.name!r}: scene_motion must be one of "
                             f"{', '.join(SCENE_MOTIONS)}, got {self.scene_motion!r}")


SCENE_MOTIONS = ("translation", "similarity")


DEFAULT = Family(
    "default",
    DetectionConfig(),
    InjectionConfig(),
    "The generator the scan was fitted to: size-dependent bursty misses, low scores for small "
    "objects, a few random false positives a frame and four persistent false sources per "
    "sequence (the longest-visible places, so they mostly enter and leave at the image edge).",
)

FIXED_SOURCES = Family(
    "fixed-sources",
    DetectionConfig(
        false_sources=30,
        source_frames=(20, 300),
        source_starts_in_view=True,
        source_edge_margin=40.0,
        source_fire_rate=0.9,
        source_score=(0.3, 0.9),
    ),
    InjectionConfig(),
    "A detector that fires on things fixed in the world: a car-shaped patch of road, a roof "
    "vent, a road marking, a shadow. Thirty such places a sequence, each moving with the scene, "
    "firing for 20-300 frames (90% of them) and starting and stopping while well inside the "
    "image (40 px from the edges), as the lighting or the view angle changes, not because the "
    "place enters or leaves the view; their scores are drawn regardless of their size "
    "(0.3-0.9), so a small one can outscore the small real vehicles. Persistent false "
    "detections like these cost the scan most of its missing precision on real data. They "
    "move in the image as the ground under them does: with the sequence's zoom, rotation and "
    "shift, read off the tracks that stand still in the scene.",
    scene_motion="similarity",
)

SKIPPED_PARKED = Family(
    "skipped-parked",
    DetectionConfig(),
    InjectionConfig(excluded_track_share=0.6),
    "The UAVDT annotators' habit of leaving still-standing vehicles (parked cars, waiting "
    "trucks and buses) out of SEQ_gt.txt while SEQ_gt_whole.txt keeps them, marked medium or "
    "small out of view (level 2 or 3) though they sit well inside the image: the public "
    "refinement of the test set moved about 16,000 such whole-file boxes into gt.txt, almost "
    "none at the image border. Here 60% of the still tracks (at least 20 boxes in the gt file, "
    "travelling less than one box size once the scene motion is out, 90% of the boxes more "
    "than 10 px inside the image, no other error on them but missing boxes) are skipped so "
    "(injected kind ``excluded_track``: to be added back), on top of the default errors and "
    "detector.",
)

TINY_NOISY = Family(
    "tiny-noisy",
    DetectionConfig(
        recall_size_mid=14.0,
        recall_size_scale=2.0,
        score_track_sd=0.15,
        score_frame_sd=0.15,
        double_box_rate=0.3,
    ),
    InjectionConfig(),
    "A detector trained at another resolution or on another domain: recall falls off below "
    "about 14 px (half the 14 px objects found, an eighth of the 10 px ones, against half of "
    "the 10 px ones by default), scores are much noisier (per-track and per-frame standard "
    "deviations 0.15, against 0.08 and 0.06), and trucks and buses, rare in its training "
    "data, get a second box in about 30% of their detected frames (a cab, a trailer, half a "
    "bus, or the whole box shifted) that non-maximum suppression does not remove.",
)

CONFIDENT_SMALL = Family(
    "confident-small",
    DetectionConfig(
        recall_max=0.98,
        recall_size_mid=7.0,
        recall_size_scale=1.5,
        recall_visibility_mid=0.25,
        mean_miss_run=2.5,
        score_floor=0.35,
        score_max=0.97,
        score_size_mid=10.0,
        score_size_scale=4.0,
        visibility_weight=0.35,
        score_track_sd=0.05,
        score_frame_sd=0.05,
        centre_noise=0.07,
        size_noise=0.09,
        false_positives_per_frame=1.0,
        false_sources=2,
        double_box_rate=0.03,
        double_box_categories=(1, 2, 3),
    ),
    InjectionConfig(),
    "A modern detector fine-tuned on UAVDT (a Faster R-CNN or a YOLO trained on its train "
    "split), the kind the public refinement was checked with. UAVDT's objects are small (the "
    "gt files' box sizes, sqrt(w * h): median 28.5 px, 15% under 16 px, 5% under 12.5 px, "
    "0.5% under 10 px), and a detector trained on them finds them: recall 0.98 from 16 px, "
    "0.95 at 12 px, 0.86 at 10 px, half of the 7 px ones (the default detector: 0.89, 0.67, "
    "0.49, 0.23), occluded objects found more often; scores well above 0.5 on small objects "
    "(about 0.75 at 12 px and 0.86 at 16 px, unoccluded; the default detector scores 0.25 and "
    "0.34 there), so a tracker starts its tracks; misses "
    "in short bursts (mean 2.5 frames). Its boxes jitter more (centre 7% of the size, log "
    "size 0.09, against 4% and 0.06), few false detections (one random false positive a frame, "
    "two persistent false sources a sequence), and in about 9% of a vehicle's detected "
    "frames, one frame at a time, a duplicate box, a part of it or the box shifted, that "
    "non-maximum suppression did not remove.",
    scene_motion="similarity",
)

LOOSE_BOXES = Family(
    "loose-boxes",
    DetectionConfig(
        box_scale=(1.12, 1.08),
        box_padding=1.5,
        box_shift=(0.0, 0.08),
        box_category_scale=((2, 0.9, 0.9), (3, 0.9, 0.9)),
    ),
    InjectionConfig(),
    "A detector trained elsewhere (VisDrone, a COCO-style set, a video detector) whose boxes "
    "follow its training data's convention, not UAVDT's annotators': cars boxed 1.12x as wide "
    "and 1.08x as tall as the annotation plus 1.5 px on every side, so the gap grows on small "
    "objects (a 12 px car's box 1.37x as wide and 1.33x as tall, a 40 px one's 1.2x and "
    "1.16x), the centre 8% of the annotated height lower (the shadow included); trucks and "
    "buses boxed a tenth smaller than cars relative to their size (the roof and load only, "
    "about 1.0x their annotated width). The convention holds for every box it outputs, its "
    "false detections too; the default detector's recall, scores, jitter and false "
    "detections otherwise, and the default errors.",
)

LOW_SCORES = Family(
    "low-scores",
    DetectionConfig(score_squash=(0.4, 2.0)),
    InjectionConfig(),
    "A detector whose scores live on another scale than the one the tracker's thresholds "
    "were set for: a COCO-style model spreading its confidence over many classes, a "
    "calibrated detector whose small objects score 0.05-0.4, one of the four UAVDT detectors "
    "(Faster R-CNN, R-FCN, SSD, RON) whose scales differ. Every score it outputs, false "
    "detections too, is the default detector's squashed as 0.4 * s ** 2 (at least 1e-4, the "
    "four decimals of the detection files): the ranking of its detections is kept, the scale "
    "is not (a 0.3 detection reports 0.036, a 0.05 one 0.001, a 0.9 one 0.32). The default "
    "detector's recall, boxes and false detections otherwise, and the default errors.",
)

CAMERA_BLUR = Family(
    "camera-blur",
    DetectionConfig(blur_episode_rate=(0.002, 0.04)),
    InjectionConfig(),
    "Detection failures that hit the whole frame at once, not one track: motion blur when "
    "the drone turns or speeds up, a video compression burst, an exposure change. Episodes "
    "start in 0.2% of the frames while the scene stands still in the image (a few frames "
    "long, mean 3) and in 4% of them while it moves fast (about 15 frames long): the "
    "sequence's scene motion (zoom, rotation and shift, read off the tracks that stand still "
    "in the scene) moving image points by more than about 4 px a frame, as in the fastest "
    "5% of UAVDT's train frames. In a blurred frame an object is found with chance "
    "0.6 * sigmoid((size - 32) / 8) (a 50 px bus 0.54, a 28 px car 0.23, a 16 px one 0.07), "
    "its box stretched along the motion by one frame's travel of the scene there and its "
    "score cut to 0.7 times, the persistent false sources too; so the tracker must coast "
    "every track through the camera's fastest motion at once. The default detector and "
    "errors otherwise. A held-out family: nothing is tuned on it.",
    scene_motion="similarity",
)

FAMILIES: dict[str, Family] = {
    family.name: family
    for family in (DEFAULT, FIXED_SOURCES, SKIPPED_PARKED, TINY_NOISY, CONFIDENT_SMALL,
                   LOOSE_BOXES, LOW_SCORES, CAMERA_BLUR)
}
FAMILY_NAMES = tuple(FAMILIES)


def family(name: str) -> Family:
    """The family called ``name`` (one of FAMILY_NAMES)."""
    if name not in FAMILIES:
        raise ValueError(f"unknown family {name!r}; choose one of {', '.join(FAMILY_NAMES)}")
    return FAMILIES[name]
