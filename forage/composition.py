"""Forage's configs as Hydra composes them, for the entry point, the studies and the tests.

``register()`` makes Hydra able to compose forage's configs: it stores the schema
``forage_schema`` (forage.config.ForageConfig) in Hydra's config store and puts forage's launcher
plugin (``forage/_plugins``, the ``hydra_plugins`` namespace) on ``sys.path``. It is safe to call
any number of times. ``compose(*overrides)`` is the resolved config of a command line composed
from the package's own ``conf/`` exactly as ``python -m forage`` composes it, as a plain dict;
``compose_many(jobs)`` is that of many command lines, composed as the launcher composes a sweep's
jobs (``forage.job_configs``: Hydra composes once per choice of config groups).

Hydra discovers its plugins when it first composes: every module of the ``hydra_plugins``
namespace is imported then, forage's launcher plugin among them, and through it
``forage.launcher`` and the simulator. A module importing only this one thus loads the
simulator at run time once it composes a config, though not by its imports as written.
"""
from __future__ import annotations

import copy
import functools
import sys
from pathlib import Path
from typing import Sequence

PLUGINS = str(Path(__file__).resolve().parent / "_plugins")
_registered = False


def register() -> None:
    """Store ``forage_schema`` in Hydra's ConfigStore and put forage's plugins on ``sys.path`` (once)."""
    global _registered
    if PLUGINS not in sys.path:
        sys.path.append(PLUGINS)
    if not _registered:
        from hydra.core.config_store import ConfigStore

        from .config import ForageConfig

        ConfigStore.instance().store(name="forage_schema", node=ForageConfig, provider="forage")
        _registered = True


def compose(*overrides: str) -> dict:
    """The resolved config of ``python -m forage *overrides`` as a plain dict (a fresh copy)."""
    return copy.deepcopy(_composed(tuple(overrides)))


@functools.lru_cache(maxsize=None)
def _composed(overrides: tuple[str, ...]) -> dict:
    from hydra import compose as hydra_compose, initialize_config_module
    from omegaconf import OmegaConf

    register()
    with initialize_config_module(version_base="1.3", config_module="forage.conf"):
        return OmegaConf.to_container(hydra_compose("config", overrides=list(overrides)), resolve=True)


def compose_many(jobs: Sequence[Sequence[str]]) -> list[dict]:
    """``compose(*job)`` of every job, composed as the launcher composes the jobs of a sweep
    (``forage.job_configs.Composer``: Hydra composes once per distinct choice of config groups,
    the other overrides applied to that composition as Hydra applies them), so a design of many
    cells costs a few compositions instead of one per cell (about 0.4 s each)."""
    from hydra import initialize_config_module
    from hydra.core.global_hydra import GlobalHydra
    from hydra.types import RunMode

    from .job_configs import Composer

    register()
    with initialize_config_module(version_base="1.3", config_module="forage.conf"):
        loader = GlobalHydra.instance().config_loader()
        master = loader.load_configuration("config", overrides=["hydra.mode=MULTIRUN"], run_mode=RunMode.MULTIRUN)
        return Composer(loader, master).jobs([list(j) for j in jobs])
