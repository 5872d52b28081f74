"""The documentation site builds with every warning an error (docs/conf.py, docs/*.md, the reference)."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


@pytest.mark.skipif(importlib.util.find_spec("sphinx") is None,
                    reason="sphinx is not installed (pip install -e '.[docs]')")
def test_the_site_builds_without_warnings(tmp_path):
    cmd = [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-b", "html", "-q", "-j", "1",
           str(REPO / "docs"), str(tmp_path / "html")]
    done = subprocess.run(cmd, check=False, cwd=REPO, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, f"sphinx exited {done.returncode}:\n{done.stderr}"
    assert (tmp_path / "html" / "index.html").is_file()
