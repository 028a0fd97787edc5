"""Where a result came from: forage version, git revision and dirty flag, library versions, command.

``collect()`` is stored by the store in every Parquet file's metadata (key ``forage``, JSON, with
the resolved config and its hash added by forage.runs) and in the columns of the ``runs`` table.
The git state is that of the checkout forage is imported from ("unknown" outside a checkout);
``git_dirty`` ignores untracked files.
"""
from __future__ import annotations

import functools
import shlex
import subprocess
import sys
from importlib import metadata
from pathlib import Path

LIBRARIES = ("numpy", "pandas", "pyarrow", "hydra-core", "omegaconf")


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
        "versions": {d: _version(d) for d in LIBRARIES} | {"python": sys.version.split()[0]},
    }


def command_line(argv: list[str] | None = None) -> str:
    """The command as a user would retype it: ``python -m forage <args>`` (shell-quoted)."""
    argv = list(sys.argv if argv is None else argv)
    if argv and Path(argv[0]).name == "__main__.py" and Path(argv[0]).parent.name == "forage":
        argv = ["python", "-m", "forage", *argv[1:]]
    return shlex.join(argv)


def collect() -> dict:
    """forage_version, git_revision, git_dirty, versions (dict), command."""
    return dict(_static(), command=command_line())
