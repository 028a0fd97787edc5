"""conf/ ships with the package: the CLI works from the editable install and from a plain wheel.

The wheel is built from a copy of the source tree (so the repository is not touched), installed
with ``pip install --target`` into a scratch folder, and run from another working directory with
only that folder on PYTHONPATH.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pandas as pd

from conftest import SHORT

WHERE = "import forage, forage.conf; print(forage.__file__); print(forage.conf.__file__)"
# Not part of a source distribution: environments, outputs, caches, build products.
NOT_SOURCE = (".venv", ".git", "outputs", "build", "dist", "*.egg-info", "__pycache__", ".pytest_cache",
              ".hypothesis", "tests")


def _env(**extra) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env.update(PYTHONNOUSERSITE="1", PIP_DISABLE_PIP_VERSION_CHECK="1", **extra)
    return env


def _python(*args, cwd, env) -> subprocess.CompletedProcess:
    res = subprocess.run([sys.executable, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, f"python {' '.join(args)} failed\nstdout:\n{res.stdout}\nstderr:\n{res.stderr}"
    return res


def _imported_from(cwd, env) -> tuple[Path, Path]:
    forage_file, conf_file = _python("-c", WHERE, cwd=cwd, env=env).stdout.split()
    return Path(forage_file).resolve(), Path(conf_file).resolve()


def _runs_land(tmp_path: Path, env, quiet) -> None:
    root = tmp_path / "store"
    res = _python("-m", "forage", "+experiment=set2", "-m", "seed=range(2)", *SHORT, f"store.root={root}",
                  cwd=tmp_path, env=env)
    quiet(res, tmp_path)
    runs = pd.read_parquet(f"{root}/runs")
    assert sorted(runs.seed) == [0, 1] and set(runs.algorithm) == {"modified"}


def test_editable_install_uses_conf_from_the_repository(repo, tmp_path, quiet):
    env = _env()
    forage_file, conf_file = _imported_from(tmp_path, env)
    assert forage_file.is_relative_to(repo / "forage"), f"forage imported from {forage_file}, not the editable install"
    assert conf_file == (repo / "conf" / "__init__.py").resolve()
    _runs_land(tmp_path, env, quiet)


def test_wheel_installed_outside_the_repository(repo, tmp_path, quiet):
    src, dist, site, elsewhere = (tmp_path / d for d in ("src", "dist", "site", "elsewhere"))
    shutil.copytree(repo, src, ignore=shutil.ignore_patterns(*NOT_SOURCE))
    elsewhere.mkdir()
    env = _env()
    _python("-m", "pip", "wheel", "--no-deps", "-q", "-w", str(dist), str(src), cwd=tmp_path, env=env)
    wheel, = dist.glob("forage-*.whl")

    # Every config file of conf/ is inside the wheel, as forage/conf/...
    names = set(zipfile.ZipFile(wheel).namelist())
    confs = sorted(p.relative_to(repo / "conf").as_posix() for p in (repo / "conf").rglob("*.yaml"))
    assert confs and not [c for c in confs if f"forage/conf/{c}" not in names]
    assert "forage/_plugins/hydra_plugins/forage_launcher/forage_launcher.py" in names

    _python("-m", "pip", "install", "--no-deps", "-q", "--target", str(site), str(wheel), cwd=tmp_path, env=env)
    env = _env(PYTHONPATH=str(site))
    forage_file, conf_file = _imported_from(elsewhere, env)
    assert forage_file.is_relative_to(site.resolve()), f"forage imported from {forage_file}, not the wheel"
    assert conf_file.is_relative_to(site.resolve())
    _runs_land(elsewhere, env, quiet)
