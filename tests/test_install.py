"""conf/ and every package ship: the CLI and the pipelines work from the editable install and from a wheel.

The wheel is built from a copy of the source tree (so the repository is not touched) with the
project environment's setuptools (``--no-build-isolation``: nothing is downloaded), installed
``--no-deps`` into a fresh venv whose dependencies come from the project's environment (a ``.pth``
file naming its site-packages), and run from a folder outside the checkout: one short run of
``python -m forage``, ``python -m pipelines --help`` and a study's ``--help``.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
import venv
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


def _python_of(python: Path, *args, cwd, env) -> subprocess.CompletedProcess:
    res = subprocess.run([str(python), *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, f"{python} {' '.join(args)} failed\nstdout:\n{res.stdout}\nstderr:\n{res.stderr}"
    return res


def _fresh_venv(where: Path) -> Path:
    """A venv without pip whose dependencies are the project environment's (a .pth file adds its
    site-packages after the venv's own, and runs none of its .pth files: not the editable
    install's finder). Returns its python."""
    venv.EnvBuilder(with_pip=False).create(where)
    python = where / "bin" / "python"
    site = Path(subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                               capture_output=True, text=True, check=True).stdout.strip())
    project = {sysconfig.get_paths()[k] for k in ("purelib", "platlib")}
    (site / "project-environment.pth").write_text("".join(f"{p}\n" for p in sorted(project)))
    return python


def test_wheel_installed_outside_the_repository(repo, tmp_path, quiet):
    src, dist, env_dir, elsewhere = (tmp_path / d for d in ("src", "dist", "venv", "elsewhere"))
    shutil.copytree(repo, src, ignore=shutil.ignore_patterns(*NOT_SOURCE))
    elsewhere.mkdir()
    env = _env(PIP_NO_INDEX="1")   # nothing downloaded: built and installed from what is here
    _python("-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(dist), str(src),
            cwd=tmp_path, env=env)
    wheel, = dist.glob("forage-*.whl")

    # Every module of forage/ and pipelines/ and every config file of conf/ (as forage/conf/...)
    # is inside the wheel.
    names = set(zipfile.ZipFile(wheel).namelist())
    modules = sorted(p.relative_to(repo).as_posix() for d in ("forage", "pipelines") for p in (repo / d).rglob("*.py"))
    assert "pipelines/base/load.py" in modules and "pipelines/studies/regime/cli.py" in modules
    assert not [m for m in modules if m not in names], "modules missing from the wheel (pyproject.toml packages)"
    confs = sorted(p.relative_to(repo / "conf").as_posix() for p in (repo / "conf").rglob("*.yaml"))
    assert confs and not [c for c in confs if f"forage/conf/{c}" not in names]

    python = _fresh_venv(env_dir)
    _python("-m", "pip", "--python", str(python), "install", "--no-deps", "-q", str(wheel), cwd=tmp_path, env=env)
    env = _env()
    forage_file, conf_file = (Path(p).resolve() for p in _python_of(python, "-c", WHERE, cwd=elsewhere, env=env).stdout.split())
    assert forage_file.is_relative_to(env_dir.resolve()), f"forage imported from {forage_file}, not the wheel"
    assert conf_file.is_relative_to(env_dir.resolve())
    root = elsewhere / "store"
    quiet(_python_of(python, "-m", "forage", "+experiment=set2", "seed=0", *SHORT, f"store.root={root}",
                     cwd=elsewhere, env=env), elsewhere)
    runs = pd.read_parquet(f"{root}/runs")
    assert list(runs.seed) == [0] and set(runs.algorithm) == {"modified"}
    assert "usage: python -m pipelines" in _python_of(python, "-m", "pipelines", "--help", cwd=elsewhere, env=env).stdout
    assert "usage: python -m pipelines.regime" in _python_of(python, "-m", "pipelines.regime", "--help",
                                                             cwd=elsewhere, env=env).stdout
    assert (env_dir / "bin" / "forage").exists()   # the console script of [project.scripts]
