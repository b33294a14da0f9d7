"""Every command in a ```bash block of README.md and docs/*.md runs, so the docs cannot rot.

Each markdown file's blocks run in order, one line a command, in a scratch folder of their own
that holds ``UAVDT/``: a small dataset root in the real UAVDT layout (sequences M0101 and M0102,
frames, GT, ignore regions, attributes and one detection set, ``det_FRCNN``), built from the
project's synthetic generator and renamed the way a real copy is named. A ``uavdt-refine
review`` line is started, must print its URL, and is then stopped. Sample output and file
excerpts live in ```text (or json, sql ...) blocks, which are not run.
"""

from __future__ import annotations

import os
import re
import shlex
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DOCS = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
BLOCK = re.compile(r"^```bash\n(.*?)^```", re.S | re.M)
PROGRAMS = ("uavdt-refine", "sftrack", "python")
SEQUENCE_NAMES = {"S0101": "M0101", "S0102": "M0102"}
DETECTOR = "det_FRCNN"
COMMAND_TIMEOUT = 300
REVIEW_START_TIMEOUT = 90


def doc_commands(path: Path) -> list[str]:
    """The commands of ``path``'s bash blocks, in order (``\\`` continuations joined)."""
    commands = []
    for block in BLOCK.findall(path.read_text()):
        joined = block.replace("\\\n", " ")
        for line in joined.splitlines():
            line = line.split(" #", 1)[0].strip()
            if line and not line.startswith("#"):
                commands.append(line)
    return commands


def test_every_doc_has_its_examples_in_known_programs():
    """A bash block holds only the project's own commands (no pipes or shell state that the
    runner below would not reproduce); the README and the four guides exist."""
    names = {path.name for path in DOCS}
    assert {"README.md", "scan.md", "review.md", "formats.md", "benchmarks.md"} <= names
    for path in DOCS:
        for command in doc_commands(path):
            program = shlex.split(command)[0]
            assert program in PROGRAMS, f"{path.name}: {command!r} is not a project command"
            assert not set("|&;<>$`") & set(command), f"{path.name}: {command!r} uses the shell"


@pytest.fixture(scope="module")
def uavdt_copy(tmp_path_factory) -> Path:
    """A small dataset root named and laid out like a real UAVDT copy."""
    from uavdt_refine.synth import synthesize_dataset

    root = tmp_path_factory.mktemp("docs") / "UAVDT"
    synthesize_dataset(root, sequences=2, frames=40, seed=3)
    shutil.rmtree(root / "truth")
    results = root / "UAV-benchmark-MOTD_v1.0" / "RES_DET"
    (results / "det_synth").rename(results / DETECTOR)
    for path in sorted(root.rglob("*"), key=lambda p: len(p.parts), reverse=True):
        name = path.name
        for old, new in SEQUENCE_NAMES.items():
            name = name.replace(old, new)
        if name != path.name:
            path.rename(path.with_name(name))
    return root


def _run_review(argv: list[str], cwd: Path, env: dict) -> None:
    """Start the review app, wait for the URL it prints, stop it."""
    process = subprocess.Popen(argv, cwd=cwd, env=env, stdout=subprocess.PIPE,
                               stderr=subprocess.STDOUT, text=True)
    seen: list[str] = []
    reader = threading.Thread(target=lambda: seen.extend(process.stdout), daemon=True)
    reader.start()
    deadline = time.monotonic() + REVIEW_START_TIMEOUT
    try:
        while time.monotonic() < deadline and process.poll() is None:
            if any("http://" in line for line in seen):
                return
            time.sleep(0.2)
        pytest.fail(f"{shlex.join(argv)} printed no URL (exit {process.poll()}):\n"
                    + "".join(seen))
    finally:
        process.terminate()
        try:
            process.wait(timeout=15)
        except subprocess.TimeoutExpired:
            process.kill()


@pytest.mark.parametrize("doc", DOCS, ids=lambda path: path.name)
def test_doc_commands_run(doc: Path, uavdt_copy: Path, tmp_path: Path):
    commands = doc_commands(doc)
    if not commands:
        pytest.skip(f"{doc.name} has no runnable examples")
    shutil.copytree(uavdt_copy, tmp_path / "UAVDT")
    (tmp_path / "tools").symlink_to(REPO / "tools")
    bin_dir = Path(sys.executable).parent
    env = {**os.environ, "PATH": f"{bin_dir}{os.pathsep}{os.environ.get('PATH', '')}"}
    for command in commands:
        argv = shlex.split(command)
        if argv[0] == "python":
            argv[0] = sys.executable
        if argv[:2] == ["uavdt-refine", "review"]:
            _run_review(argv, tmp_path, env)
            continue
        done = subprocess.run(argv, cwd=tmp_path, env=env, capture_output=True, text=True,
                              timeout=COMMAND_TIMEOUT)
        assert done.returncode == 0, (f"{doc.name}: {command!r} exited {done.returncode}\n"
                                      f"{done.stdout[-3000:]}\n{done.stderr[-3000:]}")
