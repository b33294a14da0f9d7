"""The bench's families on another injection seed (``--injection-seed``): a draw of its own,
named apart, and the seed-0 folder the same families as before."""

from __future__ import annotations

import filecmp
import sys
from pathlib import Path

import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))

from bench_scan_quality import family_root  # noqa: E402

from uavdt_refine.synth import build_semireal  # noqa: E402
from uavdt_refine.synth.semireal import semireal_selection  # noqa: E402

FIXTURE = Path(__file__).parent / "fixtures" / "M0208"


def _injected(root: Path) -> pd.DataFrame:
    return pd.read_csv(root / "truth" / "injected.csv")


def test_another_injection_seed_builds_its_own_draw_of_the_family(tmp_path):
    seeded, images, _ = family_root(tmp_path, "tiny-noisy", "test", True, FIXTURE, 1)
    plain, _, _ = family_root(tmp_path, "tiny-noisy", "test", True, FIXTURE)
    assert not images
    assert seeded.name == "family-tiny-noisy_test_i1_quick"
    assert plain.name == "family-tiny-noisy_test_quick"
    assert not _injected(seeded).equals(_injected(plain))
    # The seed-0 folder is the family as built before the option (byte-identical files).
    names, frames = semireal_selection(FIXTURE, "test")
    reference = build_semireal(FIXTURE, tmp_path / "reference", names, seed=0,
                               frame_counts=frames, family="tiny-noisy")
    for path in sorted(p for p in reference.rglob("*") if p.is_file()):
        assert filecmp.cmp(path, plain / path.relative_to(reference), shallow=False), path

