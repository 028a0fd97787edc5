"""Where a result came from: package versions, git revision, command line."""
from __future__ import annotations

import functools
import subprocess
import sys
from importlib import metadata
from pathlib import Path


def _version(dist: str) -> str:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return "unknown"


def _git(args: list[str]) -> str | None:
    here = Path(__file__).resolve().parent
    try:
        res = subprocess.run(["git", *args], cwd=here, capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return res.stdout.strip() if res.returncode == 0 else None


@functools.lru_cache(maxsize=1)
def _static() -> dict:
    rev = _git(["rev-parse", "HEAD"])
    dirty = bool(_git(["status", "--porcelain", "--untracked-files=no"])) if rev else False
    return {
        "forage_version": _version("forage"),
        "git_revision": rev or "unknown",
        "git_dirty": dirty,
        "versions": {d: _version(d) for d in ("numpy", "pandas", "pyarrow", "hydra-core", "omegaconf", "python")}
        | {"python": sys.version.split()[0]},
    }


def collect() -> dict:
    return dict(_static(), command=" ".join(sys.argv))
