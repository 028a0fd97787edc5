"""Forage's configs as Hydra composes them, for the entry point, the studies and the tests.

``register()`` makes Hydra able to compose forage's configs: it stores the schema
``forage_schema`` (forage.config.ForageConfig) in Hydra's config store and puts forage's launcher
plugin (``forage/_plugins``, the ``hydra_plugins`` namespace) on ``sys.path``. It is safe to call
any number of times. ``compose(*overrides)`` is the resolved config of a command line composed
from the package's own ``conf/`` exactly as ``python -m forage`` composes it, as a plain dict.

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
