"""The documentation site builds with every warning an error (docs/conf.py, docs/*.md, the reference)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def test_the_site_builds_without_warnings(tmp_path):
    # sphinx and its extensions are in the test extra, so this runs wherever the tests do.
    cmd = [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-b", "html", "-q", "-j", "1",
           str(REPO / "docs"), str(tmp_path / "html")]
    done = subprocess.run(cmd, check=False, cwd=REPO, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, f"sphinx exited {done.returncode}:\n{done.stderr}"
    assert (tmp_path / "html" / "index.html").is_file()
