"""Where a result came from: package versions, git revision, machine and date.

`collect` is computed once per process (it runs ``git`` once) and is stored with every row, so a
result computed on a remote worker records that worker's machine and versions.
"""

from __future__ import annotations

import functools
import platform
import socket
import subprocess
import sys
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path

#: Provenance columns of the results store, in order.
FIELDS: tuple[str, ...] = (
    "lqgbench_version", "git_rev", "python_version", "numpy_version", "scipy_version", "control_version",
    "cvxpy_version", "casadi_version", "hostname", "platform", "date",
)

_ROOT = Path(__file__).resolve().parent.parent
_PACKAGES = {"numpy": "numpy", "scipy": "scipy", "control": "control", "cvxpy": "cvxpy", "casadi": "casadi"}


def lqgbench_version() -> str:
    """Installed distribution version, else the checkout's ``pyproject.toml`` version, else ``"unknown"``."""
    try:
        return metadata.version("lqgbench")
    except metadata.PackageNotFoundError:
        pass
    try:
        import tomllib

        with open(_ROOT / "pyproject.toml", "rb") as fh:
            return str(tomllib.load(fh)["project"]["version"])
    except (OSError, KeyError, ValueError):
        return "unknown"


def git_revision(root: Path = _ROOT) -> str:
    """``git rev-parse HEAD`` of the checkout, ``+dirty`` if it has uncommitted changes; ``"unknown"`` if none."""
    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True,
                             timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                               capture_output=True, text=True, timeout=10, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return f"{rev}+dirty" if dirty else rev


def _version(dist: str) -> str:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return "not installed"


@functools.lru_cache(maxsize=1)
def _static() -> dict[str, str]:
    out = {"lqgbench_version": lqgbench_version(), "git_rev": git_revision(),
           "python_version": platform.python_version()}
    for key, dist in _PACKAGES.items():
        out[f"{key}_version"] = _version(dist)
    out["hostname"] = socket.gethostname()
    out["platform"] = f"{platform.platform()} ({sys.implementation.name})"
    return out


def now_utc() -> str:
    """The current time, UTC, ISO 8601 to the second."""
    return datetime.now(timezone.utc).replace(microsecond=0).isoformat()


def collect() -> dict[str, str]:
    """Provenance of this process: every key of `FIELDS` (``date`` is the current UTC time).

    Examples
    --------
    >>> from bench.harness.provenance import FIELDS, collect
    >>> sorted(collect()) == sorted(FIELDS)
    True
    """
    return {**_static(), "date": now_utc()}
