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
  scene), starting and stopping in mid-image, scores regardless of size.
- ``skipped-parked``: the published gt file skips whole still-standing tracks, which the whole
  file keeps marked out of view; the default errors besides.
- ``tiny-noisy``: a detector weak on tiny objects, with heavy score noise and double boxes on
  trucks and buses.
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
    "detections like these cost the scan most of its missing precision on real data.",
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

FAMILIES: dict[str, Family] = {
    family.name: family for family in (DEFAULT, FIXED_SOURCES, SKIPPED_PARKED, TINY_NOISY)
}
FAMILY_NAMES = tuple(FAMILIES)


def family(name: str) -> Family:
    """The family called ``name`` (one of FAMILY_NAMES)."""
    if name not in FAMILIES:
        raise ValueError(f"unknown family {name!r}; choose one of {', '.join(FAMILY_NAMES)}")
    return FAMILIES[name]
