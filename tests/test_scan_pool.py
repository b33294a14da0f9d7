"""The scan's worker pool, started from a script."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

from test_scan_run import make_root

REPO = Path(__file__).resolve().parents[1]


def test_a_script_without_a_main_guard_is_told_to_add_one(tmp_path):
    """Spawned workers import the calling script again; unguarded, it starts the scan anew in
    each, Python refuses and the workers die: every sequence fails with a message that says
    what to do, naming the script."""
    root = make_root(tmp_path)
    script = tmp_path / "unguarded.py"
    script.write_text(textwrap.dedent(f"""
        import json
        from uavdt_refine.scan import run_scan
        summary = run_scan({str(root)!r}, {str(tmp_path / "out")!r}, jobs=2, progress=False,
                           report=False)
        print(json.dumps(summary["failed"]))
    """))
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                          env={**os.environ, "PYTHONPATH": str(REPO)}, timeout=600)
    failed = json.loads(done.stdout.strip().splitlines()[-1])
    assert sorted(failed) == ["S0001", "S0002"]
    for error in failed.values():
        assert "BrokenProcessPool" in error and str(script) in error
        assert 'if __name__ == "__main__":' in error and "jobs=1" in error
