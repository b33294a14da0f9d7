"""Content digests for inputs: files, and a dataset's ground truth as a whole."""

from __future__ import annotations

import hashlib
import os
from collections.abc import Iterable
from pathlib import Path

CHUNK = 1 << 20


def file_sha256(path: str | os.PathLike) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for chunk in iter(lambda: handle.read(CHUNK), b""):
            digest.update(chunk)
    return digest.hexdigest()


def files_digest(paths: Iterable[str | os.PathLike]) -> str:
    """One sha256 over (file name, file sha256) pairs, in name order: changes when any file's
    content changes, or a file is added, removed or renamed."""
    digest = hashlib.sha256()
    for path in sorted(Path(p) for p in paths):
        digest.update(f"{path.name}\0{file_sha256(path)}\n".encode())
    return digest.hexdigest()


def gt_digest(gt_dir: str | os.PathLike) -> str:
    """Digest of every ``*.txt`` ground-truth file in a GT folder."""
    return files_digest(p for p in Path(gt_dir).glob("*.txt") if p.is_file())
